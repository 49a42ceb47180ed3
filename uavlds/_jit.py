"""Lazy numba compilation for the kernels of the numpy-only modules.

``uavlds.observation`` and ``uavlds.geometry`` are imported by the onboard process, which
must start fast, so they never import numba themselves. Their kernels are plain Python loops
over a batch written in the subset numba compiles; :func:`compiled` turns one into a cached
numba function on first use (or returns it unchanged where numba is missing or disabled with
``UAVLDS_NO_JIT=1``). The kernels compute in float64, so the compiled and the pure-Python
paths give the same float32 results.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from functools import cache

log = logging.getLogger(__name__)


@cache
def compiled(fn: Callable) -> Callable:
    """``numba.njit(cache=True)(fn)``, or ``fn`` itself without numba."""
    if os.environ.get("UAVLDS_NO_JIT") == "1":
        return fn
    try:
        import numba
    except ImportError:  # pragma: no cover - numba is a core dependency
        log.warning("numba is not installed: %s runs as pure Python (slow)", fn.__qualname__)
        return fn
    return numba.njit(cache=True, nogil=True)(fn)
