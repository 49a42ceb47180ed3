"""The sampled Score of each time-to-score run of this study against its CPU minutes of
training, with the goal (half the heuristic's Score): score_by_minutes.png. It reads the JSON
line of each ALGO_seedS.txt of the dated folder.

Usage: python results/time-to-score-paper-world/plot.py
"""

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

HERE = Path(__file__).parent
RUNS = HERE / "2026-12-22-zen3-avx2"

if __name__ == "__main__":
    fig, ax = plt.subplots(figsize=(7, 4))
    goal = None
    for path in sorted(RUNS.glob("*_seed*.txt")):
        lines = [line for line in path.read_text().splitlines() if line.startswith("{")]
        if not lines:  # a run still going, or stopped before it printed its result
            continue
        result = json.loads(lines[-1])
        rows = result["evaluations"]
        label = f"{result['algo'].upper()} seed {result['seed']}"
        if result["reached"]:
            label += (
                f": goal at {result['env_steps'] // 1000}k steps, {result['train_cpu_minutes']:.0f} CPU-min"
            )
        ax.plot([r["train_cpu_minutes"] for r in rows], [r["score"] for r in rows], marker=".", label=label)
        goal = result["goal_score"]
    if goal is not None:
        ax.axhline(goal, color="grey", linestyle="--", label=f"goal: half the heuristic's {2 * goal:g}")
    ax.axvline(120, color="red", linestyle=":", label="the target: 2 h")
    ax.set_xlabel("CPU minutes of training (one torch thread)")
    ax.set_ylabel("sampled Score, 4 evaluation worlds")
    ax.set_title("Paper world, configs/paper-tuned.yaml (uavlds-v1 rules), AMD EPYC Zen 3, fp32", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(HERE / "score_by_minutes.png", dpi=110)
    print(HERE / "score_by_minutes.png")
