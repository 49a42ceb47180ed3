"""Learning curves of training runs, grouped by configuration: mean and band over seeds.

Like the paper's Fig. 5 and 6: one line per algorithm (runs that differ only in the seed
form one group), the band spanning the seeds' minimum to maximum, x in env steps.
"""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path

import numpy as np
import yaml

from uavlds.cli import UserError
from uavlds.learn.common.config import normalised_run_config

SOURCES = {
    "eval": "greedy evaluation episodes",
    "eval_sampled": "sampled evaluation episodes",
    "train": "training episodes",
    "losses": "the learner's losses per update round",
}
"""``--source``: the CSV of a run directory that a plot reads, and how its title names it.
``losses`` reads the run's TensorBoard ``losses/`` scalars (entropy, q_mean, q_loss, ...), or a
losses.csv where there is no tb/ (the copies under results/)."""

LABELS = {
    "return_sum": "episode return (sum over UAVs)",
    "return_per_agent": "episode return per UAV",
    "score": "Score = N_small + 1.5 N_big",
    "small_delivered": "small boxes delivered",
    "big_delivered": "big boxes delivered",
    "building_collisions": "building collisions",
    "uav_collisions": "UAV-UAV collisions",
    "entropy": "policy entropy (nats, mean over UAVs)",
    "q_mean": "mean Q of the replayed actions",
    "q_loss": "critic loss (weighted, as minimised)",
    "td_sq": "squared TD error (unweighted)",
}


def read_losses(run: Path) -> dict[str, np.ndarray]:
    """A run's TensorBoard ``losses/<name>`` scalars as columns ``env_step``, ``<name>``...

    Every tag is written at the same steps (one row per update round). A resumed run writes a
    new event file from its checkpoint's step on (SummaryWriter ``purge_step``): each file, in
    the order written, replaces every step from its first one on."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    series: dict[str, dict[int, float]] = {}
    for path in _event_files(run / "tb"):
        ea = EventAccumulator(str(path), size_guidance={"scalars": 0})
        ea.Reload()
        tags = [t for t in ea.Tags()["scalars"] if t.startswith("losses/")]
        for tag in tags:
            events = ea.Scalars(tag)
            first = min(e.step for e in events)
            kept = {k: v for k, v in series.get(tag, {}).items() if k < first}
            series[tag] = kept | {e.step: e.value for e in events}
    if not series:
        raise UserError(f"{run / 'tb'}: no losses/ scalars (has the run done an update round yet?)")
    steps = sorted(next(iter(series.values())))
    cols = {"env_step": np.array(steps, dtype=float)}
    for tag, values in series.items():
        cols[tag.removeprefix("losses/")] = np.array([values.get(step, np.nan) for step in steps])
    return cols


def _event_files(tb: Path) -> list[Path]:
    """The event files of a TensorBoard folder in the order they were written. Their names
    (``events.out.tfevents.TIME.HOST.PID.N``) sort wrongly as text, which TensorBoard's own
    directory reader does: a process's 10th writer (N = 10) comes before its 9th."""

    def written(path: Path) -> tuple[int, int]:
        parts = path.name.split(".")
        return int(parts[3]), int(parts[-1]) if parts[-1].isdigit() else 0

    return sorted(
        (p for p in tb.glob("events.out.tfevents.*") if p.name.split(".")[3].isdigit()), key=written
    )


def _read_run(run: Path, source: str) -> tuple[dict, dict[str, np.ndarray]]:
    cfg_file, data_file = run / "config.yaml", run / f"{source}.csv"
    from_tb = source == "losses" and (run / "tb").is_dir()
    if not cfg_file.is_file() or not (from_tb or data_file.is_file()):
        need = "tb/ or losses.csv" if source == "losses" else f"{source}.csv"
        raise UserError(f"{run}: not a training run (needs config.yaml and {need})")
    saved = yaml.safe_load(cfg_file.read_text())
    # Read as this code version reads it, so runs written before a config field existed
    # group with later seeds of the same settings.
    cfg = normalised_run_config(saved) or saved
    if from_tb:
        return cfg, read_losses(run)
    with open(data_file) as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise UserError(f"{data_file}: no rows yet")
    cols = {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}
    return cfg, cols


