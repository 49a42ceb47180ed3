"""The observation builder: one function, used by the kinematic env, the world server and flightlink.

It takes plain arrays (no world object), so that an onboard process can fill them from
telemetry and Zenoh and get exactly the vector the policy was trained on. Every argument is
batched over arbitrary leading dimensions ``...`` (e.g. ``(n_envs,)``, or none at all).
"""

from __future__ import annotations

import math

import numpy as np

from uavlds._jit import compiled
from uavlds.layout import CARGO_NONE, N_RAYS, ObservationLayout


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
    pos = np.asarray(pos)
    n = pos.shape[-2]
    batch = pos.shape[:-2]
    b = int(np.prod(batch, dtype=np.int64))
    size = ObservationLayout(n).size
    if out is None:
        out = np.empty((*batch, n, size), dtype=np.float32)
    if peer_present is None:
        peer_present = np.ones((*batch, n), dtype=bool)

    def flat(x: np.ndarray, shape: tuple[int, ...], dtype: type) -> np.ndarray:
        return np.ascontiguousarray(np.broadcast_to(np.asarray(x, dtype=dtype), (*batch, *shape))).reshape(
            b, *shape
        )

    flat_out = out.reshape(b, n, size)  # a view when out is contiguous, as it is when we allocate
    observation_rows(
        np.arange(b, dtype=np.int64),
        flat(pos, (n, 3), np.float64),
        flat(vel, (n, 3), np.float64),
        flat(cargo, (n,), np.int64),
        flat(ray_frac, (n, N_RAYS), np.float64),
        flat(hubs, (2, 3), np.float64),
        flat(big_box, (3,), np.float64),
        flat(big_box_present, (), np.bool_),
        flat(small_box, (3,), np.float64),
        flat(small_box_present, (), np.bool_),
        flat(dest, (n, 3), np.float64),
        flat(peer_present, (n,), np.bool_),
        float(box_visible_range_u),
        flat_out,
    )
    if not np.shares_memory(flat_out, out):
        out[...] = flat_out.reshape(out.shape)
    return out


def _observation_rows(
    rows,
    pos,
    vel,
    cargo,
    ray_frac,
    hubs,
    big_box,
    big_present,
    small_box,
    small_present,
    dest,
    peer_present,
    box_range,
    out,
):
    """Kernel of :func:`build_observation` on flat batches (B, N, ...); writes the rows listed.

    Plain loops in float64 (numba compiles them; see ``uavlds._jit``). The world's step uses
    it directly on its state arrays, which have exactly these dtypes.
    """
    n = pos.shape[1]
    peers0 = 36  # 27 ray + 9 INS
    hub0 = peers0 + 7 * (n - 1)
    for r in range(rows.shape[0]):
        e = rows[r]
        for i in range(n):
            o = out[e, i]
            # Ray-cast: per ray [hit fraction, nothing, building].
            for k in range(9):
                f = ray_frac[e, i, k]
                o[3 * k] = f
                o[3 * k + 1] = 1.0 if f >= 1.0 else 0.0
                o[3 * k + 2] = 0.0 if f >= 1.0 else 1.0
            # INS: own position, velocity, cargo one-hot.
            px, py, pz = pos[e, i, 0], pos[e, i, 1], pos[e, i, 2]
            for k in range(3):
                o[27 + k] = pos[e, i, k]
                o[30 + k] = vel[e, i, k]
                o[33 + k] = 1.0 if cargo[e, i] == k else 0.0
            # RADAR, peers: for each other agent in index order [pos, distance, cargo one-hot].
            slot = peers0
            for j in range(n):
                if j == i:
                    continue
                if peer_present[e, j]:
                    qx, qy, qz = pos[e, j, 0], pos[e, j, 1], pos[e, j, 2]
                    o[slot] = qx
                    o[slot + 1] = qy
                    o[slot + 2] = qz
                    o[slot + 3] = math.sqrt((qx - px) ** 2 + (qy - py) ** 2 + (qz - pz) ** 2)
                    for k in range(3):
                        o[slot + 4 + k] = 1.0 if cargo[e, j] == k else 0.0
                else:
                    for k in range(7):
                        o[slot + k] = 0.0
                slot += 7
            # RADAR, hubs: big hub, small hub positions; distances to each.
            for h in range(2):
                hx, hy, hz = hubs[e, h, 0], hubs[e, h, 1], hubs[e, h, 2]
                o[hub0 + 3 * h] = hx
                o[hub0 + 3 * h + 1] = hy
                o[hub0 + 3 * h + 2] = hz
                o[hub0 + 6 + h] = math.sqrt((hx - px) ** 2 + (hy - py) ** 2 + (hz - pz) ** 2)
            # RADAR, boxes: the waiting big and small box, zeros when absent or out of range.
            for h in range(2):
                if h == 0:
                    bx, by, bz, present = big_box[e, 0], big_box[e, 1], big_box[e, 2], big_present[e]
                else:
                    bx, by, bz, present = small_box[e, 0], small_box[e, 1], small_box[e, 2], small_present[e]
                d = math.sqrt((bx - px) ** 2 + (by - py) ** 2 + (bz - pz) ** 2)
                seen = present and d <= box_range
                o[hub0 + 8 + 3 * h] = bx if seen else 0.0
                o[hub0 + 8 + 3 * h + 1] = by if seen else 0.0
                o[hub0 + 8 + 3 * h + 2] = bz if seen else 0.0
                o[hub0 + 14 + h] = d if seen else 0.0
            # RADAR, destination: pad position and distance while holding, else zeros.
            if cargo[e, i] != CARGO_NONE:
                dx, dy, dz = dest[e, i, 0], dest[e, i, 1], dest[e, i, 2]
                o[hub0 + 16] = dx
                o[hub0 + 17] = dy
                o[hub0 + 18] = dz
                o[hub0 + 19] = math.sqrt((dx - px) ** 2 + (dy - py) ** 2 + (dz - pz) ** 2)
            else:
                for k in range(4):
                    o[hub0 + 16 + k] = 0.0


def observation_rows(*args):
    """The compiled :func:`_observation_rows` (compiled on first call)."""
    return compiled(_observation_rows)(*args)
