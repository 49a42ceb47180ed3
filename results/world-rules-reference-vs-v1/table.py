"""summary.csv and the README's table from the committed `uavlds eval --json` outputs here."""

import csv
import json
from pathlib import Path

HERE = Path(__file__).parent
METRICS = ("score", "all_shipped", "ship_time_s", "return_per_agent", "uav_collisions", "building_collisions",
           "boundary_collisions", "episode_steps")  # fmt: skip

rows = []
for path in sorted(HERE.glob("*-*-*.txt")):
    policy, world, rules = path.stem.split("-", 2)
    text = path.read_text().strip().splitlines()
    result = next(iter(json.loads(text[-1])["results"].values()))
    m = result["metrics"]
    row = {"policy": policy, "world": world, "rules": rules, "episodes": result["episodes"]}
    for k in METRICS:
        row[k] = m[k]["mean"]
        row[k + "_ci95"] = m[k]["ci95"]
    rows.append(row)
with open(HERE / "summary.csv", "w", newline="") as f:
    writer = csv.DictWriter(f, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)


def cell(row: dict, k: str, digits: int = 1) -> str:
    mean, ci = row[k], row[k + "_ci95"]
    if mean is None:
        return "-"
    return f"{mean:.{digits}f} ± {ci:.{digits}f}" if ci is not None else f"{mean:.{digits}f}"


print("| policy | world | rules | episodes | Score | shipped all | time to ship all (s) | return per agent "
      "| UAV–UAV / building / ground-wall contacts |")  # fmt: skip
print("|---|---|---|---:|---:|---:|---:|---:|---:|")
for r in rows:
    shipped = f"{100 * r['all_shipped']:.0f} %"
    contacts = f"{r['uav_collisions']:.1f} / {r['building_collisions']:.1f} / {r['boundary_collisions']:.1f}"
    print(f"| {r['policy']} | {r['world']} | {r['rules']} | {r['episodes']} | {cell(r, 'score')} | {shipped} "
          f"| {cell(r, 'ship_time_s')} | {cell(r, 'return_per_agent')} | {contacts} |")  # fmt: skip
