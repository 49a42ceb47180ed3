"""Processes and ports of the harness: every child in its own process group, always stopped."""

from __future__ import annotations

import atexit
import contextlib
import logging
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from sim_bridge.processes import log_tail, signal_group, spawn_child

log = logging.getLogger(__name__)

STOP_GRACE_WALL_S = 10.0
"""Wall seconds a process gets to exit after SIGTERM before it is killed."""


class EvalError(Exception):
    """The evaluation cannot run as asked (bad bundle, options, missing SITL binary)."""

    user_error = True


@dataclass
class Child:
    """A process this harness started; its console output goes to ``log_path``."""

    name: str
    popen: subprocess.Popen
    log_path: Path

    def tail(self, lines: int = 5) -> str:
        """The last lines of its output (for a death report)."""
        return log_tail(self.log_path, lines)


class Children:
    """Every process the harness starts. :meth:`stop` ends them all; it also runs at exit, and
    the kernel kills them if the harness itself dies (:func:`sim_bridge.processes.spawn_child`)."""

    def __init__(self) -> None:
        self.items: list[Child] = []
        atexit.register(self.kill)

    def start(self, name: str, argv: list[str], log_path: Path, env: dict[str, str] | None = None) -> Child:
        try:
            popen = spawn_child(argv, log_path, env=env)
        except OSError as exc:
            raise EvalError(f"cannot start {name} ({argv[0]}): {exc.strerror or exc}") from None
        child = Child(name, popen, log_path)
        self.items.append(child)
        log.info("started %s (pid %d): %s", name, popen.pid, " ".join(argv))
        return child

    def dead(self) -> list[Child]:
        return [c for c in self.items if c.popen.poll() is not None]

    def stop(self, keep_alive: Callable[[], None] = lambda: None) -> None:
        """SIGTERM every group, call ``keep_alive`` (step the vehicles) while they exit, then SIGKILL."""
        for c in self.items:
            signal_group(c.popen, signal.SIGTERM)
        deadline = time.monotonic() + STOP_GRACE_WALL_S
        while time.monotonic() < deadline and any(c.popen.poll() is None for c in self.items):
            keep_alive()
        self.kill()

    def kill(self) -> None:
        for c in self.items:
            signal_group(c.popen, signal.SIGKILL)
            with contextlib.suppress(subprocess.TimeoutExpired):
                c.popen.wait(5)


def free_port() -> int:
    """A TCP port that is free on loopback now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_port_block(n: int, stride: int = 10) -> int:
    """A base port with ``base + stride * i`` (i < n) all free now (the vehicles' convention)."""
    for _ in range(100):
        base = free_port()
        if base + stride * n > 65535:
            continue
        socks = []
        try:
            for i in range(n):
                s = socket.socket()
                socks.append(s)
                s.bind(("127.0.0.1", base + stride * i))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise EvalError(f"no block of {n} free TCP ports on 127.0.0.1")


def script_path(name: str) -> str:
    """A console script of this installation (next to the running interpreter), else from PATH."""
    here = Path(sys.executable).parent / name
    return str(here) if here.exists() else name
