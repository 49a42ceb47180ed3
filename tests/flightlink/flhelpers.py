"""Helpers shared by the flightlink tests (a module of its own: conftest is not importable by name)."""

from __future__ import annotations

import socket
import time
from collections.abc import Callable


def free_port() -> int:
    """A TCP port the OS says is free on loopback now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(cond: Callable[[], object], timeout_s: float = 10.0, step_s: float = 0.02) -> bool:
    """Poll ``cond`` until it is truthy or the timeout passes; returns its last truthiness."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(step_s)
    return bool(cond())
