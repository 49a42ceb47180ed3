"""How a real autopilot follows the moves the policy was trained on: velocity steps against the
kinematic world's first-order lag.

One SITL vehicle (PX4 SIH, or ArduCopter's own quad model) is launched, flown to 5 m and given
the velocity commands of a few policy moves (1 u/s = 2 m/s north, reversed, stop, east, up,
down: 3 s each, streamed at 20 Hz of vehicle time). Each LOCAL_POSITION_NED (20 Hz) is compared
with the kinematic world's velocity for the same commands (``lag_tau_s`` 0.5 s from the
velocity the vehicle had when the step began). Prints, per step, the mean |flown - kinematic|
velocity error (u/s) and the time to 63 % of the step, and their means. The vehicle has the
launcher's tuning (``sitl.ARDUPILOT_TRACKING`` / ``PX4_TRACKING``), or with ``--stock`` the
autopilot's own; ``--param NAME=VALUE`` sets parameters on top (read back), so tunings can be
compared.

    python reports/fidelity/step_response.py --autopilot px4 --param MPC_XY_VEL_I_ACC=2 --json
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "tests" / "sim_bridge"))
from conformance import ARDUPILOT, PX4, Conversation, M  # noqa: E402

from sim_bridge.sitl import Launcher, ardupilot_instances, free_px4_indices, px4_instances  # noqa: E402
from flightlink.mavlink_session import TYPE_MASK_POSITION, TYPE_MASK_VELOCITY  # noqa: E402
from uavlds.config import WorldConfig  # noqa: E402
from uavlds.geodesy import GeoOrigin  # noqa: E402

WORLD = WorldConfig()
UNIT_M = WORLD.unit_m
STEPS_U_PER_S = [(1, 0, 0), (-1, 0, 0), (0, 0, 0), (0, 1, 0), (0, 0, 0), (0, 0, -1), (0, 0, 1), (0, 0, 0)]
"""NED velocity commands, u/s: north, back south, stop, east, stop, up, down, stop."""
STEP_S = 3.0


def fly(url: str, autopilot, params: dict[str, float], tau_s: float) -> dict:
    c = Conversation(url, autopilot, wall_limit_s=600)
    try:
        c.heartbeat(vehicle_s=60)
        for name, hz in (("LOCAL_POSITION_NED", 20.0), ("ATTITUDE", 4.0), ("SYS_STATUS", 2.0)):
            c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, getattr(M, f"MAVLINK_MSG_ID_{name}"), 1e6 / hz)
        if not autopilot.offboard:
            c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_EKF_STATUS_REPORT, 5e5)
        read_back = {}
        for name, value in params.items():
            c.m.mav.param_set_send(c.sysid, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32)
            pv = c.until(lambda m, n=name: m.get_type() == "PARAM_VALUE" and m.param_id == n, 3)
            read_back[name] = None if pv is None else pv.param_value
            if pv is None or not math.isclose(pv.param_value, value, rel_tol=1e-5):
                raise SystemExit(f"step_response: {name}={value} not taken (read back {read_back[name]})")
        c.until(lambda m: m.get_type() == "LOCAL_POSITION_NED", 60)
        if autopilot.offboard:  # PX4: a stream, OFFBOARD, ready, armed, climbed by a setpoint
            x, y, z = c.here()
            c.enter_guided((x, y, max(z, 0.0) + 1.0))
            assert c.until(autopilot.ready, 120) is not None, "PX4 never ready"
            assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
            c.keepalive = (TYPE_MASK_POSITION, (x, y, -5.0), (0.0, 0.0, 0.0))
        else:
            c.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, *autopilot.guided)
            assert c.until(autopilot.ready, 180) is not None, "ArduCopter's EKF never ready"
            for _ in range(30):
                if c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0:
                    break
                c.wait_s(1.0)
            c.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0)
        c.until(lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.z < -4.7, 40)
        c.wait_s(3.0)
        c.keepalive = None

        rows = []  # vehicle s, commanded NED (u/s), flown NED (u/s)
        for cmd in STEPS_U_PER_S:
            sp = tuple(UNIT_M * v for v in cmd)
            start, next_send = c.t_s, c.t_s
            while c.t_s < start + STEP_S:
                if c.t_s >= next_send:
                    c.setpoint(TYPE_MASK_VELOCITY, vel=sp)
                    next_send += 0.05
                msg = c.read()
                if msg is not None and msg.get_type() == "LOCAL_POSITION_NED":
                    rows.append((c.t_s, *cmd, msg.vx / UNIT_M, msg.vy / UNIT_M, msg.vz / UNIT_M))
        c.command(M.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
    finally:
        c.close()
    return {"params": read_back, "steps": score(np.array(rows), tau_s)}


def score(rows: np.ndarray, tau_s: float) -> list[dict]:
    """Per step: mean |flown - kinematic| (u/s, 3-D) and the time to 63 % of the velocity change."""
    out = []
    t, cmd, flown = rows[:, 0], rows[:, 1:4], rows[:, 4:7]
    change = np.flatnonzero(np.any(np.diff(cmd, axis=0) != 0, axis=1)) + 1
    for lo, hi in zip(np.r_[0, change], np.r_[change, len(t)]):
        tt, target, v = t[lo:hi] - t[lo], cmd[lo], flown[lo:hi]
        kin = target + (v[0] - target) * np.exp(-tt / tau_s)[:, None]
        step = target - v[0]
        along = (v - v[0]) @ step / max(float(step @ step), 1e-9)
        reached = np.flatnonzero(along >= 1 - math.exp(-1))
        out.append(
            {
                "command_u_per_s": target.tolist(),
                "err_u_per_s": round(float(np.mean(np.linalg.norm(v - kin, axis=1))), 3),
                "end_u_per_s": np.round(v[tt > tt[-1] - 1.0].mean(axis=0), 2).tolist(),
                "t63_s": None
                if not len(reached) or np.linalg.norm(step) < 0.5
                else round(float(tt[reached[0]]), 2),
            }
        )
    return out


def name_value(text: str) -> tuple[str, float]:
    """'NAME=VALUE' -> (NAME, float), an argparse type."""
    name, _, value = text.partition("=")
    try:
        return name, float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE with a number, got {text!r}") from None


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--autopilot", choices=("px4", "ardupilot"), required=True)
    p.add_argument("--binary", type=Path, help="default: ../shared/sitl's")
    p.add_argument("--speed", type=float, default=4.0, help="PX4's speed factor (ArduCopter: 1, lock-step)")
    p.add_argument("--stock", action="store_true", help="the autopilot's stock tuning, not the launcher's")
    p.add_argument("--param", action="append", default=[], type=name_value, metavar="NAME=VALUE")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    params = dict(args.param)
    sitl = REPO.parent / "shared" / "sitl"
    with tempfile.TemporaryDirectory(prefix="step-response-") as tmp:
        if args.autopilot == "px4":
            binary = (args.binary or sitl / "px4" / "bin" / "px4").resolve()
            (inst,) = px4_instances(
                binary,
                1,
                Path(tmp),
                GeoOrigin(),
                args.speed,
                free_px4_indices(1, first=7),
                tuning="stock" if args.stock else "tracking",
            )
            autopilot = PX4
        else:
            binary = (args.binary or sitl / "ardupilot" / "arducopter").resolve()
            (inst,) = ardupilot_instances(
                binary, 1, Path(tmp), GeoOrigin(), json_host=None, first_index=7, tuning="stock" if args.stock else "tracking"
            )
            autopilot = ARDUPILOT
        launcher = Launcher([inst])
        launcher.start()
        try:
            if args.autopilot == "px4":
                log = inst.workdir / "sitl.log"
                while "Startup script returned successfully" not in log.read_text(errors="replace"):
                    time.sleep(0.2)
            result = fly(inst.mavlink, autopilot, params, WORLD.lag_tau_s)
        finally:
            launcher.stop()
    steps = result["steps"]
    tuning = "stock" if args.stock else "the launcher's tuning"
    print(
        f"{args.autopilot}, {tuning}, {params or 'no other parameter'}: velocity steps against the kinematic lag"
    )
    print("| command (NED u/s) | mean error (u/s) | t63 (s) | velocity in the last second (u/s) |")
    print("|---|---|---|---|")
    for s in steps:
        print(f"| {s['command_u_per_s']} | {s['err_u_per_s']:.3f} | {s['t63_s']} | {s['end_u_per_s']} |")
    mean_err = round(float(np.mean([s["err_u_per_s"] for s in steps])), 3)
    print(f"mean error {mean_err} u/s (kinematic t63: {WORLD.lag_tau_s} s)")
    if args.json:
        print(
            json.dumps(
                {"autopilot": args.autopilot, "stock": args.stock, **result, "mean_err_u_per_s": mean_err}
            )
        )


if __name__ == "__main__":
    main()
