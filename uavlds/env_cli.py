"""Command lines of the env: ``uavlds eval``, ``uavlds render`` and ``uavlds bench env``."""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
from pathlib import Path

from uavlds.cli import Commands, UserError


def register(commands: Commands) -> None:
    p = commands.add("eval", "evaluate policies on seeded episodes and print the metric table", _eval)
    _policy_args(p, multiple=True)
    p.add_argument("--episodes", type=int, default=10, help="episodes per policy (default 10)")
    p.add_argument("--seed", type=int, default=0, help="seed of the episodes (default 0)")
    p.add_argument("--n-envs", type=int, default=16, help="worlds run in parallel (default 16)")
    p.add_argument(
        "--sample",
        action="store_true",
        help="checkpoints draw their moves from the policy (as in training, seeded by --seed) "
        "instead of taking the most likely one",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")

    p = commands.add("render", "draw an episode: top and side view (PNG) or an animation (GIF)", _render)
    _policy_args(p, multiple=False)
    p.add_argument("--out", type=Path, required=True, help="output file, .png or .gif")
    p.add_argument("--seed", type=int, default=0, help="seed of the episode (default 0)")
    p.add_argument(
        "--steps", type=int, default=None, help="stop after this many steps (default: episode end)"
    )

    p = commands.add_bench("env", "agent-steps per second of the batched env (one thread)", _bench)
    p.add_argument(
        "--n-envs",
        type=int,
        nargs="+",
        default=[1, 64, 1024, 16384],
        help="batch sizes (default 1 64 1024 16384)",
    )
    p.add_argument("--seconds", type=float, default=2.0, help="time per batch size (default 2)")


def _policy_args(p: argparse.ArgumentParser, multiple: bool) -> None:
    many = " (repeat to compare several)" if multiple else ""
    action = "append" if multiple else "store"
    p.add_argument(
        "--policy", choices=("heuristic", "random"), action=action, help=f"a built-in policy{many}"
    )
    p.add_argument("--checkpoint", type=Path, action=action, help=f"a learner checkpoint{many}")
    p.add_argument("--bundle", type=Path, action=action, help=f"an exported policy bundle directory{many}")
    p.add_argument(
        "--config",
        type=Path,
        help="world config YAML (default: the world the checkpoints or bundles were trained in, "
        "else the built-in world)",
    )


def _world(args: argparse.Namespace, policies: dict[str, object]):
    """--config if given, else the world every checkpoint and bundle was trained in (they must
    agree), else the built-in world (the heuristic and random policies fit any)."""
    from uavlds.config import WorldConfig, config_from_dict, load_config

    if args.config:
        return load_config(args.config)
    trained = []
    for pol in policies.values():
        about = getattr(pol, "meta", None) or getattr(pol, "manifest", None)  # checkpoint | bundle
        if isinstance(about, dict) and about.get("world") not in trained:
            trained.append(about.get("world"))
    if len(trained) > 1:
        raise UserError(
            "the checkpoints or bundles were trained in different worlds: pick one with --config FILE"
        )
    return config_from_dict(trained[0]) if trained else WorldConfig()


def _policies(args: argparse.Namespace, sample: bool = False) -> dict[str, object]:
    """Name -> policy or policy factory, from --policy/--checkpoint/--bundle; with ``sample``
    checkpoints draw their moves (seeded by --seed) instead of taking the most likely one."""

    def listed(x):
        return [] if x is None else (x if isinstance(x, list) else [x])

    out: dict[str, object] = {}
    for name in listed(args.policy):
        if name == "heuristic":
            from uavlds.heuristic import HeuristicPolicy

            out["heuristic"] = lambda env: HeuristicPolicy(env.world)
        else:
            from uavlds.evaluation import RandomPolicy

            out["random"] = RandomPolicy(args.seed)
    for path in listed(args.checkpoint):
        if not path.exists():
            raise UserError(f"--checkpoint {path}: no such file")
        from uavlds.learn.checkpoint import BEST_NAME, load_policy

        name = f"{path.parent.name}/{path.name}" if path.name == BEST_NAME else path.name  # run/best.pt
        label = f"checkpoint:{name}" + (" (sampled)" if sample else "")
        if label in out:  # two runs' files of one name: tell them apart by their paths
            label = f"checkpoint:{path}" + (" (sampled)" if sample else "")
        out[label] = policy = load_policy(path, sample_seed=args.seed if sample else None)
        chosen = policy.meta.get("chosen_on")  # best.pt: chosen by its training's evaluations
        if chosen and chosen["eval_seed"] == args.seed:
            print(
                f"note: {path} is the best of its run's evaluations on the worlds of --seed "
                f"{args.seed}, so its Score on them is optimistic; report it on other worlds "
                "(another --seed)",
                file=sys.stderr,
            )
    for path in listed(args.bundle):
        if not path.is_dir():
            raise UserError(f"--bundle {path}: not a directory")
        from policy_export.bundle import load_bundle

        out[f"bundle:{path.name}"] = load_bundle(path, sample_seed=args.seed)
    if not out:
        raise UserError("give a policy: --policy heuristic|random, --checkpoint PATH or --bundle DIR")
    return out


def _eval(args: argparse.Namespace) -> int:
    from uavlds.evaluation import evaluate, format_table

    if args.episodes < 1:
        raise UserError(f"--episodes: must be at least 1, got {args.episodes}")
    if args.n_envs < 1:
        raise UserError(f"--n-envs: must be at least 1, got {args.n_envs}")
    policies = _policies(args, args.sample)
    config = _world(args, policies)
    results = {
        name: evaluate(
            pol, config, args.episodes, args.seed, args.n_envs, name=name, progress=sys.stderr.isatty()
        )
        for name, pol in policies.items()
    }
    print(f"seed {args.seed}, {args.episodes} episodes, mean ± 95 % CI over episodes")
    print(format_table(results))
    if args.json:
        print(json.dumps({"seed": args.seed, "results": {n: r.to_dict() for n, r in results.items()}}))
    return 0


def _render(args: argparse.Namespace) -> int:
    from uavlds.render import render_episode

    if args.out.suffix.lower() not in (".png", ".gif"):
        raise UserError(f"--out {args.out}: must end in .png or .gif")
    policies = _policies(args)
    name, policy = next(iter(policies.items()))
    summary = render_episode(policy, args.out, _world(args, policies), seed=args.seed, max_steps=args.steps)
    print(f"{args.out}: {name}, {summary}")
    return 0


def _bench(args: argparse.Namespace) -> int:
    """Agent-steps per second with pre-drawn random actions, one thread, at each batch size.

    The run at each size is cut into windows of at least 0.1 s; the table shows the median and
    the best window of wall-clock rate, the JSON the best (the least disturbed by other jobs on
    a shared machine), and both show the rate per second of this process's CPU time, which
    other jobs on the machine barely change.
    """
    import numpy as np

    from uavlds.env import VectorEnv

    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    best: dict[str, float] = {}
    per_cpu: dict[str, float] = {}
    print(f"{'n_envs':>8}  {'median agent-steps/s':>21}  {'best':>12}  {'per CPU-second':>15}  {'steps':>7}")
    for n_envs in args.n_envs:
        env = VectorEnv(n_envs, seed=0)
        n = env.n_agents
        table_len = max(2, min(256, 2_000_000 // (n_envs * n)))
        actions = np.random.default_rng(0).integers(0, 7, size=(table_len, n_envs, n), dtype=np.int64)
        env.step(actions[0])  # compile / warm caches
        rates, steps, cpu = [], 0, 0.0
        t_start = time.perf_counter()
        while time.perf_counter() - t_start < args.seconds or not rates:
            t0, c0, k = time.perf_counter(), time.process_time(), 0
            while time.perf_counter() - t0 < 0.1:
                env.step(actions[(steps + k) % table_len])
                k += 1
            rates.append(k * n_envs * n / (time.perf_counter() - t0))
            cpu += time.process_time() - c0
            steps += k
        best[str(n_envs)] = max(rates)
        per_cpu[str(n_envs)] = steps * n_envs * n / max(cpu, 1e-9)
        print(
            f"{n_envs:>8}  {float(np.median(rates)):>21,.0f}  {max(rates):>12,.0f}  "
            f"{per_cpu[str(n_envs)]:>15,.0f}  {steps:>7}"
        )
        del env, actions
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(f"peak RSS {peak:.0f} MB; load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    if args.json:
        doc = {"agent_steps_per_s": best, "peak_rss_mb": round(peak, 1), "agent_steps_per_cpu_s": per_cpu}
        print(json.dumps(doc))
    return 0
