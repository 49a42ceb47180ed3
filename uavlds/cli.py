"""The ``uavlds`` command line.

Each area registers its own subcommands from its own module (listed in ``_MODULES``), so
that the modules stay apart and ``uavlds eval`` never imports torch. A registering module
defines ``register(commands: Commands)`` and keeps heavy imports inside its handlers.
A handler receives the parsed ``argparse.Namespace`` and returns an exit code (or None).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable

_MODULES = (
    "uavlds.env_cli",
    "uavlds.learn.cli",
    "uavlds.learn.study",
    "policy_export.cli",
    "uavlds.demo",
    "uavlds.config_cli",
)
"""Modules that add subcommands; a module that is not there yet is skipped."""


_EXTRAS = {
    "torch": "learn",
    "tensorboard": "learn",
    "scipy": "learn",
    "onnx": "export",
    "onnxscript": "export",
    "onnxruntime": "flight",
    "ray": "cluster",
}
"""The optional extra (pyproject.toml) that brings each top-level package a command may need."""


class UserError(Exception):
    """A mistake of the user's (bad path, bad option): printed as one line, exit code 2."""


class Commands:
    """Where modules add their subcommands: top-level ones, and ``uavlds bench NAME`` ones."""

    def __init__(self, parser: argparse.ArgumentParser) -> None:
        self._sub = parser.add_subparsers(dest="command", metavar="COMMAND")
        self._bench_parser = self._sub.add_parser(
            "bench", help="benchmarks (human table; --json prints one JSON object last)"
        )
        self._bench = self._bench_parser.add_subparsers(dest="bench", metavar="WHAT")
        self._bench_parser.set_defaults(func=lambda _args: self._bench_parser.print_help() or 2)

    def add(
        self, name: str, help: str, func: Callable[[argparse.Namespace], int | None]
    ) -> argparse.ArgumentParser:
        """Add ``uavlds NAME``; returns its parser for arguments."""
        p = self._sub.add_parser(name, help=help, description=help)
        p.set_defaults(func=func)
        return p

    def add_bench(
        self, name: str, help: str, func: Callable[[argparse.Namespace], int | None]
    ) -> argparse.ArgumentParser:
        """Add ``uavlds bench NAME``; a ``--json`` flag is added for you."""
        p = self._bench.add_parser(name, help=help, description=help)
        p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
        p.set_defaults(func=func)
        return p


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="uavlds",
        description="Train, evaluate, export and benchmark cooperative multi-UAV delivery policies.",
    )
    commands = Commands(parser)
    for name in _MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name != name:  # the module exists but one of its imports is missing
                raise
            continue
        module.register(commands)
    return parser


def run(argv: list[str] | None, parser: argparse.ArgumentParser) -> int:
    """Parse and dispatch; user errors become one line on stderr and exit code 2."""
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print(f"{parser.prog}: interrupted", file=sys.stderr)
        return 130
    except ModuleNotFoundError as exc:
        extra = _EXTRAS.get((exc.name or "").split(".")[0])
        if extra is None:
            raise
        pinned = " (torch 2.13.0 is pinned, for Python 3.11)" if exc.name == "torch" else ""
        print(
            f"{parser.prog}: error: {args.command} needs {exc.name}, which is not installed: "
            f"pip install 'uavlds[{extra}]'{pinned}",
            file=sys.stderr,
        )
        return 2
    except Exception as exc:  # user-facing errors of every package end here as one line
        if _is_user_error(exc):
            print(f"{parser.prog}: error: {exc}", file=sys.stderr)
            return 2
        raise


def _is_user_error(exc: Exception) -> bool:
    """UserError, ConfigError, and each package's base error (named ``*Error`` with ``user_error = True``)."""
    from uavlds.config import ConfigError

    return isinstance(exc, (UserError, ConfigError)) or getattr(exc, "user_error", False)


def main(argv: list[str] | None = None) -> int:
    return run(argv, build_parser())


if (
    __name__ == "__main__"
):  # `python -m uavlds.cli`: run the imported module, whose UserError the others raise
    from uavlds.cli import main as installed_main

    sys.exit(installed_main())
