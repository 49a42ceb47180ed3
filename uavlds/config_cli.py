"""``uavlds config show``: every default of a config, with its doc line, as YAML to start from.

The doc lines are the fields' docstrings (the string under each dataclass field), read from the
source, so what this prints is what the code documents. The output is valid YAML: copy the
lines to change into a config file (``world:``, ``train:`` and ``algo:`` sections).
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import json
import textwrap
from typing import Any


def field_docs(cls: type) -> dict[str, str]:
    """Field name -> first line of its docstring, for a dataclass (and its dataclass bases)."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass) or klass is object:
            continue
        body = ast.parse(textwrap.dedent(inspect.getsource(klass))).body[0].body
        for node, after in zip(body, body[1:]):
            if (
                isinstance(node, ast.AnnAssign)
                and isinstance(node.target, ast.Name)
                and isinstance(after, ast.Expr)
                and isinstance(after.value, ast.Constant)
                and isinstance(after.value.value, str)
            ):
                docs[node.target.id] = " ".join(after.value.value.strip().split("\n\n")[0].split())
    return docs


def yaml_lines(config: Any, indent: int = 1) -> list[str]:
    """``name: value  # doc`` for every field of the dataclass instance ``config`` (nested ones indented)."""
    docs = field_docs(type(config))
    pad = "  " * indent
    lines = []
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        doc = f"  # {docs[f.name]}" if f.name in docs else ""
        if dataclasses.is_dataclass(value):
            lines.append(f"{pad}{f.name}:{doc}")
            lines += yaml_lines(value, indent + 1)
        else:
            plain = list(value) if isinstance(value, tuple) else value
            lines.append(f"{pad}{f.name}: {json.dumps(plain)}{doc}")
    return lines


def show(args: argparse.Namespace) -> int:
    from uavlds.config import WorldConfig

    if args.algo:
        from uavlds.learn.registry import algo_config

        sections: list[tuple[str, Any]] = [("algo", algo_config(args.algo))]
    elif args.world:
        sections = [("world", WorldConfig())]
    else:
        from uavlds.learn.common.config import TrainConfig

        sections = [("world", WorldConfig()), ("train", TrainConfig())]
    out = []
    for name, config in sections:
        out += [f"{name}:", *yaml_lines(config)]
    if not args.algo and not args.world:
        out.append("# algo: uavlds config show --algo NAME (imahac, maac, masac, mappo, maddpg, ddpg)")
    print("\n".join(out))
    return 0


def register(commands: Any) -> None:
    """Add ``uavlds config show`` (called by :mod:`uavlds.cli`)."""
    p = commands.add(
        "config", help="show every config default with its doc line (uavlds config show)", func=None
    )
    sub = p.add_subparsers(dest="config_command", metavar="WHAT")
    s = sub.add_parser(
        "show",
        help="print every default with its doc line, as YAML",
        description="Print every default of the world and training configs (or one algorithm's) with "
        "its doc line, as YAML whose lines can be copied into a config file.",
    )
    what = s.add_mutually_exclusive_group()
    what.add_argument("--world", action="store_true", help="only the world: section")
    what.add_argument(
        "--algo", metavar="NAME", help="only the algo: section of this algorithm (its preset applied)"
    )
    s.set_defaults(func=show)
