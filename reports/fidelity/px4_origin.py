"""Where PX4's local frame sits in the world: LOCAL_POSITION_NED (what flightlink flies by)
against GLOBAL_POSITION_INT mapped through the world origin (what the world server judges),
and the offset PX4's EKF origin (GPS_GLOBAL_ORIGIN) predicts for it.

For one landed vehicle of ``sim-bridge sitl --autopilot px4 --n 1`` (offboard link
``udpin:127.0.0.1:14540``); every offset in m, NED.

python reports/fidelity/px4_origin.py udpin:127.0.0.1:14540 --seconds 100
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from pymavlink import mavutil

from uavlds.geodesy import GeoOrigin

MSG_LOCAL, MSG_GLOBAL, MSG_ORIGIN, MSG_HOME = 32, 33, 49, 242
CMD_SET_MESSAGE_INTERVAL, CMD_REQUEST_MESSAGE = 511, 512


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("url", help="the vehicle's offboard MAVLink link")
    p.add_argument("--seconds", type=float, default=100.0, help="wall seconds to listen")
    args = p.parse_args()
    link = mavutil.mavlink_connection(args.url, source_system=250, source_component=191)
    link.wait_heartbeat(timeout=120)
    world, local, ekf = GeoOrigin(), None, None
    offsets, asked, end = [], 0.0, time.monotonic() + args.seconds
    while time.monotonic() < end:
        if time.monotonic() - asked > 3.0:  # PX4 may drop a request while it boots: ask again
            for cmd, msg_id, arg in (
                (CMD_SET_MESSAGE_INTERVAL, MSG_LOCAL, 200_000),
                (CMD_SET_MESSAGE_INTERVAL, MSG_GLOBAL, 200_000),
                (CMD_REQUEST_MESSAGE, MSG_ORIGIN, 0),
            ):
                link.mav.command_long_send(
                    link.target_system, link.target_component, cmd, 0, msg_id, arg, 0, 0, 0, 0, 0
                )
            asked = time.monotonic()
        msg = link.recv_match(
            type=["LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "GPS_GLOBAL_ORIGIN"], timeout=1
        )
        if msg is None:
            continue
        if msg.get_type() == "LOCAL_POSITION_NED":
            local = msg
        elif msg.get_type() == "GPS_GLOBAL_ORIGIN":
            ekf = msg
        elif local is not None and abs(msg.time_boot_ms - local.time_boot_ms) < 300:
            judged = np.array(world.to_ned(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3))
            offsets.append(np.array((local.x, local.y, local.z)) - judged)
    if not offsets:
        raise SystemExit("px4_origin: no LOCAL_POSITION_NED and GLOBAL_POSITION_INT pair received")
    d = np.array(offsets)
    print(
        f"LOCAL_POSITION_NED - world position: median {np.median(d, axis=0).round(3)}, "
        f"spread (p95 - p5) {(np.percentile(d, 95, axis=0) - np.percentile(d, 5, axis=0)).round(3)}, {len(d)} pairs"
    )
    if ekf is not None:
        at = world.to_ned(ekf.latitude * 1e-7, ekf.longitude * 1e-7, ekf.altitude * 1e-3)
        print(
            f"predicted by GPS_GLOBAL_ORIGIN (minus the EKF origin's world position): {-np.array(at).round(3)}"
        )


if __name__ == "__main__":
    main()
