"""Vehicles stuck on the ground in a ``sim-bridge eval`` study, from its decision logs.

A vehicle counts as stuck while, in a running episode, it stays below ``--z`` (u) although
flightlink commands it up (vertical command > 0.5 u/s) for at least ``--min-s`` seconds of
vehicle time. Also prints the share of each episode's decisions held without a world
(``no_world``/``world_lost``: a starved harness) and the deadline overrides.

python reports/fidelity/grounded.py out/fidelity/px4-paper-maac
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def stuck_spans(decisions: list[dict], z_u: float, min_s: float) -> list[tuple[float, float]]:
    """(start, end) vehicle times of the spans stuck below ``z_u`` while commanded up."""
    spans, start, last = [], None, None
    for r in decisions:
        low = r["pos_enu"][2] < z_u and r.get("vel_enu", [0, 0, 0])[2] > 0.5
        if low and start is None:
            start = r["t_s"]
        if not low and start is not None:
            if last - start >= min_s:
                spans.append((start, last))
            start = None
        last = r["t_s"]
    if start is not None and last - start >= min_s:
        spans.append((start, last))
    return spans


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out", type=Path, help="the study's --out (episodes/ and logs/)")
    p.add_argument("--z", type=float, default=0.15, help="height below which a vehicle is on the ground (u)")
    p.add_argument("--min-s", type=float, default=5.0, help="shortest span counted (vehicle s)")
    args = p.parse_args()
    records = sorted(args.out.glob("episodes/*.json"))
    for path in records:
        rec = json.loads(path.read_text())
        t0, t1 = rec["window_s"]
        stuck, held, deadline, total = [], 0, 0, 0
        for log in sorted((args.out / "logs").glob(f"{rec['fleet']}-v*/decisions.jsonl")):
            vehicle = log.parent.name.split("-v")[1].split("-")[0]
            mine = []
            for line in log.read_text().splitlines():
                try:
                    r = json.loads(line)
                except json.JSONDecodeError:
                    continue
                if r.get("kind") != "decision" or not t0 <= r["t_s"] <= t1:
                    continue
                total += 1
                held += r.get("phase") in ("no_world", "world_lost")
                deadline += "deadline" in (r.get("overrides") or [])
                if r.get("phase") == "running":
                    mine.append(r)
            spans = stuck_spans(mine, args.z, args.min_s)
            if spans:
                total_s = sum(b - a for a, b in spans)
                stuck.append(f"v{vehicle} from {spans[0][0] - t0:.0f} s, {total_s:.0f} s in all")
        score = rec["metrics"]["score"]
        print(
            f"episode {rec['episode']}: score {score:g}, held without a world {100 * held / max(total, 1):.0f} %, "
            f"deadline {deadline}, stuck on the ground: {', '.join(stuck) or 'none'}"
        )


if __name__ == "__main__":
    main()
