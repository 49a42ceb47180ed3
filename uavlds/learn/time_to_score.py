"""``uavlds bench time-to-score``: how long a learner takes, from scratch, to a useful policy.

Trains ``--algo`` with ``--config`` (a fresh run, the config's schedule) and evaluates the
policy with sampled moves every ``--eval-every`` env steps, on the config's evaluation
worlds (``train.eval_episodes`` episodes from ``train.eval_seed``: what eval_sampled.csv of
a training run holds). The run stops when that Score first reaches ``--target`` times the
scripted heuristic's Score on the same worlds, or when the training time passes
``--budget-minutes`` (wall minutes, or with ``--budget-clock cpu`` the process's CPU minutes:
on a shared machine a wall budget cuts a run off before it had that much of a core).

The times are of training only (collection and updates, the trainer's ``collect_s`` and
``update_s``): the evaluations are the benchmark's, not the learner's, and are reported
apart. Next to each wall time: the process's CPU time over the same training (all its
threads), so a run on a shared machine says what it would take with the cores to itself
(at one thread, wall = CPU time on an idle machine). Then env steps, the machine (CPU
model, vector units, threads, device), the load average, and this CPU's fp32 matmul peak
measured before and after the training: a cloud host's speed moves (the same AMD EPYC's
peak measured 46-93 GFLOP/s within one day), so compare two runs' minutes only at similar
peaks.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
import time
from pathlib import Path

from uavlds.learn.common.config import load_run_config
from uavlds.learn.common.nets import machine, resolve_device, setup_cpu


def heuristic_score(world, episodes: int, seed: int) -> float:
    """Mean Score of the scripted heuristic on the evaluation worlds."""
    from uavlds.evaluation import evaluate
    from uavlds.heuristic import HeuristicPolicy

    result = evaluate(lambda env: HeuristicPolicy(env.world), world, episodes, seed, name="heuristic")
    return float(result.summary()["score"]["mean"])


def sampled_score(trainer, episodes: int, seed: int) -> float:
    """Mean Score of the trainer's policy with sampled moves on ``episodes`` evaluation worlds
    from ``seed`` (the policy of ``uavlds eval --checkpoint --sample --seed SEED``)."""
    from uavlds.evaluation import evaluate
    from uavlds.learn.checkpoint import CheckpointPolicy
    from uavlds.learn.common.nets import eval_mode

    env = trainer.env
    meta = {"n_agents": env.n_agents, "obs_dim": env.obs_size}
    with eval_mode(trainer.algo.actor):
        policy = CheckpointPolicy(trainer.algo.actor, meta, sample_seed=seed)
        result = evaluate(policy, trainer.run.world, episodes, seed, name=trainer.run.algo)
    return float(result.summary()["score"]["mean"])


def time_to_score(
    run,
    seed: int,
    out: Path,
    target: float,
    budget_s: float,
    eval_every: int,
    device,
    report=lambda row: None,
    budget_clock: str = "wall",
) -> dict:
    """Train ``run`` into ``out`` until the sampled Score reaches ``target`` x the heuristic's
    or the training time passes ``budget_s`` (seconds of ``budget_clock``: ``wall`` or ``cpu``,
    the process's CPU time over the training); ``report`` gets each evaluation's row."""
    from uavlds.learn.common.trainer import Trainer

    t = run.train
    if t.eval_episodes < 1:
        from uavlds.cli import UserError

        raise UserError("train.eval_episodes: time-to-score needs at least one evaluation episode")
    goal = target * heuristic_score(run.world, t.eval_episodes, t.eval_seed)
    # The trainer's own evaluations and checkpoints off: the benchmark evaluates.
    quiet = dataclasses.replace(t, eval_every=0, checkpoint_every=0, eval_episodes=0, keep_best=False)
    trainer = Trainer(dataclasses.replace(run, train=quiet), seed, out, progress=False, device=device)
    rows, reached, eval_s, cpu_s = [], None, 0.0, 0.0
    try:
        while trainer.env_step < t.total_steps:
            c0 = time.process_time()
            trainer.train(min(trainer.env_step + eval_every, t.total_steps))
            cpu_s += time.process_time() - c0
            e0 = time.perf_counter()
            score = sampled_score(trainer, t.eval_episodes, t.eval_seed)
            eval_s += time.perf_counter() - e0
            train_s = trainer.collect_s + trainer.update_s
            row = {
                "env_steps": trainer.env_step,
                "train_minutes": train_s / 60,
                "train_cpu_minutes": cpu_s / 60,
                "score": score,
            }
            rows.append(row)
            report(row)
            if score >= goal:
                reached = row
                break
            if (cpu_s if budget_clock == "cpu" else train_s) >= budget_s:
                break
    finally:
        trainer.close()
    return {
        "goal_score": goal,
        "heuristic_score": goal / target if target else float("nan"),
        "reached": reached is not None,
        "env_steps": reached["env_steps"] if reached else None,
        "train_minutes": reached["train_minutes"] if reached else None,
        "train_cpu_minutes": reached["train_cpu_minutes"] if reached else None,
        "evaluations": rows,
        "eval_minutes": eval_s / 60,
        "collect_minutes": trainer.collect_s / 60,
        "update_minutes": trainer.update_s / 60,
    }


def cpu_matmul_peak_gflops() -> float:
    """This CPU's fp32 matmul peak at the process's torch threads, GFLOP/s of wall clock
    (``bench learn``'s measurement; a second or two)."""
    import torch

    from uavlds.learn.bench import matmul_peak_flops

    return matmul_peak_flops(torch.float32)[0] / 1e9


def run_time_to_score(args: argparse.Namespace) -> int:
    device = resolve_device(args.device)
    setup_cpu(args.threads)
    run = load_run_config(args.config, args.algo)
    eval_every = args.eval_every or run.train.eval_every or 20_000
    print(
        f"uavlds bench time-to-score: {run.algo}, {args.config}, target {args.target:g} x the heuristic's "
        f"sampled Score, budget {args.budget_minutes:g} {args.budget_clock} min of training, "
        f"evaluations every {eval_every} steps"
    )

    def report(row: dict) -> None:
        if not args.json:
            print(
                f"  {row['env_steps']:>9d} steps  {row['train_minutes']:7.2f} min "
                f"({row['train_cpu_minutes']:7.2f} CPU-min)  score {row['score']:6.2f}"
            )

    peak = {"before": cpu_matmul_peak_gflops()}
    with tempfile.TemporaryDirectory(prefix="uavlds-tts-") as tmp:
        out = Path(args.out) if args.out else Path(tmp) / "run"
        result = time_to_score(
            run,
            args.seed,
            out,
            args.target,
            args.budget_minutes * 60,
            eval_every,
            device,
            report,
            budget_clock=args.budget_clock,
        )
    peak["after"] = cpu_matmul_peak_gflops()
    m = {**machine(), "device": str(device), "fp32_matmul_peak_gflops": peak}
    result = {
        "algo": run.algo,
        "config": args.config,
        "target": args.target,
        "seed": args.seed,
        "budget_minutes": args.budget_minutes,
        "budget_clock": args.budget_clock,
        **result,
    }
    result["machine"] = m
    print(
        f"  machine: {m['cpu']} ({' '.join(m['vector_units'])}), {m['threads']} threads, {m['device']}, "
        f"load {m['load_1min']:.2f} on {m['cpus']} CPUs, fp32 matmul peak {peak['before']:.0f} GFLOP/s "
        f"before and {peak['after']:.0f} after (the host's speed: compare runs at similar peaks)"
    )
    print(f"  heuristic Score {result['heuristic_score']:.2f}, goal {result['goal_score']:.2f}")
    if result["reached"]:
        print(
            f"  reached at {result['env_steps']} env steps after {result['train_minutes']:.2f} min of training "
            f"({result['train_cpu_minutes']:.2f} CPU-min)"
        )
    else:
        last = result["evaluations"][-1] if result["evaluations"] else {"env_steps": 0, "score": float("nan")}
        print(f"  not reached within the budget: {last['env_steps']} steps, last Score {last['score']:.2f}")
    print(
        f"  training {result['collect_minutes'] + result['update_minutes']:.2f} min (collect "
        f"{result['collect_minutes']:.2f}, update {result['update_minutes']:.2f}), evaluations "
        f"{result['eval_minutes']:.2f} min"
    )
    if args.json:
        print(json.dumps(result))
    return 0
