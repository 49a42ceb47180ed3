"""Plausibility of what the fleet network says, in one place: peer states and world snapshots.

:mod:`uavlds.wire` checks that a payload is well formed (sizes, types, finite numbers in
range); this module checks that it could be true before anything uses it. A peer state must
come from a vehicle of this fleet, lie inside the world box grown by
``safety.world_margin_u`` and move no faster than ``safety.max_peer_speed_u_per_s`` (what an
airframe can do). A world snapshot must keep every point inside the same box, its buildings
well formed, its spawn points inside the world and apart (two UAV radii, the world's own
spawn rule), its ids within the fleet, and move forwards: within one episode the phase goes
staging -> running -> done and the step count never falls. Freshness and replay (the sender's
wall-clock stamp) are checked by the receiver (:class:`flightlink.peers.FleetLink`).

Each check returns why a payload is implausible (one line), or None.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flightlink.config import SafetyConfig
from uavlds.config import WorldConfig
from uavlds.wire import VehicleState, WorldSnapshot

PHASE_ORDER = {"staging": 0, "running": 1, "done": 2}


@dataclass(frozen=True)
class Bounds:
    """What a plausible payload of this fleet stays within."""

    lo: np.ndarray
    """(3,) the world box grown by the margin, ENU u (low corner)."""
    hi: np.ndarray
    world_lo: np.ndarray
    """(3,) the world box itself (spawn points lie in it)."""
    world_hi: np.ndarray
    max_speed_u_per_s: float
    n_vehicles: int
    min_spawn_gap_u: float

    @classmethod
    def of(cls, world: WorldConfig, safety: SafetyConfig, n_vehicles: int) -> Bounds:
        h, m = world.half_extent_u, safety.world_margin_u
        world_lo, world_hi = np.array((-h, -h, 0.0)), np.array((h, h, world.ceiling_u))
        return cls(
            world_lo - m,
            world_hi + m,
            world_lo,
            world_hi,
            safety.max_peer_speed_u_per_s,
            n_vehicles,
            2.0 * world.uav_radius_u - 1e-6,
        )

    def inside(self, points: np.ndarray) -> bool:
        p = np.asarray(points, np.float64).reshape(-1, 3)
        return bool(np.all((p >= self.lo) & (p <= self.hi)))


def state_problem(state: VehicleState, bounds: Bounds) -> str | None:
    """Why a peer's state cannot be true, or None."""
    if state.vehicle_id >= bounds.n_vehicles:
        return f"vehicle id {state.vehicle_id} is not in this fleet of {bounds.n_vehicles}"
    if not bounds.inside(np.array(state.pos_enu_u)):
        return f"position {np.round(state.pos_enu_u, 1).tolist()} u outside the world box and its margin"
    speed = float(np.linalg.norm(state.vel_enu_u_per_s))
    if speed > bounds.max_speed_u_per_s:
        return f"speed {speed:.3g} u/s above {bounds.max_speed_u_per_s:g} u/s"
    return None


def world_problem(snap: WorldSnapshot, prev: WorldSnapshot | None, bounds: Bounds) -> str | None:
    """Why a world snapshot cannot be true (``prev``: the last one accepted, if still fresh), or None."""
    points = [*snap.hubs, *(p for p in (snap.big_box, snap.small_box) if p is not None)]
    points += [p.dest_enu_u for p in snap.payloads.values() if p.dest_enu_u is not None]
    if not bounds.inside(np.array(points, np.float64)):
        return "a hub, box or pad outside the world box and its margin"
    b = np.array(snap.buildings, np.float64).reshape(-1, 6)
    if len(b) and (
        not bounds.inside(b[:, :3]) or not bounds.inside(b[:, 3:]) or np.any(b[:, :3] >= b[:, 3:])
    ):
        return "a building outside the world or with its corners swapped"
    ids = set(snap.payloads) | set(snap.spawn)
    if ids and max(ids) >= bounds.n_vehicles:
        return f"vehicle id {max(ids)} is not in this fleet of {bounds.n_vehicles}"
    if snap.spawn:
        spawn = np.array(list(snap.spawn.values()), np.float64)
        if np.any(spawn < bounds.world_lo) or np.any(spawn > bounds.world_hi):
            return "a spawn point outside the world"
        gaps = np.linalg.norm(spawn[:, None] - spawn[None], axis=2) + np.eye(len(spawn)) * 1e9
        if gaps.min() < bounds.min_spawn_gap_u:
            return f"spawn points {gaps.min():.3g} u apart (UAVs would touch)"
    if prev is not None:
        if snap.episode < prev.episode:
            return f"episode {snap.episode} after episode {prev.episode}"
        if snap.episode == prev.episode:
            if PHASE_ORDER[snap.phase] < PHASE_ORDER[prev.phase]:
                return f"phase {snap.phase} after {prev.phase} within episode {snap.episode}"
            if snap.step < prev.step or snap.time_s < prev.time_s:
                return f"step {snap.step} at {snap.time_s:g} s after step {prev.step} at {prev.time_s:g} s"
    return None
