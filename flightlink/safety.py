"""The safety layer: applied to every move after the policy and before any setpoint.

It does not trust the policy. A move is a commanded velocity ``vel`` (ENU, u/s) held for one
decision period ``horizon_s``, so it aims at ``target = pos + vel * horizon_s``. The rules, in
order, each named in the returned interventions when it changed the move:

``geofence``   the target is clamped into the world box shrunk by a margin (walls, ground, ceiling);
``keepout``    a move that ends inside a building of the known map grown by a margin, deeper
               than the vehicle already is, becomes hover;
``separation`` a move that brings the vehicle closer than the minimum separation to a fresh
               peer at any time within the decision period plus a look-ahead (the reaction
               and braking time; the peer extrapolated with its own velocity) becomes hover;
``speed``      the commanded speed is scaled down to the limit;
``accel``      the change from the previous command is limited (slew rate).

Policy failures (an exception, NaN logits, a missed deadline) are turned into hover by the
decision loop before this layer runs, and counted there. Pure functions on numpy arrays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flightlink.config import SafetyConfig


@dataclass(frozen=True)
class Fence:
    """Axis-aligned box the vehicle must stay in: ``lo``, ``hi`` (3,) ENU world units."""

    lo: np.ndarray
    hi: np.ndarray

    @classmethod
    def from_world(cls, half_extent_u: float, ceiling_u: float, margin_u: float) -> Fence:
        """The map box ``[-half, half]^2 x [0, ceiling]`` shrunk by ``margin_u`` on every side."""
        lo = np.array((-half_extent_u + margin_u, -half_extent_u + margin_u, margin_u), dtype=np.float64)
        hi = np.array((half_extent_u - margin_u, half_extent_u - margin_u, ceiling_u - margin_u))
        if np.any(lo >= hi):
            raise ValueError(f"safety margin {margin_u} u leaves no room inside the world box")
        return cls(lo, hi)


@dataclass(frozen=True)
class Checked:
    """A move after the safety layer: the velocity to command and the rules that changed it."""

    vel: np.ndarray
    """(3,) ENU u/s."""
    interventions: tuple[str, ...]


def penetration(p: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """How deep point ``p`` (3,) is inside each box ``(M, 6)`` (min, max corners): (M,), <= 0 outside."""
    if len(boxes) == 0:
        return np.zeros(0)
    return np.minimum(p - boxes[:, :3], boxes[:, 3:] - p).min(axis=1)


def closest_approach(rel_pos: np.ndarray, rel_vel: np.ndarray, duration_s: float) -> np.ndarray:
    """Smallest distance over ``[0, duration_s]`` of ``rel_pos + rel_vel * t``: (K, 3), (K, 3) -> (K,)."""
    speed2 = np.einsum("ij,ij->i", rel_vel, rel_vel)
    t = np.where(speed2 > 0, -np.einsum("ij,ij->i", rel_pos, rel_vel) / np.maximum(speed2, 1e-12), 0.0)
    t = np.clip(t, 0.0, duration_s)
    return np.linalg.norm(rel_pos + rel_vel * t[:, None], axis=1)


def check_move(
    pos: np.ndarray,
    vel: np.ndarray,
    prev_vel: np.ndarray,
    elapsed_s: float,
    horizon_s: float,
    fence: Fence,
    buildings: np.ndarray,
    peers: np.ndarray,
    cfg: SafetyConfig,
    peer_vel: np.ndarray | None = None,
) -> Checked:
    """Apply the rules to one move.

    Args:
        pos: (3,) own position, ENU u.
        vel: (3,) the policy's commanded velocity, u/s (zeros for hover).
        prev_vel: (3,) the velocity commanded at the previous decision, u/s.
        elapsed_s: vehicle seconds since that previous decision (for the slew limit).
        horizon_s: how long the move is held (the decision period), s.
        fence: the geofence.
        buildings: (M, 6) building boxes of the known map, u (the margin is added here).
        peers: (K, 3) positions of the *fresh* peers only, now (extrapolated from their last state), u.
        cfg: limits and margins.
        peer_vel: (K, 3) their velocities, u/s (None: assume they hold still).
    """
    pos = np.asarray(pos, dtype=np.float64)
    vel = np.asarray(vel, dtype=np.float64).copy()
    hit: list[str] = []
    if not np.all(np.isfinite(vel)):  # internal callers hover on NaN already; stay safe anyway
        vel[:] = 0.0
        hit.append("nan")

    target = pos + vel * horizon_s
    clamped = np.clip(target, fence.lo, fence.hi)
    if np.any(clamped != target):
        hit.append("geofence")
        target = clamped
        vel = (target - pos) / horizon_s

    if len(buildings):
        grown = (
            np.asarray(buildings, dtype=np.float64) + np.array([-1, -1, -1, 1, 1, 1]) * cfg.keepout_margin_u
        )
        deeper = penetration(target, grown) > np.maximum(penetration(pos, grown), 0.0)
        if np.any(deeper):
            hit.append("keepout")
            vel[:] = 0.0
            target = pos

    if len(peers) and np.any(vel != 0.0):
        peers = np.asarray(peers, dtype=np.float64)
        pv = np.zeros_like(peers) if peer_vel is None else np.asarray(peer_vel, np.float64)
        d_now = np.linalg.norm(pos - peers, axis=1)
        d_min = closest_approach(pos - peers, vel - pv, horizon_s + cfg.separation_lookahead_s)
        if np.any((d_min < cfg.min_separation_u) & (d_min < d_now - 1e-9)):
            hit.append("separation")
            vel[:] = 0.0

    speed = float(np.linalg.norm(vel))
    if speed > cfg.max_speed_u_per_s:
        hit.append("speed")
        vel *= cfg.max_speed_u_per_s / speed

    dv = vel - prev_vel
    max_dv = cfg.max_accel_u_per_s2 * max(elapsed_s, 0.0)
    dv_norm = float(np.linalg.norm(dv))
    if dv_norm > max_dv + 1e-9:
        hit.append("accel")
        vel = prev_vel + dv * (max_dv / dv_norm)

    return Checked(vel.astype(np.float32), tuple(hit))
