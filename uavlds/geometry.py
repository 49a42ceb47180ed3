"""Map geometry: buildings as axis-aligned boxes, point-box distance and the ray-cast sensor.

A building is a box ``(x_min, y_min, z_min, x_max, y_max, z_max)`` in world units (ENU).
:func:`cast_rays` is the ray-cast sensor of the observation: the kinematic env, the world
server (DISTANCE_SENSOR of simulated vehicles) and flightlink (rays from the known map) all
call it. Numpy-only at import; the kernel is compiled with numba on first use
(``uavlds._jit``).
"""

from __future__ import annotations

import numpy as np

from uavlds._jit import compiled
from uavlds.layout import N_RAYS, RAY_DIRECTIONS

RAY_DIRECTIONS_F64 = RAY_DIRECTIONS.astype(np.float64)
"""(9, 3) float64 unit directions of the rays (the layout's, in float64 for the kernels)."""


def cast_rays(pos: np.ndarray, buildings: np.ndarray, ray_length_u: float) -> np.ndarray:
    """Hit fraction of each ray of every UAV against the buildings.

    Args:
        pos: (..., N, 3) UAV positions (ENU, u), or (3,) for one UAV (then the result is (9,)).
        buildings: (..., M, 6) boxes of each world (leading dims as ``pos`` without N).
        ray_length_u: ray length.

    Returns:
        (..., N, 9) float64 in [0, 1]: distance to the first building along each ray of
        :data:`uavlds.layout.RAY_DIRECTIONS` over ``ray_length_u``; 1.0 where nothing is hit,
        0.0 inside a building.
    """
    pos = np.asarray(pos, dtype=np.float64)
    if pos.ndim == 1:  # one UAV
        return cast_rays(pos[None], buildings, ray_length_u)[0]
    batch, n = pos.shape[:-2], pos.shape[-2]
    b = int(np.prod(batch, dtype=np.int64))
    buildings = np.asarray(buildings, dtype=np.float64)
    if buildings.ndim == 1:  # e.g. an empty building list
        buildings = buildings.reshape(-1, 6)
    m = buildings.shape[-2]
    out = np.empty((b, n, N_RAYS), dtype=np.float64)
    ray_rows(
        np.arange(b, dtype=np.int64),
        np.ascontiguousarray(pos.reshape(b, n, 3)),
        np.ascontiguousarray(np.broadcast_to(buildings, (*batch, m, 6)).reshape(b, m, 6)),
        RAY_DIRECTIONS_F64,
        float(ray_length_u),
        out,
    )
    return out.reshape(*batch, n, N_RAYS)


def _ray_rows(rows, pos, buildings, dirs, length, out):
    """Kernel of :func:`cast_rays` on flat batches: pos (B, N, 3), buildings (B, M, 6), out (B, N, R).

    Slab test per ray and box; a box farther than the ray length from the UAV is skipped
    first, so the cost is N * R per world plus N * M cheap rejections.
    """
    n, m, nr = pos.shape[1], buildings.shape[1], dirs.shape[0]
    for r in range(rows.shape[0]):
        e = rows[r]
        for i in range(n):
            for k in range(nr):
                out[e, i, k] = 1.0
            px, py, pz = pos[e, i, 0], pos[e, i, 1], pos[e, i, 2]
            for j in range(m):
                bb = buildings[e, j]
                dx = max(bb[0] - px, 0.0, px - bb[3])
                dy = max(bb[1] - py, 0.0, py - bb[4])
                dz = max(bb[2] - pz, 0.0, pz - bb[5])
                if dx * dx + dy * dy + dz * dz > length * length:
                    continue
                for k in range(nr):
                    t0, t1 = 0.0, length
                    for a in range(3):
                        p = pos[e, i, a]
                        d = dirs[k, a]
                        lo, hi = bb[a], bb[a + 3]
                        if abs(d) < 1e-12:
                            if p < lo or p > hi:
                                t0, t1 = 1.0, 0.0
                                break
                        else:
                            ta, tb = (lo - p) / d, (hi - p) / d
                            if ta > tb:
                                ta, tb = tb, ta
                            t0 = max(t0, ta)
                            t1 = min(t1, tb)
                            if t0 > t1:
                                break
                    if t0 <= t1:
                        out[e, i, k] = min(out[e, i, k], t0 / length)


def ray_rows(*args):
    """The compiled :func:`_ray_rows` (compiled on first call)."""
    return compiled(_ray_rows)(*args)


__all__ = ["RAY_DIRECTIONS_F64", "cast_rays", "ray_rows"]
