"""Helpers of the tests that fly real ArduCopter SITL: where the binary is, free instance numbers,
processes watched until every one of them is gone.

The binary is test infrastructure outside the project: ``../shared/sitl/ardupilot/`` from the
repository root (``arducopter`` and ArduPilot's ``copter.parm``), or the folder named by
``UAVLDS_SITL_DIR`` (that folder itself, or its ``ardupilot/`` subfolder). Without it the tests
skip, saying so.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import psutil
import pytest

REPO = Path(__file__).resolve().parents[2]
ABSENT = "../shared/sitl/ardupilot not found: real-ArduPilot tests need it"


def ardupilot_dir() -> Path | None:
    """The folder holding ``arducopter`` and ``copter.parm``, or None."""
    given = os.environ.get("UAVLDS_SITL_DIR")
    candidates = (
        [Path(given), Path(given) / "ardupilot"] if given else [REPO / ".." / "shared" / "sitl" / "ardupilot"]
    )
    for folder in candidates:
        if (folder / "arducopter").is_file() and (folder / "copter.parm").is_file():
            return folder.resolve()
    return None


ARDUPILOT = ardupilot_dir()
needs_ardupilot = pytest.mark.skipif(ARDUPILOT is None, reason=ABSENT)

PX4_BIN = Path(os.environ.get("UAVLDS_SITL_DIR") or REPO.parent / "shared" / "sitl") / "px4" / "bin" / "px4"
"""The real PX4 SITL server (``../shared/sitl/px4/bin/px4`` or under ``UAVLDS_SITL_DIR``)."""
needs_px4 = pytest.mark.skipif(
    not PX4_BIN.is_file(), reason="../shared/sitl/px4 not found: real-PX4 tests need it"
)


sitl = pytest.mark.sitl
"""Every test file that starts SITL instances (real or fake binaries): ``make test`` runs these
on their own, one at a time, after the others have run on two workers. Instance numbers are
picked by checking their ports free, and the instance binds them only later, so two workers
would pick the same ones (and a check that no PX4 lock file is left would see the other's)."""


def free_instance(n: int, json_backend: bool = False) -> int:
    """The first ArduPilot instance number from 20 whose ``n`` instances have every port free
    (other test runs on this machine use the low ones)."""
    from sim_bridge.sitl import first_free_ardupilot_index

    return first_free_ardupilot_index(n, json_backend, first=20)


def bin_path(name: str) -> str:
    """A console script of this installation (it runs the checkout on PYTHONPATH)."""
    return str(Path(sys.executable).parent / name)


class Watched:
    """A subprocess (stdout and stderr merged) whose lines and descendants are collected as it runs."""

    def __init__(self, argv: list[str], **kwargs) -> None:
        self.proc = subprocess.Popen(
            argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, **kwargs
        )
        self.lines: list[str] = []
        self.pids: set[int] = set()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line)

    def descendants(self) -> list[psutil.Process]:
        try:
            kids = psutil.Process(self.proc.pid).children(recursive=True)
        except psutil.NoSuchProcess:
            return []
        self.pids.update(k.pid for k in kids)
        return kids

    def named(self, word: str) -> list[psutil.Process]:
        out = []
        for p in self.descendants():
            try:
                if word in " ".join(p.cmdline()):
                    out.append(p)
            except psutil.NoSuchProcess:
                pass
        return out

    def wait_for(self, cond, timeout_s: float) -> bool:
        """Poll ``cond()`` (collecting descendants) until true, the process ends or ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and self.proc.poll() is None:
            self.descendants()
            if cond():
                return True
            time.sleep(0.1)
        return bool(cond())

    def wait_line(self, text: str, timeout_s: float) -> bool:
        return self.wait_for(lambda: any(text in line for line in self.lines), timeout_s)

    def wait(self, timeout_s: float) -> int:
        self.wait_for(lambda: False, timeout_s)
        code = self.proc.wait(max(0.1, timeout_s))
        self._reader.join(5)
        return code

    @property
    def output(self) -> str:
        return "".join(self.lines)

    def left_alive(self, grace_s: float = 10.0) -> list[str]:
        """Processes seen during the run that still exist after ``grace_s`` (zombies excluded)."""
        deadline = time.monotonic() + grace_s
        while True:
            alive = []
            for pid in self.pids:
                try:
                    p = psutil.Process(pid)
                    if p.status() != psutil.STATUS_ZOMBIE:
                        alive.append(f"{pid} {' '.join(p.cmdline())[:120]}")
                except psutil.NoSuchProcess:
                    pass
            if not alive or time.monotonic() > deadline:
                return alive
            time.sleep(0.2)

    def close(self) -> None:
        """Kill whatever is left (the test has failed if anything was)."""
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)
        for pid in self.pids:
            with contextlib.suppress(psutil.NoSuchProcess):
                psutil.Process(pid).kill()
