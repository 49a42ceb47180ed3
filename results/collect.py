"""Copy training runs into a results folder and tabulate their Score per training episode.

Usage: .venv/bin/python results/collect_runs.py OUT RUN_DIR...   (from the repository root)

For every run with a tb/ (a run directory under runs/): train.csv, eval.csv, eval_sampled.csv,
demo.csv and config.yaml are copied to OUT/<run name>/, and the TensorBoard losses (entropy, Q
mean, critic loss) are written there as losses.csv; a run without one (a copy already under
results/) is read where it is. Then OUT/score_by_steps.md gets one row per run: the mean Score per training episode
in env-step buckets (empty where a bucket has fewer than 10 episodes) and the mean entropy
and Q over 100k-150k steps (the window the early comparisons use) and 300k-500k steps (where
the seeds that stall have split from those that learn, results/README.md "Session 9"), and
OUT/q_loss_by_steps.md the mean critic loss in the same buckets (results/README.md,
"Session 11": it climbs in every IMAHAC run that stalls or forgets).
"""

import csv
import shutil
import sys
from pathlib import Path

from uavlds.learn.plot import read_losses

EDGES = [
    0,
    50_000,
    100_000,
    150_000,
    200_000,
    300_000,
    400_000,
    500_000,
    700_000,
    1_000_000,
    1_300_000,
    1_600_000,
    2_000_000,
]
LOSS_NAMES = ["entropy", "q_mean", "q_loss"]
LOSS_WINDOWS = [(100_000, 150_000), (300_000, 500_000)]


def copy_run(run: Path, out: Path) -> None:
    dest = out / run.name
    dest.mkdir(parents=True, exist_ok=True)
    for name in ("train.csv", "eval.csv", "eval_sampled.csv", "demo.csv", "config.yaml"):
        if (run / name).is_file():
            shutil.copy(run / name, dest / name)
    losses = read_losses(run)
    with open(dest / "losses.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["env_step", *LOSS_NAMES])
        for i, step in enumerate(losses["env_step"]):
            w.writerow([int(step)] + [f"{losses[name][i]:.4g}" for name in LOSS_NAMES])


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path) as f:
        return list(csv.DictReader(f))


def _mean(rows: list[dict[str, str]], key: str) -> str:
    return f"{sum(float(r[key]) for r in rows) / len(rows):.2f}" if rows else ""


def _by_steps(rows: list[dict[str, str]], key: str) -> list[str]:
    """The mean of ``key`` in each env-step bucket of EDGES ("" where fewer than 10 rows)."""
    cells = []
    for a, b in zip(EDGES, EDGES[1:]):
        bucket = [r for r in rows if a <= int(r["env_step"]) < b]
        cells.append(_mean(bucket, key) if len(bucket) >= 10 else "")
    return cells


BUCKETS = " | ".join(f"{a // 1000}–{b // 1000}k" for a, b in zip(EDGES, EDGES[1:]))


def score_table(runs: list[Path]) -> str:
    windows = [f"{a // 1000}–{b // 1000}k" for a, b in LOSS_WINDOWS]
    loss_head = " | ".join(f"entropy {w} | Q mean {w}" for w in windows)
    n_cols = len(EDGES) + 2 * len(LOSS_WINDOWS)
    lines = [f"| run | {BUCKETS} | {loss_head} |", "|---" * n_cols + "|"]
    for d in runs:
        cells = _by_steps(_rows(d / "train.csv"), "score")
        losses = _rows(d / "losses.csv")
        for a, b in LOSS_WINDOWS:
            window = [r for r in losses if a <= int(r["env_step"]) < b]
            cells += [_mean(window, "entropy"), _mean(window, "q_mean")]
        lines.append(f"| {d.name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def q_loss_table(runs: list[Path]) -> str:
    lines = [f"| run | {BUCKETS} |", "|---" * len(EDGES) + "|"]
    for d in runs:
        lines.append(f"| {d.name} | " + " | ".join(_by_steps(_rows(d / "losses.csv"), "q_loss")) + " |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    out = Path(sys.argv[1])
    runs = []
    for run in map(Path, sys.argv[2:]):
        if (run / "tb").is_dir():
            copy_run(run, out)
            run = out / run.name
        runs.append(run)
    (out / "score_by_steps.md").write_text(score_table(runs))
    (out / "q_loss_by_steps.md").write_text(q_loss_table(runs))
