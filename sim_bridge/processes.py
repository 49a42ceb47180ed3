"""Child processes that never outlive the process that started them.

SITL binaries do not exit when their parent goes away, and a harness can itself be killed
(SIGKILL leaves it no chance to clean up), so every child started here gets its own process
group (a Ctrl-C in the terminal reaches only the parent, which stops its children itself)
and the parent-death signal SIGKILL (Linux ``PR_SET_PDEATHSIG``): the kernel kills it when
the parent dies, in any way.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import subprocess
from collections.abc import Callable
from pathlib import Path

_PR_SET_PDEATHSIG = 1
_prctl = ctypes.CDLL(None, use_errno=True).prctl  # looked up before any fork


def _die_with(parent_pid: int) -> Callable[[], None]:
    """What the child runs right after fork: SIGKILL when the parent (thread) dies."""

    def preexec() -> None:
        _prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL))
        if os.getppid() != parent_pid:  # the parent died before prctl: nobody else would kill us
            os._exit(1)

    return preexec


def spawn_child(
    argv: list[str], log_path: Path, cwd: Path | None = None, env: dict[str, str] | None = None
) -> subprocess.Popen:
    """Start ``argv`` (stdin /dev/null, output to ``log_path``) so that it never outlives us.

    It gets its own process group (a Ctrl-C in the terminal reaches only us; we stop it) and
    PR_SET_PDEATHSIG SIGKILL, so the kernel kills it when we die in any way, SIGKILL included.
    The parent-death signal follows the *thread* that started the child: start children from
    the main thread. Raises OSError when ``argv[0]`` cannot be executed.
    """
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with open(log_path, "wb") as out:  # the child keeps its own copy of the descriptor
        return subprocess.Popen(
            argv,
            cwd=cwd,
            env={**os.environ, **(env or {})},
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            preexec_fn=_die_with(os.getpid()),
        )


def signal_group(popen: subprocess.Popen, sig: int) -> None:
    """Signal the child's process group (the child and anything it started), if still there."""
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(popen.pid, sig)


def log_tail(path: Path, lines: int = 5) -> str:
    """The last lines of a child's output, indented (for a one-paragraph death report)."""
    try:
        text = path.read_text(errors="replace").strip().splitlines()
    except OSError:
        return ""
    return "\n".join(f"    | {line}" for line in text[-lines:])
