"""The report of a study (``uavlds compare``): a Markdown page, CSV tables and figures.

Input: the study directory's ``study.json`` (the plan, with the scripted heuristic's final
evaluation on the same worlds) and each run's ``result.json`` (final evaluation, training
time) and ``eval.csv`` / ``eval_sampled.csv`` (evaluations during training). Output,
in the study directory: ``README.md``, ``summary.csv``, ``per_run.csv``,
``significance.csv`` and ``figures/*.png``:

* Table 3 of the paper, extended: per algorithm, the mean over seeds and the 95 % confidence
  half-width (Student t, n - 1 degrees of freedom) of each seed's mean over its evaluation
  episodes: return, small and big deliveries, Score, building and UAV-UAV collisions,
  training wall-clock per episode; the scripted heuristic's row beside them, and each
  algorithm's Score as a share of the heuristic's;
* learning curves (Figs. 5/6; the sampled evaluations where the final evaluation samples),
  delivery box plots (Fig. 7), runtime and collision bars (Fig. 8), and when each run's
  evaluations during training first reached half the heuristic's Score;
* Welch's t-test of the reference (IMAHAC) against every other row, on per-seed means.

A ``notes.md`` in the study directory (the author's reading of the results) is included as is.
"""

from __future__ import annotations

import csv
import json
import logging
import math
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

METRICS: tuple[tuple[str, str], ...] = (
    ("return_sum", "return"),
    ("small_delivered", "small deliveries"),
    ("big_delivered", "big deliveries"),
    ("score", "Score"),
    ("building_collisions", "building collisions"),
    ("uav_collisions", "UAV-UAV collisions"),
    ("boundary_collisions", "ground/wall collisions"),
)
"""Evaluation metrics of the table: (key in result["eval"], column name)."""
TIMES: tuple[tuple[str, str], ...] = (
    ("train_s_per_episode", "train s/episode"),
    ("collect_s_per_episode", "collect s/episode"),
    ("update_s_per_episode", "update s/episode"),
)
"""Training wall-clock per episode: (key in the result, column name)."""
PAPER_ORDER = ("imahac", "masac", "mappo", "maddpg", "ddpg")
"""The paper's Table 3 ranking by average reward (MAAC is compared apart, Fig. 6: IMAHAC > MAAC)."""
CURVE_METRICS = (("return_sum", "return"), ("score", "Score"))
CURVE_KINDS = {"eval_sampled.csv": "sampled", "eval.csv": "greedy"}
"""The files of the evaluations during training (:func:`curve_file`) and how the page names them."""


# ----------------------------------------------------------------------------- statistics


def mean_ci(values) -> tuple[float, float, int]:
    """(mean, 95 % confidence half-width, n) of a sample: t_{0.975, n-1} · s / sqrt(n).

    The half-width is NaN for fewer than two values.
    """
    from scipy import stats

    x = np.asarray(values, np.float64)
    x = x[np.isfinite(x)]
    n = len(x)
    if n == 0:
        return math.nan, math.nan, 0
    if n == 1:
        return float(x[0]), math.nan, 1
    half = stats.t.ppf(0.975, n - 1) * x.std(ddof=1) / math.sqrt(n)
    return float(x.mean()), float(half), n


def welch(a, b) -> tuple[float, float]:
    """Welch's two-sided t-test of means a vs b: (t, p); NaN when it is undefined (n < 2, or
    no variance in either sample)."""
    from scipy import stats

    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if len(a) < 2 or len(b) < 2 or (a.std() == 0 and b.std() == 0):
        return math.nan, math.nan
    res = stats.ttest_ind(a, b, equal_var=False)
    return float(res.statistic), float(res.pvalue)


# ----------------------------------------------------------------------------- loading


