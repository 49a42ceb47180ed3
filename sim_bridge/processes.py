"""Child processes that never outlive the process that started them.

SITL binaries do not exit when their parent goes away, and a harness can itself be killed
(SIGKILL leaves it no chance to clean up), so every child started here gets its own process
group (a Ctrl-C in the terminal reaches only the parent, which stops its children itself)
and the parent-death signal SIGKILL (Linux ``PR_SET_PDEATHSIG``): the kernel kills it when
the parent dies, in any way.

The parent-death signal reaches only the child itself, not what the child started (PX4's
startup script and its ``px4-*`` clients hung on for good after a SIGKILLed harness). So a
*reaper*, one small process per parent started with the first child, holds the child groups'
ids and SIGKILLs every group still registered when its pipe from the parent closes, which the
kernel does when the parent dies, however it dies; then it removes the files registered with
those groups (PX4's ``/tmp/px4-sock-i`` and ``/tmp/px4_lock-i``, which it leaves in the shared
/tmp when killed).
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import subprocess
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

_PR_SET_PDEATHSIG = 1
_prctl = ctypes.CDLL(None, use_errno=True).prctl  # looked up before any fork


_REAPER = """
import os, signal, sys
groups = {}
for line in sys.stdin:  # '+ PGID FILE...' (tabs): a group and its files; '- PGID' forgets it; EOF: the parent died
    sign, pgid, *files = line.rstrip('\\n').split('\\t')
    if sign == '+':
        groups[pgid] = files
    else:
        groups.pop(pgid, None)
for pgid, files in groups.items():
    try:
        os.killpg(int(pgid), signal.SIGKILL)
    except OSError:
        pass
    for path in files:
        try:
            os.unlink(path)
        except OSError:
            pass
"""
_reaper: subprocess.Popen | None = None


def _tell_reaper(*fields: str) -> None:
    """Send ``+, PGID, files...`` / ``-, PGID`` to this process's reaper (started on first use)."""
    global _reaper
    if _reaper is None or _reaper.poll() is not None:
        _reaper = subprocess.Popen(
            [sys.executable, "-S", "-c", _REAPER],
            stdin=subprocess.PIPE,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,  # a Ctrl-C in the terminal must not take it first
        )
    with contextlib.suppress(BrokenPipeError, OSError):
        _reaper.stdin.write(("\t".join(fields) + "\n").encode())
        _reaper.stdin.flush()


def _die_with(parent_pid: int) -> Callable[[], None]:
    """What the child runs right after fork: SIGKILL when the parent (thread) dies."""

    def preexec() -> None:
        _prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL))
        if os.getppid() != parent_pid:  # the parent died before prctl: nobody else would kill us
            os._exit(1)

    return preexec


def spawn_child(
    argv: list[str],
    log_path: Path,
    cwd: Path | None = None,
    env: dict[str, str] | None = None,
    leftovers: Sequence[Path] = (),
) -> subprocess.Popen:
    """Start ``argv`` (stdin /dev/null, output to ``log_path``) so that it never outlives us.

    It gets its own process group (a Ctrl-C in the terminal reaches only us; we stop it) and
    PR_SET_PDEATHSIG SIGKILL, so the kernel kills it when we die in any way, SIGKILL included;
    the reaper then removes ``leftovers`` (files the child leaves outside its directory).
    The parent-death signal follows the *thread* that started the child: start children from
    the main thread. Raises OSError when ``argv[0]`` cannot be executed.
    """
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with open(log_path, "wb") as out:  # the child keeps its own copy of the descriptor
        popen = subprocess.Popen(
            argv,
            cwd=cwd,
            env={**os.environ, **(env or {})},
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            preexec_fn=_die_with(os.getpid()),
        )
    _tell_reaper("+", str(popen.pid), *map(str, leftovers))  # its group id is its pid (start_new_session)
    return popen


def signal_group(popen: subprocess.Popen, sig: int) -> None:
    """Signal the child's process group (the child and anything it started), if still there,
    even when the child itself has exited. After SIGKILL the reaper forgets the group and its
    files (removing them is then the caller's: another user may take them over)."""
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(popen.pid, sig)
    if sig == signal.SIGKILL:
        _tell_reaper("-", str(popen.pid))


def log_tail(path: Path, lines: int = 5) -> str:
    """The last lines of a child's output, indented (for a one-paragraph death report)."""
    try:
        text = path.read_text(errors="replace").strip().splitlines()
    except OSError:
        return ""
    return "\n".join(f"    | {line}" for line in text[-lines:])
