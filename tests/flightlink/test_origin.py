"""flightlink's local frame placed by the autopilot's EKF origin (GPS_GLOBAL_ORIGIN) against the
fleet's geodetic anchor of the world origin (``world_origin_geo``): the conversion, the message
flow with the scripted autopilot (asked for, refused when implausible, missing, moved in flight)
and a flight on sim-bridge's JSBSim vehicle whose EKF origin is not the world origin."""

from __future__ import annotations

import math
import threading
from pathlib import Path
from types import SimpleNamespace

import pytest
from flhelpers import Flightlink, Observer, StandInWorld, Vehicles, fly_here, records, start_pilot, wait_for
from hypothesis import given
from hypothesis import strategies as st

from flightlink.errors import LinkTimeout, OriginRefused
from flightlink.frames import ekf_origin_enu_u
from flightlink.scripted import Script
from uavlds.geodesy import GeoOrigin

WORLD = GeoOrigin()  # the world origin's anchor in every test here (CMAC)
ANCHOR = [WORLD.lat_deg, WORLD.lon_deg, WORLD.alt_m]
UNIT_M = 2.0  # the default world's metres per u


def e7(north_m: float, east_m: float, down_m: float) -> tuple[int, int, int]:
    """GPS_GLOBAL_ORIGIN's integer fields of the point (north, east, down) m from the world origin."""
    lat, lon, alt = WORLD.to_geodetic(north_m, east_m, down_m)
    return round(lat * 1e7), round(lon * 1e7), round(alt * 1e3)


@given(
    st.floats(-500, 500), st.floats(-500, 500), st.floats(-50, 50), st.floats(-60, 60), st.floats(-179, 179)
)
def test_ekf_origin_lands_where_the_world_put_it(
    north: float, east: float, down: float, lat: float, lon: float
):
    """The world's NED -> geodetic (sim_bridge), then flightlink's geodetic -> world ENU, round trip
    to the message's resolution (1e-7 deg: 1.1 cm; 1 mm) anywhere on the globe."""
    world = GeoOrigin(lat, lon, 100.0)
    la, lo, al = world.to_geodetic(north, east, down)
    msg = SimpleNamespace(latitude=round(la * 1e7), longitude=round(lo * 1e7), altitude=round(al * 1e3))
    at = ekf_origin_enu_u((lat, lon, 100.0), msg, UNIT_M)
    assert math.dist((at.x_u, at.y_u, at.z_u), (east / UNIT_M, north / UNIT_M, -down / UNIT_M)) < 0.01


def fly_scripted(
    tmp_path: Path, bundle: Path, script: Script, n: int, stop: threading.Event | None = None, **link
) -> dict:
    """``n`` decisions against the scripted autopilot, anchored at :data:`ANCHOR` (``link``: more
    link settings); the summary."""
    port, pilot = start_pilot(script)
    world = StandInWorld("origin", 1)  # staging with no spawn for us: the vehicle holds where it is
    link = {"connect": f"tcp:127.0.0.1:{port}", **link}
    try:
        return fly_here(tmp_path, bundle, port, world, n, stop, world_origin_geo=ANCHOR, link=link)
    finally:
        pilot.terminate()
        world.close()


def test_world_position_and_setpoints_shift_by_the_ekf_origin(tmp_path: Path, bundle3: Path) -> None:
    """EKF origin 0.6 m north, 0.3 m west and 0.5 m below the world origin: LOCAL_POSITION_NED
    (0, 0, -6) m reads as world (-0.15, 0.3, 2.75) u, and the hold's setpoint goes back to (0, 0, -6)."""
    script = Script(step_ms=50, period_wall_s=0.005, gps_origin_e7=e7(0.6, -0.3, 0.5))
    fly_scripted(tmp_path, bundle3, script, 6)
    recs = records(tmp_path)
    (event,) = [r for r in recs if r.get("what") == "ekf_origin"]
    assert math.dist(event["origin_enu_u"], (-0.15, 0.3, -0.25)) < 0.01
    decisions = [r for r in recs if r.get("kind") == "decision"]
    assert len(decisions) == 6
    for d in decisions:
        assert math.dist(d["pos_enu"], (-0.15, 0.3, 2.75)) < 0.01, d["pos_enu"]
        assert math.dist(d["setpoint"]["ned"], (0.0, 0.0, -6.0)) < 0.02, d["setpoint"]


