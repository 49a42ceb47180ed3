"""The observation builder: one function, used by the kinematic env, the world server and flightlink.

It takes plain arrays (no world object), so that an onboard process can fill them from
telemetry and Zenoh and get exactly the vector the policy was trained on. Every argument is
batched over arbitrary leading dimensions ``...`` (e.g. ``(n_envs,)``, or none at all).
"""

from __future__ import annotations

from functools import cache

import numpy as np

from uavlds.layout import CARGO_BIG, CARGO_SMALL, N_RAYS, ObservationLayout


@cache
def _others(n_agents: int) -> np.ndarray:
    """(N, N-1) int: for each agent, the other agents in index order."""
    idx = np.arange(n_agents)
    return np.stack([np.delete(idx, i) for i in range(n_agents)]).reshape(n_agents, n_agents - 1)


def cargo_one_hot(cargo: np.ndarray) -> np.ndarray:
    """(...,) int cargo codes -> (..., 3) float32 one-hot (none, small, big)."""
    return np.eye(3, dtype=np.float32)[cargo]


def build_observation(
    pos: np.ndarray,
    vel: np.ndarray,
    cargo: np.ndarray,
    ray_frac: np.ndarray,
    hubs: np.ndarray,
    big_box: np.ndarray,
    big_box_present: np.ndarray,
    small_box: np.ndarray,
    small_box_present: np.ndarray,
    dest: np.ndarray,
    box_visible_range_u: float,
    peer_present: np.ndarray | None = None,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """Observation of every agent, in the layout of :class:`ObservationLayout`.

    Args:
        pos: (..., N, 3) positions, world ENU units.
        vel: (..., N, 3) velocities, u/s.
        cargo: (..., N) int cargo codes (0 none, 1 small, 2 big).
        ray_frac: (..., N, 9) hit fraction of each ray (1.0 = nothing within range; <1 = building).
        hubs: (..., 2, 3) big hub position, small hub position.
        big_box, small_box: (..., 3) the waiting box of each kind.
        big_box_present, small_box_present: (...,) bool, whether a box of that kind waits.
        dest: (..., N, 3) destination pad of the box each agent holds (ignored when cargo is 0).
        box_visible_range_u: waiting boxes farther than this read as zeros.
        peer_present: (..., N) bool; an absent agent's slot reads as zeros in the others'
            observations (onboard: a stale peer). None means all present.
        out: optional (..., N, D) float32 buffer to write into.

    Returns:
        (..., N, D) float32 with D = ObservationLayout(N).size (84 for N = 5).
    """
    n = pos.shape[-2]
    layout = ObservationLayout(n)
    batch = pos.shape[:-2]
    if out is None:
        out = np.empty((*batch, n, layout.size), dtype=np.float32)
    s = layout.slices

    # Ray-cast: per ray [hit fraction, nothing, building].
    ray = out[..., s["ray"]].reshape(*batch, n, N_RAYS, 3)
    hit = ray_frac < 1.0
    ray[..., 0] = ray_frac
    ray[..., 1] = ~hit
    ray[..., 2] = hit

    # INS: own position, velocity, cargo.
    onehot = cargo_one_hot(cargo)
    out[..., s["ins_pos"]] = pos
    out[..., s["ins_vel"]] = vel
    out[..., s["ins_cargo"]] = onehot

    # RADAR, peers: for each other agent in index order [pos, distance, cargo one-hot].
    others = _others(n)
    peers = out[..., s["peers"]].reshape(*batch, n, n - 1, 7)
    peer_pos = pos[..., others, :]  # (..., N, N-1, 3)
    peers[..., 0:3] = peer_pos
    peers[..., 3] = np.linalg.norm(peer_pos - pos[..., :, None, :], axis=-1)
    peers[..., 4:7] = onehot[..., others, :]
    if peer_present is not None:
        peers *= peer_present[..., others, None]

    # RADAR, hubs: big hub, small hub positions; distances to each.
    hub_rel = hubs[..., None, :, :] - pos[..., :, None, :]  # (..., N, 2, 3)
    out[..., s["hub_pos"]] = np.broadcast_to(hubs.reshape(*batch, 1, 6), (*batch, n, 6))
    out[..., s["hub_dist"]] = np.linalg.norm(hub_rel, axis=-1)

    # RADAR, boxes: nearest waiting big and small box, zeros when absent or out of range.
    box_pos = out[..., s["box_pos"]].reshape(*batch, n, 2, 3)
    box_dist = out[..., s["box_dist"]]
    for k, (box, present) in enumerate(((big_box, big_box_present), (small_box, small_box_present))):
        d = np.linalg.norm(box[..., None, :] - pos, axis=-1)  # (..., N)
        seen = present[..., None] & (d <= box_visible_range_u)
        box_pos[..., k, :] = box[..., None, :] * seen[..., None]
        box_dist[..., k] = d * seen

    # RADAR, destination: pad position and distance while holding, else zeros.
    holding = (cargo == CARGO_SMALL) | (cargo == CARGO_BIG)
    dest_slot = out[..., s["dest"]]
    dest_slot[..., 0:3] = dest * holding[..., None]
    dest_slot[..., 3] = np.linalg.norm(dest - pos, axis=-1) * holding
    return out
