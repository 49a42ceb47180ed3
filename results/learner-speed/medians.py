"""Median update-round times of the interleaved `uavlds bench learn --json` outputs here.

Usage: .venv/bin/python results/learner-speed/medians.py FILE...   (the 2threads_*.txt with "==" labels)

Each "== LABEL run N" line names the next JSON line; the round time is 1000 / updates_per_s
(ms) and the 1000-step episode of the paper schedule is its collect + update seconds.
"""

import json
import re
import statistics
import sys
from pathlib import Path

for path in sys.argv[1:]:
    rounds: dict[str, list[float]] = {}
    episodes: dict[str, list[float]] = {}
    label = ""
    for line in Path(path).read_text().splitlines():
        if line.startswith("=="):
            label = re.sub(r",? run \d+$", "", line[3:].strip())
        elif line.startswith("{"):
            row = json.loads(line)
            rounds.setdefault(label, []).append(1000 / row["updates_per_s"])
            episodes.setdefault(label, []).append(sum(row["episode_s"].values()))
    for label, ms in rounds.items():
        ep = statistics.median(episodes[label])
        print(
            f"{path}: {label}: round median {statistics.median(ms):.1f} ms ({min(ms):.1f}-{max(ms):.1f}, n={len(ms)}), episode {ep:.2f} s"
        )
