"""``uavlds train``, ``uavlds plot``, ``uavlds bench learn`` and ``uavlds bench time-to-score``.

torch is imported inside the handlers only, so that ``uavlds eval --policy heuristic`` and
``uavlds --help`` never load it.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from uavlds.cli import UserError
from uavlds.learn.plot import SOURCES
from uavlds.learn.registry import ALGORITHMS


def register(commands) -> None:
    p = commands.add(
        "train",
        "train IMAHAC, MAAC or a baseline (MASAC, MAPPO, MADDPG, DDPG) on UAV-LDS (metrics CSV + "
        "TensorBoard + checkpoints in --out)",
        _train,
    )
    p.add_argument("--algo", choices=ALGORITHMS, help="algorithm to train (--resume: the run's)")
    p.add_argument(
        "--config", help="training config YAML (train:, algo:, world: sections; --resume: the run's)"
    )
    p.add_argument(
        "--seed", type=int, default=None, help="seed of the worlds, the networks and the sampling (default 0)"
    )
    p.add_argument(
        "--steps", type=int, default=None, help="env steps to train for (default: train.total_steps)"
    )
    p.add_argument("--out", required=True, help="run directory, e.g. runs/imahac_s0")
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in --out from its last checkpoint, with the algo, config, seed and "
        "threads it records (giving others is refused)",
    )
    p.add_argument(
        "--threads",
        type=int,
        default=None,
        help="torch threads (default 1: more only slow these small networks down on a busy machine; "
        "0: torch's default; --resume: the run's)",
    )
    _device_argument(p)
    p.add_argument("--no-progress", action="store_true", help="no progress bar (for logs)")

    p = commands.add("plot", "learning curves of runs: mean and band over seeds (paper Fig. 5/6)", _plot)
    p.add_argument("runs", nargs="+", help="run directories; runs of the same algo are grouped as seeds")
    p.add_argument("--out", default="curves.png", help="PNG to write")
    p.add_argument(
        "--metric",
        action="append",
        default=None,
        help="column(s) of the --source to plot (default: return_sum, score, building_collisions; "
        "for --source losses: entropy, q_mean)",
    )
    p.add_argument(
        "--source",
        choices=tuple(SOURCES),
        default="eval",
        help="greedy evaluations (eval.csv), sampled ones (eval_sampled.csv), training episodes "
        "(train.csv), or the learner's losses (tb/: --metric entropy, q_mean, q_loss, ...)",
    )
    p.add_argument("--smooth", type=int, default=1, help="moving-average window in points")
    p.add_argument(
        "--per-run",
        action="store_true",
        help="one line per run (named by its directory) instead of per config",
    )

    p = commands.add_bench(
        "learn", "update rounds/s, rollout steps/s and seconds per episode of a learner", _bench
    )
    p.add_argument("--algo", choices=ALGORITHMS, default="imahac")
    p.add_argument(
        "--config",
        default=None,
        help="training config (default: configs/paper.yaml's world and schedule; its algo: section "
        "for MAAC and IMAHAC, a baseline's own defaults)",
    )
    p.add_argument("--threads", type=int, default=2, help="torch threads")
    p.add_argument("--rounds", type=int, default=30, help="update rounds to time")
    _device_argument(p)

    p.add_argument(
        "--precision",
        choices=("auto", "bf16", "fp32"),
        default=None,
        help="override the config's algo.precision (MAAC, IMAHAC)",
    )
    p.add_argument(
        "--reference",
        action="store_true",
        help="also time the straightforward MAAC round (per-agent modules, loops, as the reference code) "
        "alternately with ours, and print the ratio",
    )

    p = commands.add_bench(
        "time-to-score",
        "train from scratch until the sampled evaluation reaches --target x the heuristic's Score; "
        "wall minutes and env steps",
        _time_to_score,
    )
    p.add_argument("--algo", choices=ALGORITHMS, required=True)
    p.add_argument(
        "--config", required=True, help="training config (its world, schedule and evaluation worlds)"
    )
    p.add_argument(
        "--target", type=float, default=0.5, help="fraction of the heuristic's Score (default 0.5)"
    )
    p.add_argument(
        "--budget-minutes",
        type=float,
        default=60.0,
        help="give up after this much training time (default 60)",
    )
    p.add_argument(
        "--budget-clock",
        choices=("wall", "cpu"),
        default="wall",
        help="what --budget-minutes counts: wall minutes (default) or the process's CPU minutes "
        "(on a shared machine: what the run would get with its cores to itself)",
    )
    p.add_argument(
        "--eval-every",
        type=int,
        default=None,
        help="env steps between evaluations (default: train.eval_every)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    p.add_argument(
        "--out",
        default=None,
        help="keep the run here (default: a temporary directory); it checkpoints before every evaluation",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the stopped run in --out (same --algo, --config, --seed, --target, --eval-every)",
    )
    _device_argument(p)


def _time_to_score(args: argparse.Namespace) -> int:
    from uavlds.learn.time_to_score import run_time_to_score

    return run_time_to_score(args)


def _device_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--device",
        default="cpu",
        help="where the networks, optimisers and sampled batches live: auto (CUDA if torch sees a GPU), "
        "cpu (default) or cuda[:i]; the worlds always run on the CPU",
    )


def _train(args: argparse.Namespace) -> int:
    import logging

    from uavlds.learn.common.config import load_run_config
    from uavlds.learn.common.nets import resolve_device, setup_cpu
    from uavlds.learn.common.trainer import Trainer, stop_on_signals

    device = resolve_device(args.device)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    recorded = _recorded_run(Path(args.out)) if args.resume else None
    if recorded is None:
        if args.algo is None or args.config is None:
            raise UserError(
                "--algo and --config: needed to start a run (--resume of a run reads them from its directory)"
            )
        setup_cpu(1 if args.threads is None else args.threads)
        run, seed = load_run_config(args.config, args.algo), args.seed or 0
    else:
        run, seed = _resumed_run(args, recorded)
    trainer = Trainer(run, seed, args.out, resume=args.resume, progress=not args.no_progress, device=device)
    try:
        with stop_on_signals(trainer):
            metrics = trainer.train(args.steps)
    finally:
        trainer.close()
    if metrics:
        print(
            f"final evaluation at {trainer.env_step} steps: return {metrics['return_sum']:.1f}, "
            f"score {metrics['score']:.2f}, deliveries {metrics['small_delivered']:.1f}+{metrics['big_delivered']:.1f}, "
            f"collisions {metrics['building_collisions']:.1f} building / {metrics['uav_collisions']:.1f} UAV"
        )
    if trainer.best_score > float("-inf"):
        print(
            f"best evaluation: score {trainer.best_score:.2f}, networks in {args.out}/best.pt "
            "(report it with uavlds eval --seed other than train.eval_seed)"
        )
    return 0


def _recorded_run(out: Path) -> dict | None:
    """The run directory's record of how it started (``config.yaml``: run config, seed,
    threads), or None where there is no run to resume."""
    import yaml

    from uavlds.learn.checkpoint import has_checkpoint

    if not has_checkpoint(out) or not (out / "config.yaml").is_file():
        return None
    recorded = yaml.safe_load((out / "config.yaml").read_text())
    if not isinstance(recorded, dict) or "algo_name" not in recorded:
        raise UserError(
            f"{out}/config.yaml: not the record of a training run; resume with --algo and --config"
        )
    return recorded


def _resumed_run(args: argparse.Namespace, recorded: dict) -> tuple[Any, int]:
    """The run config and seed to resume with: the run's own. A different --algo, --seed or
    --threads is refused (the run would not continue as it would have uninterrupted); a
    --config is compared field by field with the checkpoint's by the trainer."""
    import torch

    from uavlds.learn.common.config import load_run_config, run_config_from_dict
    from uavlds.learn.common.nets import setup_cpu

    algo, seed, threads = recorded["algo_name"], recorded.get("seed", 0), recorded.get("threads")
    for flag, given, own in (("--algo", args.algo, algo), ("--seed", args.seed, seed)):
        if given is not None and given != own:
            raise UserError(
                f"{flag} {given}: the run in {args.out} was trained with {own}; omit {flag} to resume it"
            )
    setup_cpu(args.threads if args.threads is not None else threads)
    if threads is not None and torch.get_num_threads() != threads:
        raise UserError(
            f"--threads {args.threads}: the run in {args.out} was trained with {threads} torch threads "
            f"({torch.get_num_threads()} now), and resumes bit for bit only with them; omit --threads"
        )
    if args.config is not None:
        return load_run_config(args.config, algo), seed
    sections = {k: recorded[k] for k in ("train", "algo", "world") if k in recorded}
    return run_config_from_dict(algo, sections), seed


def _plot(args: argparse.Namespace) -> int:
    from uavlds.learn.plot import plot_runs

    default = (
        ["entropy", "q_mean"] if args.source == "losses" else ["return_sum", "score", "building_collisions"]
    )
    metrics = args.metric or default
    plot_runs(args.runs, args.out, metrics, source=args.source, smooth=args.smooth, per_run=args.per_run)
    print(f"wrote {args.out}")
    return 0


def _bench(args: argparse.Namespace) -> int:
    from uavlds.learn.bench import run_bench

    return run_bench(args)
