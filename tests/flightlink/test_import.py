"""The onboard process stays light: no torch (nor numba) on import, a fast `--help`."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

SHIPPED = Path(__file__).resolve().parents[2] / "bundles" / "default"
"""The shipped bundle: on the torch-free legs too, which cannot export one."""


def test_import_pulls_no_torch() -> None:
    code = (
        "import sys, flightlink, flightlink.cli, flightlink.loop, flightlink.policy, flightlink.log;"
        "print(sorted(m for m in ('torch', 'numba', 'onnxruntime', 'sim_bridge') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=60)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


def test_policy_runs_without_torch() -> None:
    code = (
        "import sys, numpy as np\n"
        "from flightlink.policy import Policy\n"
        f"p = Policy({str(SHIPPED)!r}, 2)\n"
        "d = p.decide(np.zeros(p.bundle.layout.size, np.float32))\n"
        "assert 0 <= d.action < 7 and d.logits.shape == (7,)\n"
        "print('torch' in sys.modules, 'numba' in sys.modules)\n"
    )
    env = {"UAVLDS_NO_JIT": "1", "PATH": "/usr/bin:/bin"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, env=env)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False False"


def test_cli_help_explains_the_commands() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "flightlink.cli", "--help"], capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0
    for word in ("run", "replay", "bench"):
        assert word in out.stdout
