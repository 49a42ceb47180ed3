"""Markdown tables of one or more ``sim-bridge eval`` runs (their metrics.json), for README.md.

python reports/fidelity/summarize.py reports/fidelity/default reports/fidelity/sep05
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np


def mean(values: list) -> float:
    x = np.array([np.nan if v is None else v for v in values], dtype=float)
    return float(np.nanmean(x)) if np.isfinite(x).any() else float("nan")


def run_row(name: str, doc: dict) -> str:
    kin, fl = doc["per_episode"]["kinematic"], doc["per_episode"].get(doc["airframe"])
    if fl is None:
        return f"| {name} | no episode flown | | | | | | | | | |"
    k = len(fl["score"])
    ks, fs = mean(kin["score"][:k]), mean(fl["score"])
    retained = 100 * fs / ks if ks else float("nan")
    coll = lambda m, key: sum(m[key][:k])  # noqa: E731
    si = doc["safety_interventions"]
    rules = ", ".join(f"{r} {mean(v):.0f}" for r, v in sorted(si.items()) if r != "total")
    t = doc["decision_stats"]
    return (
        f"| {name} | {k} | {ks:.2f} | {fs:.2f} | {retained:.0f} % | "
        f"{coll(kin, 'building_collisions'):.0f} / {coll(kin, 'uav_collisions'):.0f} → "
        f"{coll(fl, 'building_collisions'):.0f} / {coll(fl, 'uav_collisions'):.0f} | "
        f"{_episodes(collisions_added(kin, fl))} | "
        f"{mean(si['total']):.0f} ({rules}) | {t['skipped_ticks']:.0f}, p99 {t['latency_p99_ms']:.0f} ms | "
        f"{t['tracking_err_u_per_s']:.2f} vs {t['kinematic_tracking_err_u_per_s']:.2f} | "
        f"{doc['achieved_speedup']:.1f}x, {doc['wall_s'] / 60:.1f} min |"
    )


def collisions_added(kin: dict, fl: dict) -> list[int]:
    """Episodes whose flight had more building or more UAV-UAV contacts than their kinematic run."""
    return [
        e
        for e in range(len(fl["score"]))
        if any(fl[key][e] > kin[key][e] for key in ("building_collisions", "uav_collisions"))
    ]


def _episodes(ks: list[int]) -> str:
    return f"episode{'s' if len(ks) > 1 else ''} {', '.join(map(str, ks))}" if ks else "none"


def episodes_table(doc: dict) -> list[str]:
    kin, fl = doc["per_episode"]["kinematic"], doc["per_episode"][doc["airframe"]]
    si = doc["safety_interventions"]
    rules = [r for r in sorted(si) if r != "total"]
    head = (
        "| episode | Score kin. | Score flight | small kin./flight | big kin./flight | collisions b/u kin. → flight | "
        + " | ".join(rules)
        + " |"
    )
    lines = [head, "|" + "---|" * (6 + len(rules))]
    for e in range(len(fl["score"])):
        lines.append(
            f"| {e} | {kin['score'][e]:.1f} | {fl['score'][e]:.1f} | {kin['small_delivered'][e]:.0f} / "
            f"{fl['small_delivered'][e]:.0f} | {kin['big_delivered'][e]:.0f} / {fl['big_delivered'][e]:.0f} | "
            f"{kin['building_collisions'][e]:.0f}/{kin['uav_collisions'][e]:.0f} → "
            f"{fl['building_collisions'][e]:.0f}/{fl['uav_collisions'][e]:.0f} | "
            + " | ".join(f"{si[r][e]:.0f}" for r in rules)
            + " |"
        )
    return lines


def main(paths: list[str]) -> None:
    docs = {Path(p).name: json.loads((Path(p) / "metrics.json").read_text()) for p in paths}
    print(
        "| run | episodes | Score kinematic | Score flight | retained | collisions building / UAV (kin. → flight, total) | episodes with a collision added | safety interventions per episode | skipped periods, latency | velocity tracking error flight vs kinematic (u/s) | clock, wall |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name, doc in docs.items():
        print(run_row(name, doc))
    for name, doc in docs.items():
        if doc["per_episode"].get(doc["airframe"]):
            print(f"\n**{name}, per episode**\n")
            print("\n".join(episodes_table(doc)))


if __name__ == "__main__":
    main(sys.argv[1:])
