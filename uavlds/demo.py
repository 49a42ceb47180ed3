"""``uavlds demo``: the project's main job on built-in defaults, with no configuration.

Until the flight stack is wired end to end this is the training-free showcase of the env:
the heuristic policy on the default world, its metric table next to a random policy's, and
a picture of one episode.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from uavlds.cli import Commands


def register(commands: Commands) -> None:
    p = commands.add(
        "demo", "showcase: the heuristic policy on the default world, a table and a picture", _demo
    )
    p.add_argument(
        "--out", type=Path, default=Path("out/demo"), help="where the picture goes (default out/demo)"
    )
    p.add_argument("--episodes", type=int, default=5, help="evaluation episodes per policy (default 5)")
    p.add_argument("--seed", type=int, default=0, help="seed of the episodes (default 0)")


def _demo(args: argparse.Namespace) -> int:
    from uavlds.evaluation import RandomPolicy, evaluate, format_table
    from uavlds.heuristic import HeuristicPolicy
    from uavlds.render import render_episode

    args.out.mkdir(parents=True, exist_ok=True)
    results = {
        name: evaluate(policy, episodes=args.episodes, seed=args.seed, name=name, progress=True)
        for name, policy in (
            ("heuristic", lambda env: HeuristicPolicy(env.world)),
            ("random", RandomPolicy(args.seed)),
        )
    }
    print(format_table(results))
    picture = args.out / "heuristic_episode.png"
    summary = render_episode(lambda env: HeuristicPolicy(env.world), picture, seed=args.seed)
    print(f"\n{summary}\npicture: {picture}")
    return 0
