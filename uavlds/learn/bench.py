"""``uavlds bench learn``: how fast a learner trains on this machine.

* update rounds/s: one round = critic step, the N policies' step and the soft target update
  on a batch of ``batch_size`` (1024 in configs/paper.yaml) joint transitions;
* rollout env steps/s: the trainer's collection loop (batched ``act`` with sampling,
  ``VectorEnv.step``, replay push) without updates;
* seconds per episode (``world.episode_steps``) of the config's schedule, collection and updates apart;
* FLOPs of one round (torch's FlopCounterMode: matmuls forward and backward), this machine's
  measured matmul peak in fp32 and in bf16, and the fraction of the one the config computes in;
* the machine: CPU model, its vector units (AVX2, AVX-512, AVX512-BF16, AMX), threads, device,
  load average;
* with ``--reference`` (MAAC and IMAHAC, CPU): the straightforward MAAC round of
  :mod:`uavlds.learn.reference_maac` with the config's sizes, in fp32, timed alternately
  with ours on the same kind of batches, and the ratio of the two;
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
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import torch

from uavlds.cli import UserError
from uavlds.config import read_config_file
from uavlds.learn.common.config import RunConfig, load_run_config, run_config_from_dict
from uavlds.learn.common.nets import setup_cpu
from uavlds.learn.registry import get_spec

DEFAULT_CONFIG = Path(__file__).resolve().parents[2] / "configs" / "paper.yaml"


def default_run_config(algo: str) -> RunConfig:
    """configs/paper.yaml's world and schedule for ``algo``, and its ``algo:`` section where
    ``algo``'s config has every field of it. That section holds MAAC's settings (attention
    heads, reward scale): a baseline keeps its own defaults instead, Table 2's batch, widths and
    learning rates (docs/baselines.md)."""
    data = read_config_file(DEFAULT_CONFIG)
    fields = {f.name for f in dataclasses.fields(get_spec(algo).config_cls)}
    if not set(data.get("algo") or {}) <= fields:
        data.pop("algo")
    return run_config_from_dict(algo, data)


def matmul_peak_flops(dtype: torch.dtype, n: int = 2048, reps: int = 5) -> tuple[float, float]:
    """Best FLOP/s of an n x n x n matmul over ``reps`` runs (after a warm-up), per wall-clock
    second and per CPU second of this process.

    The size starts at 256 and doubles up to ``n`` while one product takes under 0.1 s, so
    that a dtype the CPU only emulates (bf16 without AVX512-BF16 or AMX: one 2048 product
    took half a minute on an AVX2-only AMD EPYC) is measured in seconds, not minutes."""
    size = min(256, n)
    while True:
        a, b = torch.randn(size, size, dtype=dtype), torch.randn(size, size, dtype=dtype)
        w0 = time.perf_counter()
        a @ b  # also the warm-up
        if size >= n or time.perf_counter() - w0 > 0.1:
            break
        size *= 2
    best_wall = best_cpu = float("inf")
    for _ in range(reps):
        w0, c0 = time.perf_counter(), time.process_time()
        a @ b
        best_wall = min(best_wall, time.perf_counter() - w0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    return 2 * size**3 / best_wall, 2 * size**3 / max(best_cpu, 1e-9)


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


def bench_updates(algo, buffer, rounds: int, reference=None) -> dict:
    """Median wall and CPU seconds per round of ``algo.update_step`` on sampled batches, its
    FLOPs per round and what acted (as :func:`acting`); with a ``reference``
    (:class:`uavlds.learn.reference_maac.ReferenceMAAC`) its round too, timed alternately
    with ours on the same batches, so that the two see the same load."""
    from torch.utils.flop_counter import FlopCounterMode

    batch_size = algo.cfg.batch_size
    ref_gen = torch.Generator().manual_seed(1)
    for _ in range(3):  # warm-up: allocator, oneDNN kernels
        batch = buffer.sample(batch_size, algo.rng)
        algo.update_step(batch)
        if reference is not None:
            reference.update_step(batch, ref_gen)
    counter = FlopCounterMode(display=False)
    with counter:
        algo.update_step(buffer.sample(batch_size, algo.rng))
    wall, cpu, ref_wall, ref_cpu, active, factors = [], [], [], [], [], []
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
        if reference is not None:
            w0, c0 = time.perf_counter(), time.process_time()
            reference.update_step(buffer.sample(batch_size, algo.rng), ref_gen)
            ref_wall.append(time.perf_counter() - w0)
            ref_cpu.append(time.process_time() - c0)
    out = {
        "round_s": float(np.median(wall)),
        "round_cpu_s": float(np.median(cpu)),
        "flops_per_update": float(counter.get_total_flops()),
        **acting(active, factors),
    }
    if reference is not None:
        out["reference_round_s"] = float(np.median(ref_wall))
        out["reference_round_cpu_s"] = float(np.median(ref_cpu))
    return out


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
    from uavlds.layout import ObservationLayout
    from uavlds.learn.common.nets import machine, resolve_device
    from uavlds.learn.reference_maac import ReferenceMAAC
    from uavlds.learn.registry import build

    device = resolve_device(args.device)
    setup_cpu(args.threads)
    run = load_run_config(args.config, args.algo) if args.config else default_run_config(args.algo)
    if args.precision and hasattr(run.algo_cfg, "precision"):
        run = dataclasses.replace(run, algo_cfg=dataclasses.replace(run.algo_cfg, precision=args.precision))
    world, cfg = run.world, run.algo_cfg
    d = ObservationLayout(world.n_uavs).size
    algo = build(run.algo, cfg, world.n_uavs, d, 7, seed=0, device=device)
    if algo.on_policy:
        raise UserError(
            f"bench learn times off-policy gradient steps on replayed batches; {run.algo} learns from "
            "whole rollouts: time it with `uavlds train`, whose train.csv has update_s"
        )
    buffer = algo.make_buffer(20_000, world.n_uavs, d, run.train.buffer_obs_dtype)
    _fill(buffer, 20_000, np.random.default_rng(0))
    reference = None
    if args.reference:
        if device.type != "cpu" or run.algo not in ("maac", "imahac"):
            raise UserError(
                f"--reference: the reference round is MAAC's on the CPU, not {run.algo} on {device}"
            )
        torch.manual_seed(0)
        reference = ReferenceMAAC(_reference_config(cfg), world.n_uavs, d, 7)
    timed = bench_updates(algo, buffer, args.rounds, reference)
    round_s, round_cpu_s, flops = timed["round_s"], timed["round_cpu_s"], timed["flops_per_update"]
    rollout, rollout_cpu = bench_rollout(algo, run, steps=2000)
    per_episode_rounds = world.episode_steps / run.train.steps_per_update * cfg.num_updates
    episode = {"collect": world.episode_steps / rollout, "update": per_episode_rounds * round_s}
    precision = getattr(cfg, "precision", "fp32")
    peaks = {
        name: matmul_peak_flops(dtype) for name, dtype in (("fp32", torch.float32), ("bf16", torch.bfloat16))
    }
    peak, peak_cpu = peaks[precision]
    result = {
        "algo": run.algo,
        "batch_size": cfg.batch_size,
        "precision": precision,
        "machine": {**machine(), "device": str(device)},
        "round_ms": round_s * 1e3,
        "round_cpu_ms": round_cpu_s * 1e3,
        "updates_per_s": 1.0 / round_s,
        "rollout_env_steps_per_s": rollout,
        "episode_s": episode,
        "flops_per_update": flops,
        "matmul_peak_gflops": {k: v[0] / 1e9 for k, v in peaks.items()},
        "matmul_peak_gflops_per_cpu_s": {k: v[1] / 1e9 for k, v in peaks.items()},
        "peak_fraction": flops / round_s / peak,
        "peak_fraction_cpu": flops / round_cpu_s / peak_cpu,
        "dissim_active_fraction": timed["dissim_active_fraction"],
        "tt_per_time_factor": timed["tt_per_time_factor"],
    }
    m = result["machine"]
    print(
        f"uavlds bench learn: {run.algo}, {world.n_uavs} UAVs, batch {cfg.batch_size}, {precision}, {m['threads']} threads"
    )
    print(f"  CPU: {m['cpu']}, {m['cpus']} CPUs, vector units {' '.join(m['vector_units']) or 'none'}")
    print(f"  machine load (1 min): {m['load_1min']:.2f}: on a shared machine compare the CPU-second column")
    print("                        wall-clock          per CPU-second of this process")
    print(f"  update round          {round_s * 1e3:8.1f} ms         {round_cpu_s * 1e3:8.1f} ms")
    if reference is not None:
        ref_s, ref_cpu_s = timed["reference_round_s"], timed["reference_round_cpu_s"]
        result.update(
            reference_round_ms=ref_s * 1e3,
            reference_round_cpu_ms=ref_cpu_s * 1e3,
            ratio_to_reference=round_s / ref_s,
            ratio_to_reference_cpu=round_cpu_s / ref_cpu_s,
        )
        print(
            f"  reference MAAC round  {ref_s * 1e3:8.1f} ms         {ref_cpu_s * 1e3:8.1f} ms   (fp32, alternated)"
        )
        print(f"  ours / reference      {round_s / ref_s:8.2f}            {round_cpu_s / ref_cpu_s:8.2f}")
    print(
        f"  achieved              {flops / round_s / 1e9:8.0f} GFLOP/s    {flops / round_cpu_s / 1e9:8.0f} GFLOP/CPU-s"
    )
    for name, (p, p_cpu) in peaks.items():
        print(f"  matmul peak ({name})    {p / 1e9:8.0f} GFLOP/s    {p_cpu / 1e9:8.0f} GFLOP/CPU-s")
    print(
        f"  fraction of {precision} peak  {result['peak_fraction']:8.0%}            {result['peak_fraction_cpu']:8.0%}"
    )
    print(
        f"  rollout               {rollout:8.0f} steps/s    {rollout_cpu:8.0f} steps/CPU-s ({run.train.n_envs} envs)"
    )
    cpu_episode = world.episode_steps / rollout_cpu + per_episode_rounds * round_cpu_s
    print(
        f"  {world.episode_steps:>4}-step episode     {episode['collect'] + episode['update']:8.3f} s"
        f"          {cpu_episode:8.3f} CPU-s"
    )
    print(
        f"    = collect {episode['collect']:.3f} s + update {episode['update']:.3f} s "
        f"({per_episode_rounds:g} rounds of {flops / 1e9:.2f} GFLOP)"
    )
    if timed["dissim_active_fraction"] is not None:
        print(f"  dissimilarity pairs   {timed['dissim_active_fraction']:8.1%} with a non-zero weight")
    if timed["tt_per_time_factor"] is not None:
        f = timed["tt_per_time_factor"]
        print(
            f"  TT-PER time factor    min {f['min']:.3f}, median {f['median']:.3f}, max {f['max']:.3f} (sampled slots)"
        )
    if args.json:
        print(json.dumps(result))
    return 0


def _reference_config(cfg):
    """MAAC's config with the sizes of ``cfg`` (an IMAHAC config is timed against plain MAAC,
    which is what the reference implements), in fp32 as the reference computes."""
    from uavlds.learn.maac import MAACConfig

    keep = (
        "batch_size",
        "critic_hidden",
        "pol_hidden",
        "attend_heads",
        "q_lr",
        "pi_lr",
        "gamma",
        "tau",
        "reward_scale",
    )
    return MAACConfig(precision="fp32", **{k: getattr(cfg, k) for k in keep})
