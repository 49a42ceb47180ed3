"""A real ground station (MAVProxy, from PyPI) flies one bridge vehicle: GUIDED, arm, takeoff."""

from __future__ import annotations

import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

MAVPROXY = Path(sys.executable).parent / "mavproxy.py"


@pytest.mark.skipif(
    not MAVPROXY.exists() and not shutil.which("mavproxy.py"), reason="MAVProxy not installed"
)
def test_mavproxy_guided_arm_takeoff(make_fleet, tmp_path):
    fleet = make_fleet(speedup=5.0)  # MAVProxy paces itself on the wall clock; keep it moderate
    vehicle = fleet.vehicles[0]
    exe = str(MAVPROXY) if MAVPROXY.exists() else shutil.which("mavproxy.py")
    proc = subprocess.Popen(
        [
            exe,
            "--master",
            f"tcp:127.0.0.1:{fleet.ports[0]}",
            "--state-basedir",
            str(tmp_path),
        ],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(iter(proc.stdout.readline, "")), daemon=True).start()

    def wait(cond, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if cond():
                return
            time.sleep(0.05)
        raise AssertionError(
            f"MAVProxy (exit {proc.poll()}): {what} not within {timeout} s; output:\n" + "".join(lines[-40:])
        )

    def send(cmd: str) -> None:
        proc.stdin.write(cmd + "\n")
        proc.stdin.flush()

    def until(cmd: str, cond, timeout: float, what: str) -> None:
        """Send ``cmd``, resending every 3 s until ``cond()`` (a GCS user would retype it too)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            send(cmd)
            try:
                return wait(cond, 3.0, what)
            except AssertionError:
                continue
        raise AssertionError(
            f"MAVProxy (exit {proc.poll()}): {what} not within {timeout} s; output:\n" + "".join(lines[-40:])
        )

    try:
        wait(lambda: any("Mode STABILIZE" in ln for ln in lines), 30, "vehicle detected")
        wait(lambda: vehicle.ekf_ready, 30, "EKF ready")
        until("mode guided", lambda: vehicle.mode == 4, 20, "GUIDED")
        until("arm throttle", lambda: vehicle.armed, 20, "armed")
        until("takeoff 5", lambda: vehicle.guided.kind in ("takeoff", "pos"), 20, "takeoff accepted")
        wait(lambda: vehicle.airframe.state.height_agl_m > 4.5, 30, "at 5 m")
        assert vehicle.armed and not vehicle.landed
        assert any("NAV_TAKEOFF: ACCEPTED" in ln for ln in lines)
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)
