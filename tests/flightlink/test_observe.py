"""The onboard observation: the training builder fed from telemetry, peers and the world."""

from __future__ import annotations

import time
from types import SimpleNamespace

import numpy as np

from flightlink.observe import Observer, rays_from_distance_sensors
from flightlink.peers import Heard
from uavlds.config import WorldConfig
from uavlds.geometry import cast_rays
from uavlds.layout import ObservationLayout
from uavlds.observation import build_observation
from uavlds.wire import Payload, VehicleState, WorldSnapshot

WORLD = WorldConfig(n_uavs=3)
SNAP = WorldSnapshot(
    time_s=0.0,
    episode=0,
    step=0,
    hubs=((1.0, 1.0, 0.0), (-3.0, 2.0, 0.0)),
    big_box=(1.0, 1.0, 5.0),
    small_box=None,
    buildings=((2.0, 2.0, 0.0, 3.0, 3.0, 1.5),),
    payloads={1: Payload(1, (4.0, 4.0, 0.0))},
)


def reading(orientation: int, cm: int, t_ms: int = 1000, max_cm: int = 500):
    return SimpleNamespace(
        orientation=orientation, current_distance=cm, max_distance=max_cm, time_boot_ms=t_ms
    )


def test_same_vector_as_the_training_builder() -> None:
    """With every peer fresh, the onboard vector is row ``me`` of the training builder's output."""
    now = time.monotonic()
    peers = {
        0: Heard(VehicleState(0, 4, 1.0, (0.5, 0.0, 4.0), (0.1, 0.0, 0.0), 0), now),
        2: Heard(VehicleState(2, 4, 1.0, (-1.0, 1.0, 3.0), (0.0, 0.2, 0.0), 1), now),
    }
    pos, vel = np.array([2.5, 0.5, 1.0], np.float32), np.array([0.0, 0.5, 0.0], np.float32)
    seen = Observer(WORLD, 3, 1, 1.5).observe(pos, vel, SNAP, peers, now, 1.0, None)
    all_pos = np.array([[0.5, 0, 4], pos, [-1, 1, 3]], np.float32)
    all_vel = np.array([[0.1, 0, 0], vel, [0, 0.2, 0]], np.float32)
    rays = cast_rays(all_pos, np.array(SNAP.buildings), WORLD.ray_length_u)
    dest = np.zeros((3, 3), np.float32)
    dest[1] = (4, 4, 0)
    ref = build_observation(
        all_pos, all_vel, np.array([0, 1, 1]), rays, np.array(SNAP.hubs, np.float32),
        np.array(SNAP.big_box, np.float32), np.array(True), np.zeros(3, np.float32), np.array(False),
        dest, WORLD.box_visible_range_u,
    )[1]  # fmt: skip
    np.testing.assert_array_equal(seen.obs, ref)
    assert seen.rays_from == "map" and seen.cargo == 1
    assert seen.obs.shape == (ObservationLayout(3).size,)


def test_stale_peer_is_absent_and_ages_are_vehicle_seconds() -> None:
    now = time.monotonic()
    peers = {0: Heard(VehicleState(0, 1, 0.0, (0.5, 0.0, 4.0), (0.0, 0.0, 0.0), 0), now - 0.2)}
    pos = np.zeros(3, np.float32)
    fresh = Observer(WORLD, 3, 1, 1.5).observe(pos, pos, SNAP, peers, now, 5.0, None)  # 0.2 wall s x5 = 1.0
    stale = Observer(WORLD, 3, 1, 1.5).observe(pos, pos, SNAP, peers, now, 10.0, None)  # 2.0 vehicle s
    assert abs(fresh.peer_ages_s[0] - 1.0) < 0.05 and abs(stale.peer_ages_s[0] - 2.0) < 0.1
    s = ObservationLayout(3).slices["peers"]
    assert np.any(fresh.obs[s][:7] != 0) and len(fresh.fresh_peers) == 1
    assert not np.any(stale.obs[s][:7]) and len(stale.fresh_peers) == 0


def test_distance_sensors_to_rays() -> None:
    """Facing north: YAW_90 is ray 0 (east), NONE ray 2 (north), PITCH_270 ray 8 (down)."""
    orientation_of_ray = [2, 1, 0, 7, 6, 5, 4, 3, 25]
    sensors = {o: reading(o, 500) for o in orientation_of_ray}  # nothing within 5 m
    sensors[2] = reading(2, 250)  # east: half the ray length
    sensors[25] = reading(25, 125, t_ms=1040)  # a reading newer than the tick still counts
    rays = rays_from_distance_sensors(sensors, 0.0, 5.0, 1000, 1000)
    np.testing.assert_allclose(rays, [0.5, 1, 1, 1, 1, 1, 1, 1, 0.25])
    del sensors[4]
    assert rays_from_distance_sensors(sensors, 0.0, 5.0, 1000, 1000) is None  # a ray missing: use the map
    old = {o: reading(o, 500, t_ms=0) for o in orientation_of_ray}
    assert rays_from_distance_sensors(old, 0.0, 5.0, 5000, 1000) is None  # all stale
