"""ENU world units <-> LOCAL_NED metres, and DISTANCE_SENSOR orientations -> world rays."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightlink.frames import SENSOR_DOWN, EnuU, Frames, NedM, sensor_ray_index
from uavlds.layout import ACTION_DIRECTIONS, ACTIONS, RAY_DIRECTIONS


def test_axes_and_scale() -> None:
    f = Frames(unit_m=2.0)
    assert f.pos_to_ned(EnuU(1.0, 0.0, 0.0)) == NedM(0.0, 2.0, -0.0)  # east
    assert f.pos_to_ned(EnuU(0.0, 1.0, 0.0)) == NedM(2.0, 0.0, -0.0)  # north
    assert f.pos_to_ned(EnuU(0.0, 0.0, 1.0)) == NedM(0.0, 0.0, -2.0)  # up is negative down


def test_every_action_maps_to_the_named_ned_direction() -> None:
    """forward = east, left = north, up = -down (docs/environment.md, docs/flightlink.md)."""
    f = Frames(unit_m=2.0)
    expected = {
        "stay": (0, 0, 0),
        "forward": (0, 2, 0),
        "backward": (0, -2, 0),
        "left": (2, 0, 0),
        "right": (-2, 0, 0),
        "up": (0, 0, -2),
        "down": (0, 0, 2),
    }
    for (name, _), d in zip(ACTIONS, ACTION_DIRECTIONS):
        v = f.vel_to_ned(EnuU.of(d))
        assert (v.north_m, v.east_m, v.down_m) == pytest.approx(expected[name]), name


def test_origin_offset_round_trip() -> None:
    f = Frames(unit_m=1.5, origin_enu_u=(3.0, -2.0, 0.5))
    p = EnuU(1.25, 4.0, 6.5)
    ned = f.pos_to_ned(p)
    assert (ned.north_m, ned.east_m, ned.down_m) == pytest.approx((9.0, -2.625, -9.0))
    back = f.pos_to_enu(ned)
    assert (back.x_u, back.y_u, back.z_u) == pytest.approx((p.x_u, p.y_u, p.z_u))
    v = EnuU(0.5, -1.0, 0.25)
    vb = f.vel_to_enu(f.vel_to_ned(v))  # velocities ignore the origin
    assert (vb.x_u, vb.y_u, vb.z_u) == pytest.approx((0.5, -1.0, 0.25))


def test_sensor_orientation_facing_north() -> None:
    """Facing north, YAW_90 (right of the nose) looks east = ray 0, NONE looks north = ray 2."""
    rays = {o: sensor_ray_index(o, 0.0) for o in range(8)}
    assert rays == {2: 0, 1: 1, 0: 2, 7: 3, 6: 4, 5: 5, 4: 6, 3: 7}
    assert sensor_ray_index(SENSOR_DOWN, 0.0) == 8
    assert sensor_ray_index(24, 0.0) is None  # PITCH_90 (up) is not an observation ray


def test_sensor_orientation_follows_yaw() -> None:
    """Facing east (yaw 90 deg), the nose sensor looks along +x = ray 0; in between rays: None."""
    assert sensor_ray_index(0, math.pi / 2) == 0
    heading = {k: (90.0 - 45.0 * k) % 360 for k in range(8)}
    for k, h in heading.items():
        d = RAY_DIRECTIONS[k]
        assert math.degrees(math.atan2(d[0], d[1])) % 360 == pytest.approx(h, abs=1e-4)
    assert sensor_ray_index(0, math.radians(22.5)) is None
    assert sensor_ray_index(0, math.radians(5.0)) == 2


def test_dataclass_array_is_enu_order() -> None:
    np.testing.assert_array_equal(EnuU(1, 2, 3).array(), np.array([1, 2, 3], np.float32))