def _label(cfg: dict) -> str:
    """The algorithm's name, plus the settings where it differs from its preset (ablations)."""
    from uavlds.learn.registry import algo_config

    name = cfg["algo_name"]
    preset = dataclasses.asdict(algo_config(name))
    diff = [f"{k}={v}" for k, v in cfg["algo"].items() if preset.get(k) != v]
    return f"{name} ({', '.join(diff)})" if diff else name


def _flat(d: dict, prefix: str = "") -> dict[str, object]:
    out: dict[str, object] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _distinguish(labels: dict[str, str], configs: dict[str, dict]) -> dict[str, str]:
    """Groups that share a label (same algorithm and algo settings) get the world and train
    settings in which they differ appended, e.g. ``maac (world.rewards.travel_target=hub)``."""
    out = dict(labels)
    for label in set(labels.values()):
        keys = [k for k, v in labels.items() if v == label]
        if len(keys) < 2:
            continue
        flats = {k: _flat({s: configs[k][s] for s in ("world", "train")}) for k in keys}
        fields = {f for k in keys for f in flats[k]}
        differ = sorted(f for f in fields if len({str(flats[k].get(f)) for k in keys}) > 1)
        for k in keys:
            diff = ", ".join(f"{f}={flats[k].get(f)}" for f in differ)
            out[k] = f"{label} ({diff})"
    return out


def _smooth(y: np.ndarray, window: int) -> np.ndarray:
    if window <= 1 or len(y) < 2:
        return y
    kernel = np.ones(min(window, len(y)))
    return np.convolve(y, kernel, "same") / np.convolve(np.ones_like(y), kernel, "same")


def plot_runs(
    runs: list[str],
    out: str,
    metrics: list[str],
    source: str = "eval",
    smooth: int = 1,
    per_run: bool = False,
) -> list[str]:
    """Write a PNG with one panel per metric and one line (mean, min-max band) per group;
    with ``per_run`` one line per run instead, named by its directory (to tell seeds apart).
    Returns the legend's names."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups: dict[str, list[dict[str, np.ndarray]]] = {}
    labels: dict[str, str] = {}
    configs: dict[str, dict] = {}
    for run in runs:
        cfg, cols = _read_run(Path(run), source)
        key = json.dumps({k: cfg[k] for k in ("algo_name", "algo", "world", "train")}, sort_keys=True)
        if per_run:
            key = run
        groups.setdefault(key, []).append(cols)
        labels[key], configs[key] = (Path(run).name if per_run else _label(cfg)), cfg
    if not per_run:
        labels = _distinguish(labels, configs)
    for m in metrics:
        for seeds in groups.values():
            if m not in seeds[0]:
                raise UserError(f"{m}: no such column (have: {', '.join(seeds[0])})")
    fig, axes = plt.subplots(1, len(metrics), figsize=(5.2 * len(metrics), 4.0), squeeze=False)
    for ax, m in zip(axes[0], metrics):
        for key, seeds in groups.items():
            # common x: the steps every seed has reached; each seed interpolated onto it
            end = min(s["env_step"][-1] for s in seeds)
            x = np.unique(np.concatenate([s["env_step"][s["env_step"] <= end] for s in seeds]))
            ys = np.stack([_smooth(np.interp(x, s["env_step"], s[m]), smooth) for s in seeds])
            name = labels[key] if per_run else f"{labels[key]} ({len(seeds)} seed{'s' * (len(seeds) > 1)})"
            line = ax.plot(x, ys.mean(0), label=name)
            if len(seeds) > 1:
                ax.fill_between(x, ys.min(0), ys.max(0), color=line[0].get_color(), alpha=0.2, linewidth=0)
        ax.set_xlabel("env steps")
        ax.set_ylabel(LABELS.get(m, m))
        ax.grid(alpha=0.3)
    # One legend under the panels: labels that name settings are too long for a panel.
    handles, names = axes[0][0].get_legend_handles_labels()
    one_per_row = max(map(len, names)) > 60
    fig.legend(handles, names, loc="lower center", ncol=1 if one_per_row else 3, fontsize=8)
    kind = SOURCES[source]
    lines = "one line per run" if per_run else "line: mean over seeds, band: min-max"
    fig.suptitle(f"Learning curves ({kind}; {lines})", fontsize=10)
    fig.tight_layout(rect=(0, 0.06 * len(names) if one_per_row else 0.1, 1, 1))
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return names
