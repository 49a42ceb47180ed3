"""PX4's velocity stops, measured in a study's tlogs: the numbers behind flightlink's PX4 braking model.

Every time flightlink's commanded velocity (SET_POSITION_TARGET_LOCAL_NED, velocity only) drops
from at least 0.5 u/s to below 0.05 u/s, or reverses, on one axis group (level: north and east
together; vertical: up or down), and stays so until the vehicle has stopped, this finds in the
vehicle's LOCAL_POSITION_NED how far it went on along the velocity it had (u: the integral of
the velocity it reported; the position's own change beside it) and when that velocity fell
below 5 % (s, vehicle time from the setpoint's send). A stop cut short by a new
command towards the old direction, or by a position setpoint, is left out. The fit
``d = v r + v^2 / 2a`` of the zero-velocity stops' 90th percentiles per speed bin, rounded to
the longer stop, gives ``reaction_s``, ``brake_accel_u_per_s2`` and the vertical pair
(docs/flightlink.md, "Braking model"). It also prints how far the position went in one second
beyond what the velocity it reported accounts for (PX4 holds the estimated velocity, so that
part is not braked).

    python reports/fidelity/px4_stops.py out/fidelity/px4-paper-maac-final [--json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

VELOCITY_ONLY = 3527
"""SET_POSITION_TARGET_LOCAL_NED type_mask flightlink sends for a velocity setpoint."""
FAST_U_PER_S = 0.5
ZERO_U_PER_S = 0.05
STOPPED = 0.05
"""A stop ends when the velocity along the old direction is below this fraction of the speed."""
MAX_STOP_S = 6.0
BINS_U_PER_S = (0.25, 0.5, 0.75, 1.0, 1.5)
"""Speed bins of the table (u/s at the zero command)."""
FIT_BINS_U_PER_S = tuple(np.round(np.arange(0.25, 1.56, 0.1), 2))
"""Narrower bins for the fit (at least 5 stops each)."""


def read_tlog(path: Path, unit_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(setpoints, positions) of one tlog, u: setpoints (S, 5) wall s, type_mask, NED velocity;
    positions (P, 8) wall s, vehicle s (time_boot_ms), NED position, NED velocity."""
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(path), dialect="common")
    sp, lp = [], []
    while (m := conn.recv_match(type=["SET_POSITION_TARGET_LOCAL_NED", "LOCAL_POSITION_NED"])) is not None:
        if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
            sp.append((m._timestamp, m.type_mask, m.vx / unit_m, m.vy / unit_m, m.vz / unit_m))
        else:
            lp.append(
                (
                    m._timestamp,
                    m.time_boot_ms / 1000.0,
                    *(np.array((m.x, m.y, m.z, m.vx, m.vy, m.vz)) / unit_m),
                )
            )
    return np.array(sp).reshape(-1, 5), np.array(lp).reshape(-1, 8)


def stops(sp: np.ndarray, lp: np.ndarray, axes: list[int]) -> list[dict[str, float | str]]:
    """Every stop of ``axes`` (NED indices: [0, 1] level, [2] vertical) in one tlog."""
    out: list[dict[str, float | str]] = []
    vel_sp = sp[:, 1] == VELOCITY_ONLY
    cmd = sp[:, 2:5][:, axes]
    speed = np.linalg.norm(cmd, axis=1)
    for k in np.flatnonzero(vel_sp[1:] & vel_sp[:-1] & (speed[:-1] >= FAST_U_PER_S)) + 1:
        before = cmd[k - 1] / speed[k - 1]
        if speed[k] > ZERO_U_PER_S and cmd[k] @ before >= -ZERO_U_PER_S:
            continue  # neither zero nor reversed
        j = int(np.searchsorted(lp[:, 0], sp[k, 0])) - 1  # the last position flightlink had
        if j < 0:
            continue
        v0 = lp[j, 5:8][axes]
        s0 = float(np.linalg.norm(v0))
        if s0 < 0.5 * FAST_U_PER_S:
            continue
        along, p0 = v0 / s0, lp[j, 2:5][axes]
        t0 = float(np.interp(sp[k, 0], lp[:, 0], lp[:, 1]))
        until = np.searchsorted(lp[:, 0], lp[j, 0] + MAX_STOP_S)
        trace = lp[j + 1 : until]
        still = trace[:, 5:8][:, axes] @ along
        braked = np.cumsum(still * np.diff(trace[:, 1], prepend=lp[j, 1]))  # the velocity's integral
        gone = (trace[:, 2:5][:, axes] - p0) @ along
        below = np.flatnonzero(still < STOPPED * s0)
        if not len(below):
            continue
        end = below[0]
        later = (sp[:, 0] > sp[k, 0]) & (sp[:, 0] <= trace[end, 0])
        if np.any(~vel_sp[later]) or np.any(cmd[later] @ along > ZERO_U_PER_S):
            continue  # a new move (or a hold) before the stop
        zero = speed[k] <= ZERO_U_PER_S and np.all(np.linalg.norm(cmd[later], axis=1) <= ZERO_U_PER_S)
        out.append(
            {
                "to": "zero" if zero else "reverse",
                "speed_u_per_s": round(s0, 3),
                "distance_u": round(float(braked[: end + 1].max(initial=0.0)), 3),
                "position_u": round(float(gone[: end + 1].max(initial=0.0)), 3),
                "stop_s": round(float(trace[end, 1] - t0), 3),
            }
        )
    return out


