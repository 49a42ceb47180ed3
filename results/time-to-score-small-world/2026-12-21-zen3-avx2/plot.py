"""Sampled Score against minutes of training for every time-to-score run of this folder
(2-thread runs solid, the 1-thread pairs dashed), with the goal (half the heuristic's Score)
and the 5-minute target: time_to_score.png.

Usage: python plot.py
"""

from pathlib import Path

import matplotlib
from summarize import result  # this folder's, beside this script

matplotlib.use("Agg")
import matplotlib.pyplot as plt

HERE = Path(__file__).parent
COLOURS = {"maac": "tab:blue", "imahac": "tab:red"}


if __name__ == "__main__":
    fig, ax = plt.subplots(figsize=(11, 4.5))
    goal = None
    for path in sorted(HERE.glob("*seed*.txt")):
        r = result(path)
        goal = r["goal_score"]
        minutes = [0.0] + [e["train_minutes"] for e in r["evaluations"]]
        scores = [0.0] + [e["score"] for e in r["evaluations"]]
        style = "--" if "1thread" in path.name else "-"
        label = path.stem.replace("_2threads", ", 2 threads").replace("_1thread", ", 1 thread")
        label = label.replace("_seed", ", seed ").replace("_", " ", 1)
        ax.plot(minutes, scores, style, color=COLOURS[r["algo"]], alpha=0.8, label=label)
    ax.axhline(goal, color="black", lw=0.8)
    ax.axvline(5.0, color="grey", lw=0.8, ls=":")
    ax.text(5.05, 0.2, "5-minute target", color="grey")
    ax.text(0.1, goal + 0.1, "goal: half the heuristic's Score")
    ax.set_xlabel("minutes of training (collection and updates)")
    ax.set_ylabel("sampled Score, 4 evaluation worlds")
    ax.set_title("Time to score on the small world, AMD EPYC Zen 3 (AVX2, fp32), 2026-12-21", fontsize=10)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # beside the axes
    fig.tight_layout()
    fig.savefig(HERE / "time_to_score.png", dpi=110)
    print(f"wrote {HERE / 'time_to_score.png'}")
