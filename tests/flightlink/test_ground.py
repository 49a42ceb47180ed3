"""The geofence's floor from the downward rangefinder (flightlink/ground.py).

Readings are real pymavlink DISTANCE_SENSOR and ATTITUDE messages (what the link stores by
orientation); the geofence is the safety layer's own.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from flightlink.config import SafetyConfig, config_from_dict
from flightlink.errors import FlightlinkConfigError
from flightlink.frames import SENSOR_DOWN
from flightlink.ground import RangefinderFloor, surface_u
from flightlink.safety import Fence, check_move

UNIT_M = 2.0
NO_BUILDINGS = np.zeros((0, 6))
ROOF = np.array([[1.0, 1.0, 0.0, 2.0, 2.0, 1.5]])
"""One building, its roof 1.5 u up over x, y in [1, 2]."""
AGE_MS = 1000


def reading(
    t_ms: int, clearance_cm: int, lo_cm: int = 10, hi_cm: int = 4000
) -> mavlink.MAVLink_distance_sensor_message:
    return mavlink.MAVLink_distance_sensor_message(t_ms, lo_cm, hi_cm, clearance_cm, 0, 0, SENSOR_DOWN, 0)


def level(roll: float = 0.0, pitch: float = 0.0) -> mavlink.MAVLink_attitude_message:
    return mavlink.MAVLink_attitude_message(0, roll, pitch, 0.0, 0.0, 0.0, 0.0)


def lift(floor: RangefinderFloor, pos, msg, attitude=None, buildings=NO_BUILDINGS, now_ms=None) -> float:
    now = msg.time_boot_ms if now_ms is None else now_ms
    return floor.update(np.array(pos, float), {SENSOR_DOWN: msg}, attitude or level(), buildings, now, AGE_MS)


def test_a_surface_closer_than_the_estimate_says_raises_the_floor_by_the_difference() -> None:
    floor = RangefinderFloor(UNIT_M, max_u=2.0)
    # the estimate says 1.0 u (2 m) up; the rangefinder measures 1.3 m: 0.35 u closer
    assert lift(floor, (0, 0, 1.0), reading(0, 130)) == pytest.approx(0.35)
    # tilted 0.3 rad in roll, the beam is longer than the height: 1.3 m / cos(0.3)
    assert lift(
        floor, (0, 0, 1.0), reading(500, round(130 / math.cos(0.3))), level(roll=0.3)
    ) == pytest.approx(0.35, abs=0.01)
    # on the ground (SIH reports 0 with min_distance 0) while the estimate says 1.85 u: capped at max_u
    assert lift(floor, (0, 0, 1.85), reading(1000, 0, lo_cm=0)) == pytest.approx(1.85)
    assert lift(floor, (0, 0, 3.0), reading(1500, 0, lo_cm=0)) == 2.0
    assert dict(floor.counters) == {"used": 4, "lifted": 4}


def test_over_a_roof_the_clearance_is_to_the_roof() -> None:
    floor = RangefinderFloor(UNIT_M, max_u=2.0)
    assert surface_u(1.5, 1.5, ROOF) == 1.5 and surface_u(0.5, 1.5, ROOF) == 0.0
    assert lift(floor, (1.5, 1.5, 2.5), reading(0, 200), buildings=ROOF) == pytest.approx(
        0.0, abs=1e-9
    )  # 1 u over it
    assert lift(floor, (1.5, 1.5, 2.5), reading(500, 120), buildings=ROOF) == pytest.approx(0.4)


def test_an_estimate_that_is_too_low_leaves_the_floor_where_it_is() -> None:
    assert (
        lift(RangefinderFloor(UNIT_M, max_u=2.0), (0, 0, 1.0), reading(0, 280)) == 0.0
    )  # 0.4 u higher than it believes


def test_readings_that_measure_nothing_useful_leave_the_fence_plain_and_are_counted() -> None:
    floor = RangefinderFloor(UNIT_M, max_u=2.0)
    pos = (0, 0, 1.0)
    assert lift(floor, pos, reading(0, 130), now_ms=5_000) == 0.0  # 5 s old
    assert lift(floor, pos, reading(6_000, 5000)) == 0.0  # beyond max_distance: nothing below in range
    assert lift(floor, pos, reading(6_500, 5)) == 0.0  # below min_distance
    assert lift(floor, pos, reading(7_000, 65535, hi_cm=65535)) == 0.0  # "unknown"
    assert lift(floor, pos, reading(7_500, 130), level(roll=0.5)) == 0.0
    assert lift(floor, pos, reading(8_000, 130), level(pitch=float("nan"))) == 0.0
    assert lift(floor, (0, 0, float("nan")), reading(8_500, 130)) == 0.0
    assert dict(floor.counters) == {"stale": 1, "range": 3, "tilt": 2, "nonfinite": 1}


def test_a_reading_counts_once_and_lifts_only_while_fresh() -> None:
    floor = RangefinderFloor(UNIT_M, max_u=2.0)
    msg = reading(1000, 130)
    lifts = [lift(floor, (0, 0, 1.0), msg, now_ms=now) for now in (1000, 1500, 2000, 2500)]
    assert lifts == pytest.approx([0.35, 0.35, 0.35, 0.0])  # then older than AGE_MS
    assert floor.counters["used"] == 1 and floor.counters["lifted"] == 3


def test_no_rangefinder_or_switched_off_means_no_lift() -> None:
    assert (
        RangefinderFloor(UNIT_M, max_u=2.0).update(np.array([0, 0, 1.0]), {}, None, NO_BUILDINGS, 0, AGE_MS)
        == 0.0
    )
    assert lift(RangefinderFloor(UNIT_M, max_u=0.0), (0, 0, 1.0), reading(0, 130)) == 0.0


def test_the_raised_floor_stops_a_descent_the_plain_fence_lets_through() -> None:
    cfg = SafetyConfig()
    fence = Fence.from_world(half_extent_u=6.5, ceiling_u=10.0, margin_u=0.5)
    raised = fence.with_floor_raised(0.35)
    assert raised.lo[2] == pytest.approx(0.85) and fence.lo[2] == 0.5  # the original is unchanged

    def down(f: Fence) -> tuple[str, ...]:  # from 2.15 u at 1 u/s: room to stop above 0.5 u, not above 0.85 u
        return check_move(
            np.array([0.0, 0.0, 2.15]),
            np.array([0.0, 0.0, -1.0]),
            np.zeros(3),
            0.5,
            0.5,
            f,
            NO_BUILDINGS,
            np.zeros((0, 3)),
            cfg,
        ).interventions

    assert down(fence) == ()
    assert down(raised) == ("geofence",)
    assert Fence.from_world(6.5, 2.0, 0.5).with_floor_raised(5.0).lo[2] == pytest.approx(
        1.0
    )  # half way up at most


def test_a_negative_limit_is_a_config_error() -> None:
    with pytest.raises(FlightlinkConfigError, match="rangefinder_floor_max_u"):
        config_from_dict({"safety": {"rangefinder_floor_max_u": -1.0}})


finite_or_not = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(max_examples=300, deadline=None)
@given(
    pos=st.tuples(finite_or_not, finite_or_not, finite_or_not),
    cm=st.integers(0, 65535),
    lo=st.integers(0, 65535),
    hi=st.integers(0, 65535),
    roll=finite_or_not,
    pitch=finite_or_not,
    t_ms=st.integers(0, 2**32 - 1),
)
def test_any_reading_leaves_a_finite_lift_within_its_bound(pos, cm, lo, hi, roll, pitch, t_ms) -> None:
    floor = RangefinderFloor(UNIT_M, max_u=2.0)
    msg = mavlink.MAVLink_distance_sensor_message(t_ms, lo, hi, cm, 0, 0, SENSOR_DOWN, 0)
    value = lift(floor, pos, msg, level(roll, pitch), ROOF)
    assert math.isfinite(value) and 0.0 <= value <= 2.0
    assert sum(v for k, v in floor.counters.items() if k != "lifted") == 1
