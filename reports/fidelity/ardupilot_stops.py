"""Measure real ArduCopter's GUIDED velocity stops: the numbers behind flightlink's braking model.

One ArduCopter SITL instance (its own quad model, --speedup 5) climbs to 10 m; for each speed it
streams a velocity setpoint (SET_POSITION_TARGET_LOCAL_NED, type_mask 3527) for 4 s of vehicle
time, then zero velocity, and records how far it went on (m) and when it was below 5 % of the
speed (s), level (+/- north) and vertically (down, up). Prints one JSON line per stop.

    python reports/fidelity/ardupilot_stops.py        # needs ../shared/sitl/ardupilot (about 2 min)
    python reports/fidelity/ardupilot_stops.py --tuning tracking   # with sitl.ARDUPILOT_TRACKING

The fit d = v r + v^2 / 2a of these stops gives ``reaction_s``, ``brake_accel_u_per_s2`` and the
vertical pair of flightlink's defaults (docs/sim_bridge.md, "Braking, measured"), measured
on ArduCopter's stock tuning (``--tuning stock``, the default here).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path[:0] = [str(REPO), str(REPO / "tests" / "sim_bridge")]

from conformance import EKF_READY, GUIDED, Conversation, M  # noqa: E402
from sitl_helpers import ABSENT, ARDUPILOT, free_instance  # noqa: E402

from uavlds.geodesy import GeoOrigin  # noqa: E402
from sim_bridge.sitl import Launcher, ardupilot_instances, find_binary  # noqa: E402


def fly(c: Conversation, vel: tuple[float, float, float], vehicle_s: float) -> None:
    """Stream a velocity setpoint (NED m/s) at 10 Hz of vehicle time."""
    t0 = c.t_s
    while c.t_s < t0 + vehicle_s:
        c.setpoint(3527, vel=vel)
        c.wait_s(0.1)


def stop_from(c: Conversation, vel: tuple[float, float, float], axis: int) -> dict[str, float]:
    """Fly ``vel`` for 4 s, then command zero: distance (m) and time (s) to below 5 % of the speed."""
    fly(c, vel, 4.0)
    lp = c.last["LOCAL_POSITION_NED"]
    p0, v0, t0 = (lp.x, lp.y, lp.z)[axis], (lp.vx, lp.vy, lp.vz)[axis], c.t_s
    trace = []
    while c.t_s < t0 + 6.0:
        c.setpoint(3527, vel=(0.0, 0.0, 0.0))
        c.wait_s(0.05)
        lp = c.last["LOCAL_POSITION_NED"]
        trace.append((c.t_s - t0, (lp.x, lp.y, lp.z)[axis] - p0, (lp.vx, lp.vy, lp.vz)[axis]))
    farthest = max(trace, key=lambda r: abs(r[1]))
    stopped = next((t for t, _, v in trace if abs(v) < 0.05 * abs(v0)), None)
    return {
        "axis": "NED"[axis],
        "speed_mps": round(v0, 3),
        "distance_m": round(farthest[1], 3),
        "stop_s": stopped,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tuning", choices=("stock", "tracking"), default="stock", help="velocity response")
    args = p.parse_args()
    if ARDUPILOT is None:
        sys.exit(ABSENT)
    with tempfile.TemporaryDirectory() as tmp:
        binary = find_binary("ardupilot", str(ARDUPILOT / "arducopter"))
        (inst,) = ardupilot_instances(
            binary, 1, Path(tmp), GeoOrigin(), None, free_instance(1), tuning=args.tuning
        )
        inst.argv += ["--speedup", "5"]
        launcher = Launcher([inst])
        launcher.start()
        try:
            c = Conversation(inst.mavlink, 600)
            c.heartbeat(vehicle_s=30)
            for name, hz in {"LOCAL_POSITION_NED": 20.0, "EKF_STATUS_REPORT": 2.0}.items():
                c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, getattr(M, f"MAVLINK_MSG_ID_{name}"), 1e6 / hz)
            c.until(lambda m: m.get_type() == "EKF_STATUS_REPORT" and m.flags & EKF_READY == EKF_READY, 120)
            c.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED)
            c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            c.heartbeat(lambda h: h.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
            c.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10.0)
            c.until(lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.z < -9.5, 40)
            fly(c, (0.0, 0.0, 0.0), 2.0)
            for v in (1.0, 2.0, 3.0):
                for sign in (1.0, -1.0):
                    print(json.dumps(stop_from(c, (sign * v, 0.0, 0.0), 0)), flush=True)
            for v in (1.0, 1.5, 2.0):
                for sign in (1.0, -1.0):  # down, then up
                    print(json.dumps(stop_from(c, (0.0, 0.0, sign * v), 2)), flush=True)
        finally:
            launcher.stop()


if __name__ == "__main__":
    main()
