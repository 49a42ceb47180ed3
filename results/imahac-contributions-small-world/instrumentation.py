"""The contributions' instrumentation and the evaluations during training, per run, from the
committed CSVs.

Usage (from the repository root): ``.venv/bin/python results/imahac-contributions-small-world/instrumentation.py
[STUDY]`` writes ``instrumentation.md`` into STUDY (a results folder holding a ``compare/``;
default: this one). Runs: the finished ones (``compare/kept/``,
which ``uavlds compare`` fills) and the snapshots of unfinished ones (``progress/``, copied
from ``compare/runs/`` while they train; a run in both is read from ``kept/``).

* Instrumentation (``losses.csv``), over the logged update rounds of the whole run and of its
  last quarter of env steps: the mean share of dissimilarity pairs with a non-zero weight
  (eq. 2), the means of the TT-PER time factor's min / median / max over the buffer (eq. 4's
  1 - e^{-K T}), the mean head-dissimilarity term (1 - mean cosine between the attention
  heads' outputs, l.143). "-": not logged (the switch is off).
* Training episodes (``train.csv``: the learner's worlds, moves drawn from its policy; the
  heuristic's demonstration world is in ``demo.csv``): mean Score per 10k env steps.
* Evaluations during training (``eval_sampled.csv`` / ``eval.csv``): Score of 4 episodes
  every 20k env steps on the worlds of seed 1,000,000, moves drawn from the policy / greedy.
"""

import csv
import math
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
COLUMNS = (
    ("dissim_active_fraction", "dissim. pairs active"),
    ("tt_per_factor_min", "TT-PER factor min"),
    ("tt_per_factor_median", "median"),
    ("tt_per_factor_max", "max"),
    ("head_dissim", "head dissim."),
)


def _read(path: Path) -> list[dict[str, str]]:
    if not path.exists():
        return []
    with open(path) as f:
        return list(csv.DictReader(f))


def _mean(rows: list[dict[str, str]], key: str) -> float:
    values = [float(r[key]) for r in rows if r.get(key) not in (None, "")]
    return sum(values) / len(values) if values else math.nan


def _markdown(head: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(head) + " |", "|---" * len(head) + "|"]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows]) + "\n"


def run_dirs(study: Path) -> list[tuple[Path, str]]:
    """(run folder, "finished" / "unfinished") of every run of ``study``; a finished one from
    ``compare/kept/``, an unfinished one from ``progress/``."""
    found: dict[str, tuple[Path, str]] = {}
    for folder, status in ((study / "compare" / "kept", "finished"), (study / "progress", "unfinished")):
        for run in sorted(p for p in folder.glob("*") if p.is_dir()):
            found.setdefault(run.name, (run, status))
    return sorted(found.values())


def instrumentation(study: Path) -> str:
    """One row per run and window."""
    rows = []
    for run, status in run_dirs(study):
        losses = _read(run / "losses.csv")
        if not losses:
            continue
        last = int(losses[-1]["env_step"])
        quarter = [r for r in losses if int(r["env_step"]) >= 0.75 * last]
        for window, part in (("all", losses), ("last 25 %", quarter)):
            shown = ["-" if math.isnan(v) else f"{v:.3f}" for v in (_mean(part, k) for k, _ in COLUMNS)]
            rows.append([run.name, status, f"{last:,}", window, *shown])
    return _markdown(["run", "status", "env steps logged", "window", *(n for _, n in COLUMNS)], rows)


def training_scores(study: Path, bucket: int = 10_000) -> str:
    """One row per run: the mean Score of its training episodes in each ``bucket`` of env steps,
    ± the 95 % Student-t half-width over those episodes (within one run: it says how well the
    run's mean is known, not how much seeds differ)."""
    from uavlds.learn.report import mean_ci

    cells: dict[str, dict[int, str]] = {}
    for run, _ in run_dirs(study):
        by_bucket: dict[int, list[float]] = {}
        for r in _read(run / "train.csv"):
            by_bucket.setdefault(int(r["env_step"]) // bucket, []).append(float(r["score"]))
        cells[run.name] = {b: "{:.2f} ± {:.2f}".format(*mean_ci(v)[:2]) for b, v in by_bucket.items()}
    buckets = sorted({b for c in cells.values() for b in c})
    rows = [[name, *(c.get(b, "-") for b in buckets)] for name, c in cells.items()]
    return _markdown(["run", *(f"{b * bucket // 1000}-{(b + 1) * bucket // 1000}k" for b in buckets)], rows)


def curves(study: Path) -> str:
    """One row per run: "sampled / greedy" Score at every evaluation step."""
    scores: dict[str, dict[int, list[str]]] = {}
    for run, _ in run_dirs(study):
        for name in ("eval_sampled.csv", "eval.csv"):
            for r in _read(run / name):
                scores.setdefault(run.name, {}).setdefault(int(r["env_step"]), []).append(
                    f"{float(r['score']):.2f}"
                )
    steps = sorted({s for by_step in scores.values() for s in by_step})
    rows = [[name, *(" / ".join(by_step.get(s, ["-"])) for s in steps)] for name, by_step in scores.items()]
    return _markdown(["run", *(f"{s // 1000}k" for s in steps)], rows)


if __name__ == "__main__":
    study = Path(sys.argv[1]).resolve() if len(sys.argv) > 1 else HERE
    text = (
        f"Instrumentation:\n\n{instrumentation(study)}\n"
        f"Mean Score of the training episodes per 10k env steps:\n\n{training_scores(study)}\n"
        f"Score of the evaluations during training (sampled / greedy, 4 episodes each):\n\n{curves(study)}"
    )
    (study / "instrumentation.md").write_text(text)
    print(text, end="")
