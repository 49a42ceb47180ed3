"""Score retained by each committed fidelity study against the kinematic mean over 16 draws.

Every study flown before ``sim-bridge eval --kinematic-draws`` compared its flight with one
kinematic draw of the bundle's sampled moves (sample seed 0). This recomputes the kinematic
side as ``sim-bridge eval`` now does (each world's mean over draws 0 .. 15, same worlds) and
prints, per study, the flown Score against both. Only studies whose bundle is still the one
they flew (manifest hash in study.json) are recomputed. Run from the repository root:

    PYTHONPATH=. .venv/bin/python reports/fidelity/redraw.py > reports/fidelity/redraw.txt
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from sim_bridge.eval.command import kinematic_reference
from uavlds.config import config_from_dict

DRAWS = 16
HERE = Path(__file__).resolve().parent


def main() -> None:
    cache: dict[str, np.ndarray] = {}
    print(
        f"study | episodes flown | flown Score | kinematic, first draw | retained | kinematic, mean of {DRAWS} draws | retained"
    )
    for metrics in sorted(HERE.glob("*/metrics.json")):
        doc = json.loads(metrics.read_text())
        bundle = Path(doc["bundle"])
        study = (
            json.loads((metrics.parent / "study.json").read_text())
            if (metrics.parent / "study.json").exists()
            else {}
        )
        flown_name = next((k for k in doc["per_episode"] if k != "kinematic"), None)
        if flown_name is None or not (bundle / "manifest.json").exists():
            continue
        sha = study.get("identity", {}).get("manifest_sha256")
        if sha != hashlib.sha256((bundle / "manifest.json").read_bytes()).hexdigest():
            continue
        flown = np.array([np.nan if v is None else v for v in doc["per_episode"][flown_name]["score"]])
        n = len(flown)
        key = json.dumps([str(bundle), doc["seed"], doc["episodes_asked"], doc["world"]], sort_keys=True)
        if key not in cache:
            world = config_from_dict(doc["world"])
            mean, _ = kinematic_reference(bundle, world, doc["episodes_asked"], doc["seed"], DRAWS)
            cache[key] = mean.episodes["score"]
        first = np.array(doc["per_episode"]["kinematic"]["score"][:n], float)
        kin = cache[key][:n]
        f = float(np.nanmean(flown))
        print(
            f"{metrics.parent.name} | {n} | {f:.2f} | {first.mean():.2f} | {f / first.mean():.0%} | "
            f"{kin.mean():.2f} | {f / kin.mean():.0%}"
        )
    for key, scores in cache.items():
        bundle, seed, episodes, _ = json.loads(key)
        print(
            f"\n{bundle}, seed {seed}, {episodes} worlds: kinematic mean over {DRAWS} draws per world "
            + ", ".join(f"{s:.2f}" for s in scores)
        )


if __name__ == "__main__":
    main()
