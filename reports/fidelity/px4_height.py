"""PX4's height estimate against SIH's downward rangefinder, from a ``sim-bridge eval --airframe px4`` study's tlogs.

Per vehicle, binned by vehicle time (300 s): the median and the 10th/90th percentiles of
(EKF2 height above its origin - the rangefinder's reading) over the readings taken within
0.1 rad of level, and the readings of 0 (the vehicle on SIH's ground) with what the estimate
said then, from the vehicle's first take-off on (above 1 m). A vehicle whose difference is positive flies lower than it believes. SIH's ground
is flat (the world's buildings are not in it), so over a building the rangefinder still
measures to the ground. Used for docs/flightlink.md, "The floor where the rangefinder sees the
ground".

python reports/fidelity/px4_height.py out/fidelity/px4-paper-maac-quiet
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402


def height_pairs(tlog: Path) -> tuple[np.ndarray, np.ndarray]:
    """((K, 3) vehicle s, EKF height m, range m) for level readings; (G, 2) vehicle s, EKF height
    at range 0; both from the first reading above 1 m on."""
    m = mavutil.mavlink_connection(str(tlog), dialect="common")
    z, att, level, grounded, airborne = None, (0.0, 0.0), [], [], False
    while (
        msg := m.recv_match(blocking=False, type=["LOCAL_POSITION_NED", "DISTANCE_SENSOR", "ATTITUDE"])
    ) is not None:
        kind = msg.get_type()
        if kind == "LOCAL_POSITION_NED":
            z = (msg.time_boot_ms / 1000.0, -msg.z)
        elif kind == "ATTITUDE":
            att = (msg.roll, msg.pitch)
        elif z is not None and msg.orientation == mavutil.mavlink.MAV_SENSOR_ROTATION_PITCH_270:
            d = msg.current_distance / 100.0
            airborne = airborne or d > 1.0  # from the first take-off on (not the wait on the pad)
            if not airborne:
                continue
            if d == 0.0:
                grounded.append(z)
            elif d < msg.max_distance / 100.0 and abs(att[0]) < 0.1 and abs(att[1]) < 0.1:
                level.append((z[0], z[1], d))
    return np.array(level).reshape(-1, 3), np.array(grounded).reshape(-1, 2)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("study", type=Path, help="a sim-bridge eval --out folder (with logs/*/mavlink.tlog)")
    p.add_argument("--bin-s", type=float, default=300.0)
    a = p.parse_args()
    for tlog in sorted(a.study.glob("logs/*-v[0-9]-*/mavlink.tlog")):
        vehicle = tlog.parent.name.split("-")[1]
        level, grounded = height_pairs(tlog)
        print(f"{vehicle}: {len(level)} level readings")
        for t0 in np.arange(0.0, level[:, 0].max() if len(level) else 0.0, a.bin_s):
            s = level[(level[:, 0] >= t0) & (level[:, 0] < t0 + a.bin_s)]
            if len(s):
                d = s[:, 1] - s[:, 2]
                print(
                    f"  {t0:6.0f}-{t0 + a.bin_s:6.0f} s: n {len(s):4d}, EKF height - range median {np.median(d):+.2f} m"
                    f" (p10 {np.percentile(d, 10):+.2f}, p90 {np.percentile(d, 90):+.2f})"
                )
        if len(grounded):
            print(
                f"  range 0 (on SIH's ground) in {len(grounded)} readings, {grounded[0, 0]:.0f}-{grounded[-1, 0]:.0f} s;"
                f" the estimate said {np.median(grounded[:, 1]):.2f} m (median), up to {grounded[:, 1].max():.2f} m"
            )


if __name__ == "__main__":
    main()
