"""The observation on board: telemetry + peers + world, through the training builder.

:func:`uavlds.observation.build_observation` is the one builder used in training, in the world
server and here, so the policy sees on the vehicle exactly the vector it was trained on. This
module only fills its inputs:

* INS: own position and velocity from LOCAL_POSITION_NED (through :class:`~flightlink.frames.Frames`),
  own cargo and destination from the world server's snapshot;
* ray-cast: DISTANCE_SENSOR messages, one per ray orientation, when all 9 are fresh; otherwise
  :func:`uavlds.geometry.cast_rays` against the snapshot's building map;
* RADAR: each peer's last Zenoh state; a peer older than the timeout reads as absent
  (``peer_present=False``: zeros in its slot), as do peers never heard; hubs and waiting boxes
  from the snapshot.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from flightlink.frames import sensor_ray_index
from flightlink.peers import Heard
from uavlds.config import WorldConfig
from uavlds.layout import N_RAYS
from uavlds.observation import build_observation
from uavlds.wire import WorldSnapshot


def rays_from_distance_sensors(
    sensors: dict[int, Any], yaw_rad: float, ray_length_m: float, now_ms: int, max_age_ms: int
) -> np.ndarray | None:
    """(9,) ray hit fractions from DISTANCE_SENSOR messages by orientation, or None if any ray is missing/stale.

    A reading at or beyond the sensor's ``max_distance`` is "nothing hit" (1.0); otherwise the
    distance over the ray length, capped at 1.
    """
    out = np.full(N_RAYS, np.nan)
    for orientation, msg in sensors.items():
        k = sensor_ray_index(orientation, yaw_rad)
        if k is None or abs(now_ms - msg.time_boot_ms) > max_age_ms:  # (a reading may be newer than now_ms)
            continue
        if msg.current_distance >= msg.max_distance:
            out[k] = 1.0
        else:
            out[k] = min(msg.current_distance / 100.0 / ray_length_m, 1.0)
    return None if np.isnan(out).any() else out


@dataclass(frozen=True)
class Observed:
    """One observation and what went into it (for the decision log and the safety layer)."""

    obs: np.ndarray
    """(D,) float32, the policy input."""
    peer_ages_s: dict[int, float]
    """Vehicle seconds since each heard peer's state arrived."""
    fresh_peers: np.ndarray
    """(K, 3) positions of the peers younger than the timeout, extrapolated to now with their
    velocity, u (for the separation rule; the observation itself holds what they reported)."""
    fresh_peer_vel: np.ndarray
    """(K, 3) their velocities, u/s."""
    fresh_peer_ids: np.ndarray
    """(K,) their vehicle ids."""
    rays_from: str
    """"sensor" or "map"."""
    cargo: int


@dataclass(frozen=True)
class FreshPeers:
    """The peers whose state is younger than the timeout, for the observation and the safety layer."""

    pos: np.ndarray
    """(K, 3) positions extrapolated to now with their velocity, u."""
    vel: np.ndarray
    """(K, 3) velocities, u/s."""
    ids: np.ndarray
    """(K,) vehicle ids."""
    ages_s: dict[int, float]
    """Vehicle seconds since each heard peer's state arrived (fresh or not)."""


class Observer:
    """Builds this vehicle's observation; holds the fixed parts (world config, own slot)."""

    def __init__(
        self,
        world: WorldConfig,
        n_agents: int,
        vehicle_id: int,
        peer_timeout_s: float,
        stale_wall_s: float = float("inf"),
    ) -> None:
        self.world, self.n, self.me = world, n_agents, vehicle_id
        self.peer_timeout_s, self.stale_wall_s = peer_timeout_s, stale_wall_s

    def fresh_peers(
        self, peers: dict[int, Heard], wall_now: float, vehicle_s_per_wall_s: float
    ) -> FreshPeers:
        """The peers younger than ``peer_timeout_s`` vehicle seconds (and ``stale_wall_s`` wall seconds)."""
        ages: dict[int, float] = {}
        rows = []
        for vid, heard in sorted(peers.items()):
            wall_age = max(wall_now - heard.wall, 0.0)
            ages[vid] = age = wall_age * vehicle_s_per_wall_s
            if (
                0 <= vid < self.n
                and vid != self.me
                and age <= self.peer_timeout_s
                and wall_age <= self.stale_wall_s
            ):
                s = heard.value
                rows.append(
                    (*np.add(s.pos_enu_u, np.multiply(s.vel_enu_u_per_s, age)), *s.vel_enu_u_per_s, vid)
                )
        arr = np.array(rows, np.float64).reshape(-1, 7)
        return FreshPeers(arr[:, :3], arr[:, 3:6], arr[:, 6].astype(np.int64), ages)

    def observe(
        self,
        pos: np.ndarray,
        vel: np.ndarray,
        snap: WorldSnapshot,
        peers: dict[int, Heard],
        wall_now: float,
        vehicle_s_per_wall_s: float,
        sensor_rays: np.ndarray | None,
    ) -> Observed:
        """Args: own ``pos`` (3,) u and ``vel`` (3,) u/s (ENU); the latest world snapshot; the peers'
        latest states with arrival times; the wall clock now and the vehicle clock's rate (to turn
        arrival ages into vehicle seconds); rays from DISTANCE_SENSOR or None for the map."""
        n, me = self.n, self.me
        all_pos = np.zeros((n, 3), np.float32)
        all_vel = np.zeros((n, 3), np.float32)
        cargo = np.zeros(n, np.int64)
        present = np.zeros(n, bool)
        fresh = self.fresh_peers(peers, wall_now, vehicle_s_per_wall_s)
        for vid in fresh.ids:
            s = peers[int(vid)].value
            all_pos[vid], all_vel[vid], cargo[vid], present[vid] = (
                s.pos_enu_u,
                s.vel_enu_u_per_s,
                s.cargo,
                True,
            )
        all_pos[me], all_vel[me], present[me] = pos, vel, True
        own = snap.payloads.get(me)
        cargo[me] = own.cargo if own is not None else 0
        dest = np.zeros((n, 3), np.float32)
        if own is not None and own.dest_enu_u is not None:
            dest[me] = own.dest_enu_u

        buildings = np.array(snap.buildings, np.float64).reshape(-1, 6)
        if sensor_rays is None:
            from uavlds.geometry import cast_rays

            own_rays = cast_rays(all_pos[me][None, :], buildings, self.world.ray_length_u)[0]
            rays_from = "map"
        else:
            own_rays, rays_from = sensor_rays, "sensor"
        ray_frac = np.ones((n, N_RAYS), np.float32)
        ray_frac[me] = own_rays

        big, small = snap.big_box, snap.small_box
        obs = build_observation(
            all_pos,
            all_vel,
            cargo,
            ray_frac,
            np.array(snap.hubs, np.float32),
            np.array(big if big is not None else (0.0, 0.0, 0.0), np.float32),
            np.array(big is not None),
            np.array(small if small is not None else (0.0, 0.0, 0.0), np.float32),
            np.array(small is not None),
            dest,
            self.world.box_visible_range_u,
            peer_present=present,
        )[me]
        return Observed(
            obs,
            fresh.ages_s,
            fresh.pos.astype(np.float32),
            fresh.vel.astype(np.float32),
            fresh.ids,
            rays_from,
            int(cargo[me]),
        )
