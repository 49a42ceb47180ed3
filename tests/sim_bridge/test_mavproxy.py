"""A real ground station (MAVProxy, from PyPI) flies one bridge vehicle as it would fly ArduCopter:
its parameter download (FTP first, then the parameter protocol), GUIDED, arm, takeoff, ``guided
LAT LON ALT`` by DO_REPOSITION and by its MISSION_ITEM fallback, a mission uploaded with ``wp
load`` and flown in AUTO. Where the vehicle went is read from its telemetry by a second client."""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

M = mavutil.mavlink

MAVPROXY = Path(sys.executable).parent / "mavproxy.py"
DEG_PER_M = 1.0 / 111_319.5


class Mavproxy:
    """MAVProxy as a child process: commands on stdin, every output line collected."""

    def __init__(self, port: int, state_dir: Path) -> None:
        exe = str(MAVPROXY) if MAVPROXY.exists() else shutil.which("mavproxy.py")
        self.proc = subprocess.Popen(
            [exe, "--master", f"tcp:127.0.0.1:{port}", "--state-basedir", str(state_dir)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        self.lines: list[str] = []
        threading.Thread(
            target=lambda: self.lines.extend(iter(self.proc.stdout.readline, "")), daemon=True
        ).start()

    def fail(self, what: str, timeout: float) -> AssertionError:
        tail = "".join(self.lines[-40:])
        return AssertionError(
            f"MAVProxy (exit {self.proc.poll()}): {what} not within {timeout} s; output:\n{tail}"
        )

    def wait(self, cond, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if cond():
                return
            time.sleep(0.05)
        raise self.fail(what, timeout)

    def printed(self, text: str) -> bool:
        return any(text in line for line in self.lines)

    def send(self, cmd: str) -> None:
        self.proc.stdin.write(cmd + "\n")
        self.proc.stdin.flush()

    def until(self, cmd: str, cond, timeout: float, what: str) -> None:
        """Send ``cmd``, resending every 3 s until ``cond()`` (a GCS user would retype it too)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.send(cmd)
            try:
                return self.wait(cond, 3.0, what)
            except AssertionError:
                continue
        raise self.fail(what, timeout)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)


def _offset(lat: float, lon: float, north_m: float, east_m: float) -> tuple[float, float]:
    return lat + north_m * DEG_PER_M, lon + east_m * DEG_PER_M / math.cos(math.radians(lat))


@pytest.mark.skipif(
    not MAVPROXY.exists() and not shutil.which("mavproxy.py"), reason="MAVProxy not installed"
)
def test_mavproxy_lists_parameters_and_flies_guided_targets_and_a_mission(
    make_fleet, client_factory, tmp_path
):
    # MAVProxy paces itself on the wall clock, and an upload gap of 8 s of vehicle time ends an
    # upload (as on ArduCopter): a loaded machine needs a moderate speed-up
    fleet = make_fleet(speedup=3.0)
    vehicle = fleet.vehicles[0]
    watch = client_factory(fleet.ports[0])  # the vehicle's telemetry, as any second GCS sees it
    watch.heartbeat()
    watch.stream(M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 10)
    start = watch.wait("GLOBAL_POSITION_INT")
    lat0, lon0 = start.lat * 1e-7, start.lon * 1e-7

    def near(north_m: float, east_m: float, alt_m: float, what: str, timeout: float = 60.0) -> None:
        lat, lon = _offset(lat0, lon0, north_m, east_m)

        def there(m) -> bool:
            dn = (m.lat * 1e-7 - lat) / DEG_PER_M
            de = (m.lon * 1e-7 - lon) / DEG_PER_M * math.cos(math.radians(lat))
            return math.hypot(dn, de) < 1.0 and abs(m.relative_alt * 1e-3 - alt_m) < 1.0

        try:
            watch.wait("GLOBAL_POSITION_INT", there, timeout)
        except TimeoutError:
            raise gcs.fail(what, timeout) from None

    # MAVProxy asks for every stream; the first DISTANCE_SENSOR loads the numba ray caster, which
    # on a loaded machine held the vehicle long enough for MAVProxy to call the link down: load it now
    vehicle.ray_source(vehicle.airframe.state.pos_ned_m)
    gcs = Mavproxy(fleet.ports[0], tmp_path)
    try:
        gcs.wait(lambda: gcs.printed("Mode STABILIZE"), 30, "vehicle detected")
        # FTP is tried first and refused at once; the parameter protocol then lists them all
        gcs.wait(lambda: gcs.printed(f"Received {len(vehicle.params)} parameters"), 30, "parameter list")
        gcs.wait(lambda: vehicle.ekf_ready, 30, "EKF ready")
        gcs.until("mode guided", lambda: vehicle.mode == 4, 20, "GUIDED")
        gcs.until("arm throttle", lambda: vehicle.armed, 20, "armed")
        gcs.until("takeoff 5", lambda: vehicle.guided.kind in ("takeoff", "pos"), 20, "takeoff accepted")
        near(0.0, 0.0, 5.0, "at 5 m")
        gcs.wait(lambda: gcs.printed("NAV_TAKEOFF: ACCEPTED"), 30, "its takeoff ACK shown")

        lat, lon = _offset(lat0, lon0, 8.0, 0.0)
        gcs.send(f"guided {lat:.7f} {lon:.7f} 7")  # MAV_CMD_DO_REPOSITION (COMMAND_INT)
        near(8.0, 0.0, 7.0, "guided target by DO_REPOSITION")

        gcs.send("set guided_use_reposition 0")  # MAVProxy's other way: MISSION_ITEM_INT, current = 2
        lat, lon = _offset(lat0, lon0, 8.0, 8.0)
        gcs.send(f"guided {lat:.7f} {lon:.7f} 6")
        near(8.0, 8.0, 6.0, "guided target by MISSION_ITEM_INT")

        wp_lat, wp_lon = _offset(lat0, lon0, 0.0, 8.0)
        plan = tmp_path / "plan.txt"
        plan.write_text(
            "QGC WPL 110\n"
            f"0\t1\t0\t16\t0\t0\t0\t0\t{lat0:.7f}\t{lon0:.7f}\t584\t1\n"
            "1\t0\t3\t22\t0\t0\t0\t0\t0\t0\t6\t1\n"
            f"2\t0\t3\t16\t0\t0\t0\t0\t{wp_lat:.7f}\t{wp_lon:.7f}\t4\t1\n"
            f"3\t0\t3\t21\t0\t0\t0\t0\t{wp_lat:.7f}\t{wp_lon:.7f}\t0\t1\n"
        )
        gcs.send(f"wp load {plan}")
        gcs.wait(lambda: gcs.printed("Sent all 4 waypoints"), 30, "mission upload")
        # MAVProxy prints that when it sends the last item: the vehicle stores the mission a moment later
        gcs.wait(lambda: len(vehicle.missions.items) == 4, 10, "mission stored on the vehicle")
        assert [it.command for it in vehicle.missions.items] == [16, 22, 16, 21]
        gcs.until("mode auto", lambda: vehicle.mode == 3, 20, "AUTO")
        near(0.0, 8.0, 4.0, "mission waypoint")
        watch.wait("HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 30)
        near(0.0, 8.0, 0.0, "landed at the mission's end", timeout=5)
        assert not gcs.printed("UNSUPPORTED") and not gcs.printed("FTP: request timed out")
    finally:
        gcs.close()