def wander_u(lp: np.ndarray, horizon_s: float = 1.0) -> np.ndarray:
    """Level distance (u) the position went in each ``horizon_s`` beyond the integral of the
    velocity LOCAL_POSITION_NED reported with it, on a 0.05 s grid."""
    t = np.arange(lp[0, 1], lp[-1, 1], 0.05)
    pos = np.stack([np.interp(t, lp[:, 1], lp[:, 2 + i]) for i in range(2)], axis=1)
    moved = np.cumsum(np.stack([np.interp(t, lp[:, 1], lp[:, 5 + i]) for i in range(2)], axis=1), 0) * 0.05
    k = int(round(horizon_s / 0.05))
    return np.linalg.norm((pos[k:] - pos[:-k]) - (moved[k:] - moved[:-k]), axis=1)


def fit(rows: list[dict[str, float | str]]) -> dict[str, float | None]:
    """Reaction (s) and deceleration (u/s^2) of ``d = v r + v^2 / 2a`` through the zero stops'
    90th-percentile distance per speed bin (at the bin's median speed), least squares with
    ``1 / 2a >= 0``: where the distance grows no faster than the speed (a first-order lag, as
    PX4's vertically), ``a`` is None and ``r`` the lag."""
    v = np.array([r["speed_u_per_s"] for r in rows if r["to"] == "zero"], dtype=np.float64)
    d = np.array([r["distance_u"] for r in rows if r["to"] == "zero"], dtype=np.float64)
    pts = [
        (np.median(v[m]), np.percentile(d[m], 90))
        for lo, hi in zip(FIT_BINS_U_PER_S, FIT_BINS_U_PER_S[1:])
        if (m := (v >= lo) & (v < hi)).sum() >= 5
    ]
    vs, ds = np.array(pts).T
    (r, b), *_ = np.linalg.lstsq(np.stack([vs, vs**2], axis=1), ds, rcond=None)
    if b <= 0.0:
        r, b = float(vs @ ds / (vs @ vs)), 0.0
    accel = round(float(1.0 / (2.0 * b)), 3) if b > 0.0 else None  # None: no deceleration limit seen
    return {"reaction_s": round(float(r), 3), "brake_accel_u_per_s2": accel, "bins": len(pts)}


def table(rows: list[dict[str, float | str]], axis: str) -> list[str]:
    """One line per (to, speed bin): stops, median speed, distance p50/p90/max, stop time p50/p90."""
    lines = []
    for to in ("zero", "reverse"):
        for lo, hi in zip(BINS_U_PER_S, BINS_U_PER_S[1:]):
            sel = [r for r in rows if r["to"] == to and lo <= r["speed_u_per_s"] < hi]
            if not sel:
                continue
            v, d, x, s = (
                np.array([r[key] for r in sel])
                for key in ("speed_u_per_s", "distance_u", "position_u", "stop_s")
            )
            lines.append(
                f"{axis:<8} {to:<8} {lo:.2f}-{hi:.2f} {len(sel):6d} {np.median(v):6.2f}"
                f" {np.median(d):6.2f} {np.percentile(d, 90):6.2f} {d.max():6.2f}"
                f" {np.median(s):6.2f} {np.percentile(s, 90):6.2f} {np.percentile(x, 90):6.2f}"
            )
    return lines


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out", type=Path, help="the study's --out (logs/*/mavlink.tlog, study.json)")
    p.add_argument("--json", action="store_true", help="also print one JSON line (the stops' fit) last")
    args = p.parse_args()
    tlogs = sorted(args.out.glob("logs/*/mavlink.tlog"))
    if not tlogs:
        raise SystemExit(f"{args.out}: no logs/*/mavlink.tlog")
    unit_m = json.loads((args.out / "study.json").read_text())["identity"]["world"]["unit_m"]
    level: list[dict[str, float | str]] = []
    vertical: list[dict[str, float | str]] = []
    wander = []
    for path in tlogs:
        sp, lp = read_tlog(path, unit_m)
        if len(sp) < 2 or len(lp) < 2:
            continue
        level += stops(sp, lp, [0, 1])
        vertical += stops(sp, lp, [2])
        wander.append(wander_u(lp))
    print(f"{len(tlogs)} tlogs; u = {unit_m} m; distance u, time s (vehicle)")
    print("axis     to       speed     stops  speed   d p50  d p90  d max  t p50  t p90  position p90")
    print("\n".join(table(level, "level") + table(vertical, "vertical")))
    fits = {"level": fit(level), "vertical": fit(vertical)}
    w = np.concatenate(wander)
    drift = {f"p{q}": round(float(np.percentile(w, q)), 3) for q in (50, 90, 99)}
    print(f"fit (90th percentiles): level {fits['level']}, vertical {fits['vertical']}")
    print(f"level position change in 1 s beyond the reported velocity's, u: {drift}")
    if args.json:
        print(
            json.dumps(
                {"tlogs": len(tlogs), "stops": len(level) + len(vertical), **fits, "wander_1s_u": drift}
            )
        )


if __name__ == "__main__":
    main()
