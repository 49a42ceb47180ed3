"""``uavlds bench learn``: how fast a learner trains on this machine.

* update rounds/s: one round = critic step, the N policies' step and the soft target update
  on a batch of ``batch_size`` (1024 in configs/paper.yaml) joint transitions;
* rollout env steps/s: the trainer's collection loop (batched ``act`` with sampling,
  ``VectorEnv.step``, replay push) without updates;
* seconds per 1000-step episode of the config's schedule, collection and updates apart;
* FLOPs of one round (torch's FlopCounterMode: matmuls forward and backward) and the
  fraction of this machine's measured matmul peak (bf16 or fp32, as the config computes);
* whether IMAHAC's contributions act on the timed batches: ``dissim_active_fraction`` (the
  share of pairs of agents with a non-zero dissimilarity weight, mean over the rounds) and
  ``tt_per_time_factor`` (min, median, max of TT-PER's ``1 - e^{-K T}`` over the sampled
  slots); null where the config has no such piece.

The JSON holds wall-clock figures. On a shared machine they measure the load as much as the
code, so the table also gives each figure per CPU-second of this process (time.process_time):
with one thread that is close to what an idle core would take.

The replay is filled with random transitions of the right shapes: an update costs the same
whatever the numbers.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from uavlds.learn.common.config import load_run_config
from uavlds.learn.common.nets import setup_cpu

DEFAULT_CONFIG = Path(__file__).resolve().parents[2] / "configs" / "paper.yaml"


def matmul_peak_flops(dtype: torch.dtype, n: int = 2048, reps: int = 5) -> tuple[float, float]:
    """Best FLOP/s of an n x n x n matmul over ``reps`` runs (after a warm-up), per wall-clock
    second and per CPU second of this process."""
    a, b = torch.randn(n, n, dtype=dtype), torch.randn(n, n, dtype=dtype)
    a @ b
    best_wall = best_cpu = float("inf")
    for _ in range(reps):
        w0, c0 = time.perf_counter(), time.process_time()
        a @ b
        best_wall = min(best_wall, time.perf_counter() - w0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    return 2 * n**3 / best_wall, 2 * n**3 / max(best_cpu, 1e-9)


def _fill(buffer, n: int, rng: np.random.Generator) -> None:
    na, d = buffer.n_agents, buffer.obs_dim
    for _ in range(0, n, 1000):
        buffer.push(
            rng.normal(size=(1000, na, d)).astype(np.float32),
            rng.integers(0, 7, (1000, na)),
            rng.normal(size=(1000, na)).astype(np.float32),
            rng.normal(size=(1000, na, d)).astype(np.float32),
            rng.random(1000) < 0.01,
            np.zeros(1000, bool),
        )


def bench_updates(algo, buffer, rounds: int) -> tuple[float, float, float, dict]:
    """(wall seconds per round, CPU seconds per round, FLOPs per round, what acted) of
    ``algo.update_step`` on sampled batches (medians over ``rounds``; the last item as
    :func:`acting`)."""
    from torch.utils.flop_counter import FlopCounterMode

    batch_size = algo.cfg.batch_size
    for _ in range(3):  # warm-up: allocator, oneDNN kernels
        algo.update_step(buffer.sample(batch_size, algo.rng))
    counter = FlopCounterMode(display=False)
    with counter:
        algo.update_step(buffer.sample(batch_size, algo.rng))
    wall, cpu, active, factors = [], [], [], []
    for _ in range(rounds):
        w0, c0 = time.perf_counter(), time.process_time()
        batch = buffer.sample(batch_size, algo.rng)
        logs, td_sq = algo.update_step(batch)
        if buffer.priority is not None:
            factors.append(buffer.time_factors(batch.index))  # as sampled, before the refresh
            buffer.update_priorities(batch.index, td_sq)
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
        active.append(logs.get("dissim_active_fraction"))
    return (
        float(np.median(wall)),
        float(np.median(cpu)),
        float(counter.get_total_flops()),
        acting(active, factors),
    )


def acting(active: list[float | None], factors: list[np.ndarray]) -> dict:
    """``dissim_active_fraction``: the mean of the rounds' shares (None without the layer);
    ``tt_per_time_factor``: {min, median, max} over every sampled slot (None without TT-PER)."""
    spread = None
    if factors:
        f = np.concatenate(factors)
        spread = {"min": float(f.min()), "median": float(np.median(f)), "max": float(f.max())}
    shares = [a for a in active if a is not None]
    return {
        "dissim_active_fraction": float(np.mean(shares)) if shares else None,
        "tt_per_time_factor": spread,
    }


def bench_rollout(algo, run, steps: int) -> tuple[float, float]:
    """Env steps per wall-clock and per CPU second of the trainer's collection loop (no updates)."""
    from uavlds.env import VectorEnv

    t = run.train
    env = VectorEnv(t.n_envs, run.world, seed=0)
    buffer = algo.make_buffer(max(steps, 1000), env.n_agents, env.obs_size)
    obs = env.reset()
    for _ in range(20):  # warm-up (JIT, allocator)
        obs, *_ = env.step(algo.act(obs, explore=True))
    iters = max(1, steps // t.n_envs)
    w0, c0 = time.perf_counter(), time.process_time()
    for _ in range(iters):
        actions = algo.act(obs, explore=True)
        next_obs, rew, term, trunc, info = env.step(actions)
        buffer.push(obs, actions, rew, info["final_obs"], term, trunc)
        obs = next_obs
    n = iters * t.n_envs
    return n / (time.perf_counter() - w0), n / max(time.process_time() - c0, 1e-9)


def run_bench(args: argparse.Namespace) -> int:
    import os

    from uavlds.layout import ObservationLayout
    from uavlds.learn.registry import build

    setup_cpu(args.threads)
    run = load_run_config(args.config or DEFAULT_CONFIG, args.algo)
    world = run.world
    d = ObservationLayout(world.n_uavs).size
    algo = build(run.algo, run.algo_cfg, world.n_uavs, d, 7, seed=0)
    buffer = algo.make_buffer(20_000, world.n_uavs, d, run.train.buffer_obs_dtype)
    _fill(buffer, 20_000, np.random.default_rng(0))
    round_s, round_cpu_s, flops, acted = bench_updates(algo, buffer, args.rounds)
    rollout, rollout_cpu = bench_rollout(algo, run, steps=2000)
    per_episode_rounds = world.episode_steps / run.train.steps_per_update * run.algo_cfg.num_updates
    episode = {"collect": world.episode_steps / rollout, "update": per_episode_rounds * round_s}
    dtype = torch.bfloat16 if getattr(run.algo_cfg, "precision", "fp32") == "bf16" else torch.float32
    peak, peak_cpu = matmul_peak_flops(dtype)
    result = {
        "updates_per_s": 1.0 / round_s,
        "rollout_env_steps_per_s": rollout,
        "episode_s": episode,
        "flops_per_update": flops,
        "peak_fraction": flops / round_s / peak,
        **acted,
    }
    load = os.getloadavg()[0]
    print(
        f"uavlds bench learn: {args.algo}, {world.n_uavs} UAVs, batch {run.algo_cfg.batch_size}, {args.threads} threads"
    )
    print(f"  machine load (1 min): {load:.2f} on {os.cpu_count()} CPUs: shared machines give noisy numbers")
    name = str(dtype).split(".")[-1]
    cpu_episode = world.episode_steps / rollout_cpu + per_episode_rounds * round_cpu_s
    print("                        wall-clock          per CPU-second of this process")
    print(f"  update round          {round_s * 1e3:8.1f} ms         {round_cpu_s * 1e3:8.1f} ms")
    print(
        f"  achieved              {flops / round_s / 1e9:8.0f} GFLOP/s    {flops / round_cpu_s / 1e9:8.0f} GFLOP/CPU-s"
    )
    print(f"  matmul peak ({name})  {peak / 1e9:8.0f} GFLOP/s    {peak_cpu / 1e9:8.0f} GFLOP/CPU-s")
    print(
        f"  fraction of peak      {result['peak_fraction']:8.0%}            {flops / round_cpu_s / peak_cpu:8.0%}"
    )
    print(
        f"  rollout               {rollout:8.0f} steps/s    {rollout_cpu:8.0f} steps/CPU-s ({run.train.n_envs} envs)"
    )
    print(
        f"  1000-step episode     {episode['collect'] + episode['update']:8.3f} s          {cpu_episode:8.3f} CPU-s"
    )
    print(
        f"    = collect {episode['collect']:.3f} s + update {episode['update']:.3f} s "
        f"({per_episode_rounds:g} rounds of {flops / 1e9:.2f} GFLOP)"
    )
    if acted["dissim_active_fraction"] is not None:
        print(f"  dissimilarity pairs   {acted['dissim_active_fraction']:8.1%} with a non-zero weight")
    if acted["tt_per_time_factor"] is not None:
        f = acted["tt_per_time_factor"]
        print(
            f"  TT-PER time factor    min {f['min']:.3f}, median {f['median']:.3f}, max {f['max']:.3f} (sampled slots)"
        )
    if args.json:
        print(json.dumps(result))
    return 0
