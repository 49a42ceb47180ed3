"""Mean Score per training episode in 100k-env-step windows, for the runs named on the command
line (run directories with a train.csv): the table of README.md's "Under the reference rules".

Usage: python results/time-to-score-paper-world/windows.py LABEL=RUN_DIR ... [--upto STEPS]
"""

import argparse
import csv
from pathlib import Path

if __name__ == "__main__":
    p = argparse.ArgumentParser()
    p.add_argument("runs", nargs="+", help="LABEL=RUN_DIR")
    p.add_argument("--upto", type=int, default=500_000, help="last env step counted")
    args = p.parse_args()
    windows = range(0, args.upto, 100_000)
    print("| run | " + " | ".join(f"{w // 1000}k-{(w + 100_000) // 1000}k" for w in windows) + " |")
    print("|---" * (len(windows) + 1) + "|")
    for spec in args.runs:
        label, run = spec.split("=", 1)
        with open(Path(run) / "train.csv") as f:
            rows = list(csv.DictReader(f))
        cells = []
        for w in windows:
            scores = [float(r["score"]) for r in rows if w < int(r["env_step"]) <= min(w + 100_000, args.upto)]
            cells.append(f"{sum(scores) / len(scores):.2f} ({len(scores)})" if scores else "")
        print(f"| {label} | " + " | ".join(cells) + " |")
