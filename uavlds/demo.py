"""``uavlds demo`` (``make demo``): the project end to end on built-in defaults.

Flies the shipped policy ``bundles/default`` on 5 JSBSim quadrotors, one ``flightlink``
process per vehicle talking MAVLink to its vehicle and Zenoh to its peers and the world
server, for one episode faster than real time, next to the kinematic evaluation of the same
bundle on the same seed; prints the side-by-side table and where the pictures are.

``--train`` first trains a fresh MAAC policy on ``configs/quick.yaml`` (``uavlds train``;
a small world: 2 UAVs, 3 small boxes), exports it (``uavlds export --sample``: the bundle
draws its moves from the policy, whose greedy moves lag far behind after so short a training;
docs/export.md) and flies that instead.

Each stage is its own command, run as a subprocess (``uavlds`` never imports sim_bridge or
flightlink); ``--dry-run`` prints them without running anything.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from pathlib import Path

from uavlds.cli import Commands, UserError

REPO = Path(__file__).resolve().parent.parent
DEFAULT_BUNDLE = REPO / "bundles" / "default"
QUICK_CONFIG = REPO / "configs" / "quick.yaml"


def register(commands: Commands) -> None:
    p = commands.add(
        "demo",
        "fly the default policy on 5 JSBSim vehicles through flightlink and Zenoh, next to the kinematic run",
        _demo,
    )
    p.add_argument(
        "--train",
        action="store_true",
        help="first train a fresh policy on configs/quick.yaml, export it and fly that instead",
    )
    p.add_argument(
        "--bundle",
        type=Path,
        default=None,
        help="bundle to fly (default bundles/default; ignored with --train)",
    )
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="output directory (default out/demo)")
    p.add_argument("--episodes", type=int, default=1, help="episodes to fly (default 1)")
    p.add_argument("--speedup", default="20", help="vehicle seconds per wall second, or 'max' (default 20)")
    p.add_argument("--seed", type=int, default=0, help="seed of the episodes and of the training (default 0)")
    p.add_argument(
        "--train-steps", type=int, default=None, help="with --train: env steps (default: the config's)"
    )
    p.add_argument("--dry-run", action="store_true", help="print the commands without running them")


def _script(name: str) -> str:
    """A console script of this installation (next to the running interpreter)."""
    here = Path(sys.executable).parent / name
    return str(here) if here.exists() else name


def plan(args: argparse.Namespace) -> list[list[str]]:
    """The commands of the demo, in order: [train, export,] fly."""
    out = args.out
    steps: list[list[str]] = []
    bundle = args.bundle or DEFAULT_BUNDLE
    if args.train:
        run, bundle = out / "train", out / "bundle"
        train = [_script("uavlds"), "train", "--algo", "maac", "--config", str(QUICK_CONFIG)]
        train += ["--seed", str(args.seed), "--out", str(run), "--threads", "1"]
        if args.train_steps:
            train += ["--steps", str(args.train_steps)]
        steps.append(train)
        export = [_script("uavlds"), "export", "--checkpoint", str(run), "--out", str(bundle)]
        steps.append([*export, "--sample", "--force"])
    fly = [_script("sim-bridge"), "eval", "--bundle", str(bundle), "--airframe", "jsbsim"]
    fly += ["--episodes", str(args.episodes), "--speedup", str(args.speedup), "--seed", str(args.seed)]
    fly += ["--out", str(out / "flight")]
    steps.append(fly)
    return steps


def _demo(args: argparse.Namespace) -> int:
    if args.episodes < 1:
        raise UserError(f"--episodes: must be at least 1, got {args.episodes}")
    steps = plan(args)
    if args.dry_run:
        for cmd in steps:
            print(" ".join(cmd))
        return 0
    if not args.train:
        bundle = args.bundle or DEFAULT_BUNDLE
        if not (bundle / "manifest.json").is_file():
            raise UserError(
                f"{bundle}: no policy bundle there; train and fly a fresh one with `make demo ARGS=--train`"
            )
    elif (args.out / "train").exists():
        print(f"uavlds demo: removing the previous demo training run {args.out / 'train'}")
        shutil.rmtree(args.out / "train")
    names = (["train", "export"] if args.train else []) + ["fly"]
    for name, cmd in zip(names, steps):
        print(f"\n== uavlds demo: {name}: {' '.join(cmd)}", flush=True)
        code = subprocess.call(cmd)
        if code != 0:
            print(f"uavlds demo: {name} failed (exit code {code})", file=sys.stderr)
            return code
    flight = args.out / "flight"
    print(
        f"\nuavlds demo: table {flight / 'table.txt'}; pictures {flight / 'top_view.png'}, "
        f"{flight / 'trajectory_3d.png'}; per-vehicle logs under {flight / 'logs'}"
    )
    return 0