def load_study(study_dir: str | Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """(plan, results of the runs that finished, in plan order)."""
    study_dir = Path(study_dir)
    plan = json.loads((study_dir / "study.json").read_text())
    results = []
    for name in plan["runs"]:
        path = study_dir / "runs" / name / "result.json"
        if path.exists():
            results.append(json.loads(path.read_text()))
    return plan, results


def _values(result: dict[str, Any], key: str) -> np.ndarray:
    """A result's per-episode values of ``key`` as floats (None, i.e. undefined, is NaN)."""
    return np.array([math.nan if v is None else v for v in result["eval"][key]], np.float64)


def per_run_rows(results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per run: label, seed, each metric's mean over its evaluation episodes, times."""
    rows = []
    for r in results:
        row = {"label": r["label"], "seed": r["seed"], "env_steps": r["env_steps"]}
        row.update({k: float(np.nanmean(_values(r, k))) for k, _ in METRICS})
        row.update({k: float(r[k]) for k, _ in TIMES})
        rows.append(row)
    return rows


def summarise(
    rows: list[dict[str, Any]], labels: list[str]
) -> dict[str, dict[str, tuple[float, float, int]]]:
    """label -> metric -> (mean, ci95, n) over the label's seeds."""
    keys = [k for k, _ in METRICS + TIMES]
    return {
        lab: {k: mean_ci([r[k] for r in rows if r["label"] == lab]) for k in keys}
        for lab in labels
        if any(r["label"] == lab for r in rows)
    }


def significance(rows: list[dict[str, Any]], reference: str, labels: list[str]) -> list[dict[str, Any]]:
    """Welch's t-test of ``reference`` against every other label, on per-seed Score and return."""
    out = []
    ref = {k: [r[k] for r in rows if r["label"] == reference] for k in ("score", "return_sum")}
    for lab in labels:
        if lab == reference or not ref["score"]:
            continue
        for key in ("score", "return_sum"):
            other = [r[key] for r in rows if r["label"] == lab]
            if not other:
                continue
            t, p = welch(ref[key], other)
            out.append(
                {
                    "other": lab,
                    "metric": key,
                    "reference_mean": float(np.mean(ref[key])),
                    "other_mean": float(np.mean(other)),
                    "difference": float(np.mean(ref[key]) - np.mean(other)),
                    "t": t,
                    "p": p,
                    "n_reference": len(ref[key]),
                    "n_other": len(other),
                }
            )
    return out


def curve_file(study_dir: Path, plan: dict[str, Any]) -> str:
    """Which evaluations during training the learning curves show: those with moves drawn from
    the policy (``eval_sampled.csv``) in a study whose final evaluation samples, as long as
    every finished run has them, else the greedy ones (``eval.csv``)."""
    runs = [
        study_dir / "runs" / name
        for name in plan["runs"]
        if (study_dir / "runs" / name / "eval.csv").exists()
    ]
    if plan.get("eval_sample") and runs and all((run / "eval_sampled.csv").exists() for run in runs):
        return "eval_sampled.csv"
    return "eval.csv"


def run_series(study_dir: Path, plan: dict[str, Any], label: str, metric: str, file: str) -> dict[str, dict]:
    """run name -> {env step: value of ``metric``} from the ``file`` of each of ``label``'s runs
    that has one."""
    series = {}
    for name in plan["runs"]:
        path = study_dir / "runs" / name / file
        if name.startswith(f"{label}_s") and path.exists():
            with open(path) as f:
                series[name] = {int(row["env_step"]): float(row[metric]) for row in csv.DictReader(f)}
    return series


def load_curves(
    study_dir: Path, plan: dict[str, Any], metric: str, file: str = "eval.csv"
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """label -> (env steps (P,), values (S, P)) from the runs' ``file``, on the steps all seeds share."""
    curves = {}
    for lab in plan["labels"]:
        series = [s for s in run_series(study_dir, plan, lab, metric, file).values() if s]
        if series:
            steps = sorted(set.intersection(*(set(s) for s in series)))
            if steps:
                curves[lab] = (np.array(steps), np.array([[s[k] for k in steps] for s in series]))
    return curves


def first_reached(
    study_dir: Path, plan: dict[str, Any], fraction: float = 0.5
) -> dict[str, dict[str, int | None]]:
    """label -> run name -> the first env step at which an evaluation during training
    (:func:`curve_file`) scored at least ``fraction`` x the scripted heuristic's Score on the
    same worlds (``plan["heuristic_training_eval"]``), None if none did. Rows without that
    reference (a study from before it) or where the heuristic scores nothing are left out."""
    goals = plan.get("heuristic_training_eval") or {}
    file = curve_file(study_dir, plan)
    out = {}
    for lab, heuristic in goals.items():
        if heuristic <= 0:
            continue
        out[lab] = {
            name: next((step for step in sorted(s) if s[step] >= fraction * heuristic), None)
            for name, s in run_series(study_dir, plan, lab, "score", file).items()
        }
    return out


# ----------------------------------------------------------------------------- figures


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _colours(labels: list[str]) -> dict[str, Any]:
    cmap = _plt().get_cmap("tab10")
    return {lab: cmap(i % 10) for i, lab in enumerate(labels)}


def plot_curves(study_dir: Path, plan: dict[str, Any], path: Path) -> None:
    """Figs. 5/6: return and Score of the evaluations during training (:func:`curve_file`)
    against env steps, mean and 95 % CI band."""
    plt = _plt()
    colours = _colours(plan["labels"])
    file = curve_file(study_dir, plan)
    fig, axes = plt.subplots(1, len(CURVE_METRICS), figsize=(6 * len(CURVE_METRICS), 4))
    for ax, (metric, name) in zip(axes, CURVE_METRICS):
        title = f"{name} ({CURVE_KINDS[file]} evaluation)"
        for lab, (steps, values) in load_curves(study_dir, plan, metric, file).items():
            stats = [mean_ci(values[:, p]) for p in range(values.shape[1])]
            mean = np.array([s[0] for s in stats])
            half = np.nan_to_num(np.array([s[1] for s in stats]))
            ax.plot(steps, mean, label=lab, color=colours[lab])
            ax.fill_between(steps, mean - half, mean + half, color=colours[lab], alpha=0.2)
        ax.set_xlabel("env steps")
        ax.set_title(title)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_deliveries(results: list[dict[str, Any]], labels: list[str], path: Path) -> None:
    """Fig. 7: small and big deliveries per evaluation episode (all seeds pooled)."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for ax, key, title in zip(axes, ("small_delivered", "big_delivered"), ("small boxes", "big boxes")):
        data = [np.concatenate([_values(r, key) for r in results if r["label"] == lab]) for lab in labels]
        ax.boxplot(data, tick_labels=labels)
        ax.set_title(f"{title} delivered per evaluation episode")
        ax.tick_params(axis="x", rotation=30)
        ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_runtime_collisions(summary: dict[str, dict[str, tuple]], labels: list[str], path: Path) -> None:
    """Fig. 8: training seconds per episode (collection + update) and collisions, with 95 % CIs."""
    plt = _plt()
    x = np.arange(len(labels))
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    collect = np.array([summary[lab]["collect_s_per_episode"][0] for lab in labels])
    update = np.array([summary[lab]["update_s_per_episode"][0] for lab in labels])
    ax1.bar(x, collect, label="collection")
    ax1.bar(x, update, bottom=collect, label="updates")
    ax1.set_title("training wall-clock per episode (s)")
    ax1.legend(fontsize=8)
    for off, key, name in ((-0.2, "building_collisions", "building"), (0.2, "uav_collisions", "UAV-UAV")):
        means = [summary[lab][key][0] for lab in labels]
        errs = np.nan_to_num([summary[lab][key][1] for lab in labels])
        ax2.bar(x + off, means, width=0.4, yerr=errs, capsize=3, label=name)
    ax2.set_title("collisions per evaluation episode")
    ax2.legend(fontsize=8)
    for ax in (ax1, ax2):
        ax.set_xticks(x, labels, rotation=30)
        ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ----------------------------------------------------------------------------- the page


def _cell(stat: tuple[float, float, int], digits: int = 2) -> str:
    mean, half, _ = stat
    if not math.isfinite(mean):
        return "–"
    return f"{mean:.{digits}f} ± {half:.{digits}f}" if math.isfinite(half) else f"{mean:.{digits}f}"


def _ranking(summary: dict[str, dict[str, tuple]], key: str) -> str:
    """Labels by decreasing mean of ``key``, "a > b = c" (equal means tie)."""
    order = sorted(summary, key=lambda lab: -summary[lab][key][0])
    text = order[0]
    for prev, lab in zip(order, order[1:]):
        text += (" = " if math.isclose(summary[prev][key][0], summary[lab][key][0]) else " > ") + lab
    return text


def identical_rows(summary: dict[str, dict], labels: list[str]) -> list[list[str]]:
    """Groups of two or more labels whose mean of every metric is the same."""
    groups: dict[tuple, list[str]] = {}
    for lab in labels:
        groups.setdefault(tuple(summary[lab][k][0] for k, _ in METRICS), []).append(lab)
    return [group for group in groups.values() if len(group) > 1]


def _write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    if not rows:
        path.write_text("")
        return
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]), lineterminator="\n")  # as every other CSV here
        w.writeheader()
        for row in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})


def write_report(study_dir: str | Path) -> Path:
    """Write README.md, the CSVs and the figures of the study in ``study_dir``; returns the README."""
    study_dir = Path(study_dir)
    plan, results = load_study(study_dir)
    labels = [lab for lab in plan["labels"] if any(r["label"] == lab for r in results)]
    rows = per_run_rows(results)
    summary = summarise(rows, labels)
    tests = significance(rows, plan["reference"], labels)
    _write_csv(study_dir / "per_run.csv", rows)
    _write_csv(
        study_dir / "summary.csv",
        [
            {"label": lab, "metric": k, "mean": m, "ci95": h, "n_seeds": n}
            for lab in labels
            for k, (m, h, n) in summary[lab].items()
        ],
    )
    _write_csv(study_dir / "significance.csv", tests)
    figs = study_dir / "figures"
    figs.mkdir(exist_ok=True)
    if labels:
        plot_curves(study_dir, plan, figs / "curves.png")
        plot_deliveries(results, labels, figs / "deliveries.png")
        plot_runtime_collisions(summary, labels, figs / "runtime_collisions.png")
    readme = study_dir / "README.md"
    readme.write_text(_page(study_dir, plan, results, labels, summary, tests))
    return readme


def heuristic_summary(plan: dict[str, Any]) -> dict[str, tuple[float, float, int]] | None:
    """metric -> (mean, ci95, n) of the scripted heuristic over the final evaluation's episodes
    (``plan["heuristic"]``, written by ``uavlds compare``; None in a study from before it)."""
    if not plan.get("heuristic"):
        return None
    return {k: mean_ci(_values({"eval": plan["heuristic"]}, k)) for k, _ in METRICS}


def _time_to_half(study_dir, plan, results, train, curves) -> list[str]:
    """The page's section on when each finished run's evaluations during training first
    reached half the heuristic's Score (:func:`first_reached`); none without that reference."""
    reached = first_reached(study_dir, plan)
    finished = {f"{r['label']}_s{r['seed']}" for r in results}
    rows = []
    for lab, runs in reached.items():
        steps = {name: step for name, step in runs.items() if name in finished}
        if not steps:
            continue
        hit = sorted(step for step in steps.values() if step is not None)
        per_seed = ", ".join("–" if steps[n] is None else f"{steps[n]:,}" for n in sorted(steps))
        median = f"{int(np.median(hit)):,}" if hit else "–"
        goal = plan["heuristic_training_eval"][lab]
        rows.append(f"| {lab} | {goal:.2f} | {len(hit)} of {len(steps)} | {per_seed} | {median} |")
    if not rows:
        return []
    return [
        "",
        "## Time to half the heuristic's Score",
        "",
        f"When each run's {curves} evaluations during training (every {train['eval_every']:,} env steps, "
        f"{train['eval_episodes']} worlds of seed {train['eval_seed']}) first scored at least half "
        "of what the scripted heuristic scores on those worlds (the goal of `uavlds bench "
        "time-to-score`); – where a run never did within the budget.",
        "",
        "| algorithm | heuristic Score there | seeds that reached half | first env step, per seed | median of those that did |",
        "|---|---|---|---|---|",
        *rows,
    ]


def _page(study_dir, plan, results, labels, summary, tests) -> str:
    world = next(iter(plan["configs"].values()))["world"]
    heuristic = heuristic_summary(plan)
    curves = CURVE_KINDS[curve_file(study_dir, plan)]
    train = next(iter(plan["configs"].values()))["train"]
    missing = len(plan["runs"]) - len(results)
    lines = [
        f"# {plan['title']}",
        "",
        f"{len(results)} runs ({', '.join(plan['labels'])}; seeds 0..{plan['seeds'] - 1}), "
        f"{plan['budget']:,} env steps each ({train['n_envs']} parallel worlds, updates every "
        f"{train['steps_per_update']} steps). World: {world['n_uavs']} UAVs, {world['map_size']}×{world['map_size']} map, "
        f"{world['n_buildings']} building{'' if world['n_buildings'] == 1 else 's'}, {world['max_small']} small + {world['max_big']} big boxes, "
        f"{world['episode_steps']}-step episodes. Every final checkpoint is evaluated "
        + ("with moves drawn from its policy (seeded)" if plan.get("eval_sample") else "greedily")
        + f" on the same {plan['eval_episodes']} worlds (evaluation seed {plan['eval_seed']}).",
    ]
    if missing:
        lines += ["", f"**{missing} planned runs have no result yet**; the statistics below leave them out."]
    for same in identical_rows(summary, labels):
        text = (
            f"Rows {', '.join(same)} are identical in every metric: their policies acted alike, e.g. "
            "because the budget ended before the first update round (train.learning_starts), so what "
            "sets them apart never acted. Give them a larger budget."
        )
        log.warning("%s", text)
        lines += ["", f"**{text}**"]
    if plan.get("command"):
        lines += [
            "",
            "Reproduce (re-running resumes; finished runs are not retrained):",
            "",
            f"    {plan['command']}",
        ]
    lines += [
        "",
        "## Results (paper Table 3, extended)",
        "",
        "Mean over seeds ± 95 % confidence half-width (Student t, n − 1 degrees of freedom) of each "
        "seed's mean over its evaluation episodes. Return is summed over UAVs. Training time is "
        "the run's wall-clock scaled to one episode; runs shared the machine with each other and "
        "with other work, so it is a noisy measurement.",
        "",
        "| algorithm | seeds | "
        + " | ".join(name for _, name in METRICS)
        + " | train s/episode (collect + update) |",
        "|---" * (len(METRICS) + 3) + "|",
    ]
    for lab in labels:
        s = summary[lab]
        times = f"{_cell(s['train_s_per_episode'])} ({s['collect_s_per_episode'][0]:.2f} + {s['update_s_per_episode'][0]:.2f})"
        lines.append(
            f"| {lab} | {s['score'][2]} | " + " | ".join(_cell(s[k]) for k, _ in METRICS) + f" | {times} |"
        )
    if heuristic:
        lines.append(
            "| *scripted heuristic* | – | " + " | ".join(_cell(heuristic[k]) for k, _ in METRICS) + " | – |"
        )
        lines += [
            "",
            f"The scripted heuristic (`uavlds.heuristic`, no learning) flew the same {heuristic['score'][2]} "
            "worlds; its row is the mean over those episodes ± the 95 % half-width over episodes (it has "
            "no seeds), the yardstick of what these worlds allow.",
        ]
    if tests:
        lines += [
            "",
            f"## {plan['reference']} against each other row",
            "",
            "Welch's two-sided t-test on the per-seed means (unequal variances allowed). Why Welch and "
            "not Mann-Whitney: with the handful of seeds a study like this affords, Mann-Whitney's "
            "smallest attainable p-value is too large to ever reject (3 vs 3 seeds: p ≥ 0.1), while "
            "Welch's test uses the magnitudes; its price is assuming roughly normal seed means. "
            "No correction for multiple comparisons is applied; read p-values near 0.05 as weak evidence.",
            "",
            f"| other | metric | {plan['reference']} | other | difference | t | p |",
            "|---|---|---|---|---|---|---|",
        ]
        for t in tests:
            p = "n/a" if not math.isfinite(t["p"]) else f"{t['p']:.3g}"
            tt = "n/a" if not math.isfinite(t["t"]) else f"{t['t']:.2f}"
            lines.append(
                f"| {t['other']} | {t['metric']} | {t['reference_mean']:.2f} | {t['other_mean']:.2f} | "
                f"{t['difference']:+.2f} | {tt} | {p} |"
            )
    if labels:
        lines += [
            "",
            "## Ranking",
            "",
            f"- by mean Score: {_ranking(summary, 'score')}",
            f"- by mean return: {_ranking(summary, 'return_sum')}",
        ]
        if heuristic and heuristic["score"][0] > 0:
            share = ", ".join(
                f"{lab} {summary[lab]['score'][0] / heuristic['score'][0]:.0%}"
                for lab in sorted(summary, key=lambda lab: -summary[lab]["score"][0])
            )
            lines.append(
                f"- Score as a share of the scripted heuristic's ({heuristic['score'][0]:.2f}): {share}"
            )
        if not plan.get("ablation"):
            lines.append(
                "- the paper (Table 3, average reward): imahac > masac > mappo > maddpg > ddpg, "
                "and imahac > maac (Fig. 6)"
            )
        lines += _time_to_half(study_dir, plan, results, train, curves)
        lines += [
            "",
            "## Figures",
            "",
            f"Learning curves ({curves} evaluations during training; mean and 95 % CI band over seeds; "
            "paper Figs. 5/6):",
            "",
            "![learning curves](figures/curves.png)",
            "",
            "Deliveries per evaluation episode, all seeds pooled (paper Fig. 7):",
            "",
            "![deliveries](figures/deliveries.png)",
            "",
            "Training time per episode and collisions (paper Fig. 8):",
            "",
            "![runtime and collisions](figures/runtime_collisions.png)",
        ]
    notes = study_dir / "notes.md"
    if notes.exists():
        lines += ["", notes.read_text().strip()]
    lines += [
        "",
        "Files: `summary.csv` (the table), `per_run.csv` (every run), `significance.csv`, `study.json` (the plan and configs).",
        "",
    ]
    return "\n".join(lines)
