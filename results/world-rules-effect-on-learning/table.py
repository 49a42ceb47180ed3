"""MAAC on the small world under each rule variant, from the committed files.

Usage (from the repository root): ``.venv/bin/python results/world-rules-effect-on-learning/table.py``
writes ``runs.csv`` (one row per run: its final sampled evaluation, or the env steps it reached)
and ``tables.md`` beside this file, and prints the tables. Runs: the finished ones of each
study (``RULES/kept/``, which ``uavlds compare`` fills) and the snapshots of unfinished ones
(``RULES/progress/``, copied by hand from ``RULES/runs/`` while they train; a run in both is
read from ``kept/``). The yardstick is the scripted heuristic on the same evaluation worlds
(``heuristic-RULES.txt``, ``uavlds eval --json``).

Training episodes (``train.csv``, the learner's three worlds; the heuristic's fourth is in
``demo.csv``) are averaged per 10k env steps: Score, the three collision counts (under
``reference`` a contact counts once when it begins and the ground and bounds cost nothing;
under ``uavlds-v1`` every blocked move counts and costs -10) and the return per agent.
"""

import csv
import json
import math
from pathlib import Path

from uavlds.learn.report import mean_ci

HERE = Path(__file__).resolve().parent
RULES = ("reference", "uavlds-v1")
BUCKET = 10_000
FINAL = (
    "score",
    "all_shipped",
    "building_collisions",
    "uav_collisions",
    "boundary_collisions",
    "return_per_agent",
)
WINDOWED = (
    ("score", "Score", "{:.2f} ± {:.2f}"),
    ("building_collisions", "building collisions", "{:.1f}"),
    ("uav_collisions", "UAV-UAV collisions", "{:.1f}"),
    ("boundary_collisions", "ground / wall collisions", "{:.0f}"),
    ("return_per_agent", "return per agent", "{:.0f}"),
)


def _read(path: Path) -> list[dict[str, str]]:
    if not path.exists():
        return []
    with open(path) as f:
        return list(csv.DictReader(f))


def _markdown(head: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(head) + " |", "|---" * len(head) + "|"]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows]) + "\n"


def _ci(mean: float, half: float) -> str:
    return f"{mean:.2f}" if math.isnan(half) else f"{mean:.2f} ± {half:.2f}"


def run_dirs() -> list[tuple[str, Path, bool]]:
    """(rules, run folder, finished) of every run, a finished one read from ``kept/``."""
    found: dict[tuple[str, str], tuple[str, Path, bool]] = {}
    for rules in RULES:
        for folder, finished in (("kept", True), ("progress", False)):
            for run in sorted(p for p in (HERE / rules / folder).glob("*") if p.is_dir()):
                found.setdefault((rules, run.name), (rules, run, finished))
    return [found[k] for k in sorted(found)]


def heuristic(rules: str) -> dict[str, float]:
    """The heuristic's mean of each final-evaluation metric on the same worlds."""
    last = (HERE / f"heuristic-{rules}.txt").read_text().splitlines()[-1]
    metrics = json.loads(last)["results"]["heuristic"]["metrics"]
    return {k: metrics[k]["mean"] for k in FINAL}


def final_rows() -> list[dict[str, object]]:
    """One row per run: env steps reached and, once finished, its final evaluation's means and
    95 % Student-t half-widths over the episodes."""
    rows = []
    for rules, run, finished in run_dirs():
        train = _read(run / "train.csv")
        row: dict[str, object] = {
            "rules": rules,
            "run": run.name,
            "seed": int(run.name.rsplit("_s", 1)[1]),
            "finished": int(finished),
            "env_steps": int(train[-1]["env_step"]) if train else 0,
        }
        episodes = json.loads((run / "result.json").read_text())["eval"] if finished else {}
        for key in FINAL:
            mean, half, n = mean_ci(episodes[key]) if episodes else (math.nan, math.nan, 0)
            row[key], row[f"{key}_ci95"] = round(mean, 4), round(half, 4)
        row["eval_episodes"] = n
        rows.append(row)
    return rows


def final_table(rows: list[dict[str, object]]) -> str:
    out = []
    for r in rows:
        yard = heuristic(str(r["rules"]))["score"]
        cells = ["-"] * 6
        if r["finished"]:
            cells = [
                _ci(r["score"], r["score_ci95"]),
                f"{100 * r['score'] / yard:.0f} %",
                f"{100 * r['all_shipped']:.0f} %",
                *(f"{r[k]:.1f}" for k in ("building_collisions", "uav_collisions", "boundary_collisions")),
            ]
        out.append([str(r["rules"]), str(r["run"]), f"{r['env_steps']:,}", *cells])
    for rules in RULES:
        h = heuristic(rules)
        out.append(
            [rules, "heuristic", "-", f"{h['score']:.2f}", "100 %", f"{100 * h['all_shipped']:.0f} %"]
            + [f"{h[k]:.1f}" for k in ("building_collisions", "uav_collisions", "boundary_collisions")]
        )
    head = ["rules", "run", "env steps", "Score", "% of the heuristic", "all shipped"]
    return _markdown(head + ["building", "UAV-UAV", "ground / wall collisions"], out)


def windowed(column: str, fmt: str) -> str:
    """One row per run: the mean of ``column`` over its training episodes in each 10k env steps
    (for the Score ± the 95 % half-width over those episodes: how well one run's mean is known,
    not how much seeds differ)."""
    cells: dict[str, dict[int, str]] = {}
    for rules, run, _ in run_dirs():
        by_bucket: dict[int, list[float]] = {}
        for r in _read(run / "train.csv"):
            by_bucket.setdefault(int(r["env_step"]) // BUCKET, []).append(float(r[column]))
        cells[f"{rules} {run.name}"] = {b: fmt.format(*mean_ci(v)[:2]) for b, v in by_bucket.items()}
    buckets = sorted({b for c in cells.values() for b in c})
    rows = [[name, *(c.get(b, "-") for b in buckets)] for name, c in cells.items()]
    return _markdown(["run", *(f"{b * BUCKET // 1000}-{(b + 1) * BUCKET // 1000}k" for b in buckets)], rows)


def curves() -> str:
    """One row per run: "sampled / greedy" Score of the 4 evaluation episodes every 20k steps."""
    scores: dict[str, dict[int, list[str]]] = {}
    for rules, run, _ in run_dirs():
        for name in ("eval_sampled.csv", "eval.csv"):
            for r in _read(run / name):
                step = int(r["env_step"])
                scores.setdefault(f"{rules} {run.name}", {}).setdefault(step, []).append(
                    f"{float(r['score']):.2f}"
                )
    steps = sorted({s for by_step in scores.values() for s in by_step})
    rows = [[name, *(" / ".join(by_step.get(s, ["-"])) for s in steps)] for name, by_step in scores.items()]
    return _markdown(["run", *(f"{s // 1000}k" for s in steps)], rows)


def main() -> None:
    rows = final_rows()
    with open(HERE / "runs.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    parts = [
        "Final evaluation (20 episodes, seed 20,250,521, sampled moves; mean ± 95 % Student-t "
        f"half-width over the episodes):\n\n{final_table(rows)}"
    ]
    for column, title, fmt in WINDOWED:
        parts.append(f"Training episodes, mean {title} per 10k env steps:\n\n{windowed(column, fmt)}")
    parts.append(
        f"Score of the evaluations during training (sampled / greedy, 4 episodes each):\n\n{curves()}"
    )
    text = "\n".join(parts)
    (HERE / "tables.md").write_text(text)
    print(text, end="")


if __name__ == "__main__":
    main()
