"""``uavlds bench time-to-score``: how long a learner takes, from scratch, to a useful policy.

Trains ``--algo`` with ``--config`` (a fresh run, the config's schedule) and evaluates the
policy with sampled moves every ``--eval-every`` env steps, on the config's evaluation
worlds (``train.eval_episodes`` episodes from ``train.eval_seed``: what eval_sampled.csv of
a training run holds). The run stops when that Score first reaches ``--target`` times the
scripted heuristic's Score on the same worlds, or when the training time passes
``--budget-minutes`` (wall minutes, or with ``--budget-clock cpu`` the process's CPU minutes:
on a shared machine a wall budget cuts a run off before it had that much of a core).

With ``--out DIR`` the run checkpoints before every evaluation and records its evaluations in
``DIR/time_to_score.json``; ``--resume`` continues a stopped run from there.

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
import contextlib
import dataclasses
import json
import os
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


PROGRESS_NAME = "time_to_score.json"
"""The benchmark's own record in the run directory, rewritten after every evaluation: the
evaluations so far and the CPU time of the training up to the last checkpoint, what
``--resume`` continues from."""


def _save_progress(out: Path, progress: dict) -> None:
    tmp = out / (PROGRESS_NAME + ".tmp")
    tmp.write_text(json.dumps(progress))
    os.replace(tmp, out / PROGRESS_NAME)


def _resumed_progress(out: Path, settings: dict, env_step: int, train_s: float) -> dict:
    """The record of a run resumed at ``env_step``: its evaluations up to that step and the
    CPU time of its training until then. Raises :class:`uavlds.cli.UserError` if the record
    was made with other settings (seed, target, evaluation interval)."""
    from uavlds.cli import UserError

    path = out / PROGRESS_NAME
    fresh = {**settings, "env_steps": 0, "train_s": 0.0, "cpu_s": 0.0, "eval_s": 0.0, "evaluations": []}
    if env_step == 0 or not path.exists():
        return fresh
    try:
        saved = json.loads(path.read_text())
        rows = [r for r in saved["evaluations"] if r["env_steps"] <= env_step]
        cpu_s, eval_s = float(saved["cpu_s"]), float(saved["eval_s"])
        saved_at, saved_train_s = int(saved["env_steps"]), float(saved["train_s"])
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise UserError(f"{path}: unreadable ({e}); delete the run directory and start afresh") from None
    differ = [f"{k} {saved.get(k)} (now {v})" for k, v in settings.items() if saved.get(k) != v]
    if differ:
        raise UserError(
            f"{out}: a time-to-score run with another {', '.join(differ)}; resume it with its own or pick a new --out"
        )
    if saved_at != env_step:  # the checkpoint and the record are of different steps
        at = [r for r in rows if r["env_steps"] == env_step]
        # That step's evaluation knows its CPU time; else (stopped between the checkpoint and
        # the record) the training's CPU per wall second so far times the checkpoint's.
        cpu_s = at[0]["train_cpu_minutes"] * 60 if at else cpu_s * train_s / max(saved_train_s, 1e-9)
    return {
        **fresh,
        "env_steps": env_step,
        "train_s": train_s,
        "cpu_s": cpu_s,
        "eval_s": eval_s,
        "evaluations": rows,
    }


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
    resume: bool = False,
    signals: bool = False,
) -> dict:
    """Train ``run`` into ``out`` until the sampled Score reaches ``target`` x the heuristic's
    or the training time passes ``budget_s`` (seconds of ``budget_clock``: ``wall`` or ``cpu``,
    the process's CPU time over the training); ``report`` gets each evaluation's row.

    The trainer saves a checkpoint before every evaluation, and ``out/time_to_score.json``
    records the evaluations; ``resume`` continues a run that was stopped (its evaluations so
    far are reported again), as if it had not been. With ``signals`` Ctrl-C or SIGTERM stops
    the run after the current env step with a checkpoint (the result says ``stopped``)."""
    from uavlds.learn.common.trainer import Trainer, stop_on_signals

    t = run.train
    if t.eval_episodes < 1:
        from uavlds.cli import UserError

        raise UserError("train.eval_episodes: time-to-score needs at least one evaluation episode")
    goal = target * heuristic_score(run.world, t.eval_episodes, t.eval_seed)
    # The trainer's own evaluations off (the benchmark evaluates); it checkpoints at the end
    # of every train() call, i.e. before each of the benchmark's evaluations.
    quiet = dataclasses.replace(t, eval_every=0, checkpoint_every=0, eval_episodes=0, keep_best=False)
    trainer = Trainer(
        dataclasses.replace(run, train=quiet), seed, out, resume=resume, progress=False, device=device
    )
    settings = {"seed": seed, "target": target, "eval_every": eval_every}
    stopped = False
    try:
        progress = _resumed_progress(out, settings, trainer.env_step, trainer.collect_s + trainer.update_s)
        rows = progress["evaluations"]
        for row in rows:
            report(row)
        with stop_on_signals(trainer) if signals else contextlib.nullcontext():
            while not (rows and rows[-1]["score"] >= goal):
                # Evaluations every eval_every steps; a resumed run trains on to the next one
                # (or evaluates at once a checkpoint saved just before its evaluation).
                last = rows[-1]["env_steps"] if rows else 0
                if rows and (last >= t.total_steps or _spent(progress, trainer, budget_clock) >= budget_s):
                    break
                if trainer.env_step < min(last + eval_every, t.total_steps):
                    c0 = time.process_time()
                    trainer.train(min(last + eval_every, t.total_steps))
                    progress["cpu_s"] += time.process_time() - c0
                    progress["env_steps"] = trainer.env_step
                    progress["train_s"] = trainer.collect_s + trainer.update_s
                    _save_progress(out, progress)
                    if trainer.stop_requested:  # Ctrl-C: checkpointed; --resume goes on from there
                        stopped = True
                        break
                e0 = time.perf_counter()
                score = sampled_score(trainer, t.eval_episodes, t.eval_seed)
                progress["eval_s"] += time.perf_counter() - e0
                rows.append(
                    {
                        "env_steps": trainer.env_step,
                        "train_minutes": (trainer.collect_s + trainer.update_s) / 60,
                        "train_cpu_minutes": progress["cpu_s"] / 60,
                        "score": score,
                    }
                )
                _save_progress(out, progress)
                report(rows[-1])
    finally:
        trainer.close()
    reached = rows[-1] if rows and rows[-1]["score"] >= goal else None
    return {
        "goal_score": goal,
        "heuristic_score": goal / target if target else float("nan"),
        "reached": reached is not None,
        "stopped": stopped,
        "stopped_at": trainer.env_step if stopped else None,
        "env_steps": reached["env_steps"] if reached else None,
        "train_minutes": reached["train_minutes"] if reached else None,
        "train_cpu_minutes": reached["train_cpu_minutes"] if reached else None,
        "evaluations": rows,
        "eval_minutes": progress["eval_s"] / 60,
        "collect_minutes": trainer.collect_s / 60,
        "update_minutes": trainer.update_s / 60,
    }


def _spent(progress: dict, trainer, budget_clock: str) -> float:
    """Seconds of training so far on the budget's clock."""
    return progress["cpu_s"] if budget_clock == "cpu" else trainer.collect_s + trainer.update_s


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
        f"evaluations every {eval_every} steps",
        flush=True,
    )

    if args.resume and not args.out:
        from uavlds.cli import UserError

        raise UserError("--resume continues the run in --out DIR: name it")

    def report(row: dict) -> None:
        print(
            f"  {row['env_steps']:>9d} steps  {row['train_minutes']:7.2f} min "
            f"({row['train_cpu_minutes']:7.2f} CPU-min)  score {row['score']:6.2f}",
            flush=True,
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
            resume=args.resume,
            signals=True,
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
    elif result["stopped"]:
        print(
            f"  stopped at {result['stopped_at']} env steps with a checkpoint in {args.out or 'a temporary directory'}"
            + (
                ": continue with the same command and --resume"
                if args.out
                else " (gone; --out DIR keeps a run)"
            )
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
    return 130 if result["stopped"] else 0
