"""What every test of the suite shares."""

import importlib.util
import os
import sys

import pytest

HAS_TORCH = importlib.util.find_spec("torch") is not None
"""False on the torch-free legs (``make test-torch-free``, Python 3.12 and 3.13: the pinned torch
wheel is cp311 only): the tests that train or export networks are not collected there, and those
that need an exported bundle of their own skip (``needs_torch``)."""
collect_ignore = [] if HAS_TORCH else ["learn", "policy_export", "flightlink/test_bundle_integrity.py"]

# torch on one thread unless a test asks for more (``--threads``): the suite's networks are tiny,
# and on two threads their ops spend more time in parallel regions than in arithmetic (4x the
# CPU time of one thread on an idle machine, 6x the wall time on a loaded one). Set before torch
# is imported, and inherited by every process a test starts.
os.environ.setdefault("OMP_NUM_THREADS", "1")


@pytest.fixture(autouse=True)
def default_cpu_numerics():
    """Training in the test process (``run_job``, the train CLI, ``bench learn``) sets
    process-wide CPU state (``uavlds.learn.common.nets.setup_cpu``: torch threads, denormals
    flushed to zero): restore it after every test, so that later tests see the default
    numerics (hypothesis refuses to run while denormals are flushed: the bridge's and the
    sum-tree's property tests failed after a resume test). Nothing to do where torch was never
    imported (the onboard and bridge tests do not need it)."""
    torch = sys.modules.get("torch")
    threads = torch.get_num_threads() if torch is not None else None
    yield
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_flush_denormal(False)
        if threads is not None:
            torch.set_num_threads(threads)