def test_implausible_or_missing_ekf_origin_is_refused(tmp_path: Path, bundle3: Path) -> None:
    """An EKF origin 80 m from origin_enu_u (beyond link.origin_max_offset_m 50) stops the flight
    before arming; one that never comes is a bounded wait, then a clear error."""
    far = Script(step_ms=50, period_wall_s=0.005, gps_origin_e7=e7(80.0, 0.0, 0.0))
    with pytest.raises(OriginRefused, match=r"lies 80\.0 m from origin_enu_u"):
        fly_scripted(tmp_path / "far", bundle3, far, 1)
    none = Script(step_ms=50, period_wall_s=0.005)
    with pytest.raises(LinkTimeout, match="no GPS_GLOBAL_ORIGIN"):
        fly_scripted(tmp_path / "none", bundle3, none, 1, origin_timeout_s=2.0)


def test_ekf_origin_moved_in_flight_holds(tmp_path: Path, bundle3: Path) -> None:
    """GPS_GLOBAL_ORIGIN moves 1 m in flight (an EKF origin reset): no decision after it, zero velocity."""
    script = Script(
        step_ms=50, period_wall_s=0.005, gps_origin_e7=e7(0.0, 0.0, 0.0), faults={40: "origin_moves"}
    )
    stop = threading.Event()
    threading.Timer(4.0, stop.set).start()
    summary = fly_scripted(tmp_path, bundle3, script, 10_000, stop)
    assert summary["decisions"]["origin_moved"] == 1
    recs = records(tmp_path)
    (moved,) = [i for i, r in enumerate(recs) if r.get("what") == "origin_moved"]
    assert abs(recs[moved]["moved_m"] - 1.0) < 0.02
    assert 0 < summary["decisions"]["decisions"] < 6  # 40 samples of 50 ms: about 4 decisions, then none
    assert not [r for r in recs[moved:] if r.get("kind") == "decision"]


@pytest.mark.slow
def test_jsbsim_vehicle_flies_in_the_world_frame(tmp_path: Path, bundle3: Path) -> None:
    """sim-bridge's vehicle has its EKF origin at CMAC; the fleet file's anchor puts the world origin
    1.2 m north and 0.8 m west of it (so the EKF origin sits at world (0.4, -0.6, 0) u). Staged to
    world (0, 0, 4) u, the vehicle's own LOCAL_POSITION_NED reads (1.2, -0.8) m north/east, and
    the state it publishes is that position moved into the world."""
    anchor = WORLD.to_geodetic(1.2, -0.8, 0.0)
    world = StandInWorld("origin-j", 1)
    world.spawn = {0: (0.0, 0.0, 4.0)}
    vehicles = Vehicles(1, 10)
    args = world.zenoh_args(0) + ["--world-origin", *map(str, anchor)]
    f = Flightlink(bundle3, vehicles.url(0), 0, "origin-j", tmp_path, args)
    obs = None
    try:
        assert wait_for(lambda: (s := world.states.get(0)) and math.dist(s.pos_enu_u, (0, 0, 4)) < 0.2, 90), (
            world.states,
            f.proc.poll(),
        )
        obs = Observer(vehicles.port(0))
        obs.pump(0.5)
        north, east, down = obs.ned
        assert math.dist((north, east), (1.2, -0.8)) < 0.4, obs.ned  # where it really is
        s = world.states[0]
        truth = (
            east / UNIT_M + 0.4,
            north / UNIT_M - 0.6,
            -down / UNIT_M,
        )  # + the EKF origin's world position
        assert math.dist(s.pos_enu_u, truth) < 0.1, (s.pos_enu_u, truth)
    finally:
        if obs is not None:
            obs.close()
        f.close()
        vehicles.close()
        world.close()
