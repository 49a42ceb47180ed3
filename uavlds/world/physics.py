"""Numba kernels of where things are and how the UAVs move: the episode's draw (buildings,
hubs, pads, spawns), the kinematics with blocked moves, and contacts on given positions.

Every random draw of an episode is made here at reset, from the world's own splitmix64 stream;
a step draws nothing. The kernels call only functions of this file (numba's cache watches a
function's own file, so a helper in another file could leave a stale cache).
"""

from __future__ import annotations

import numba
import numpy as np

from uavlds.layout import CARGO_NONE
from uavlds.world.state import HIT_BOUNDARY, HIT_BUILDING, HIT_NONE, HIT_UAV

_njit = numba.njit(cache=True, nogil=True)

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31, _S11 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(11)


@_njit
def _uniform(rng, e):
    """Next float64 in [0, 1) of world e's splitmix64 stream."""
    rng[e] += _GOLDEN
    z = rng[e]
    z = (z ^ (z >> _S30)) * _MIX1
    z = (z ^ (z >> _S27)) * _MIX2
    z = z ^ (z >> _S31)
    return float(z >> _S11) * (1.0 / 9007199254740992.0)


@_njit
def _randint(rng, e, n):
    return min(int(_uniform(rng, e) * n), n - 1)


@_njit
def _static_hit(x, y, z, buildings, p):
    """Contact code of a UAV sphere at (x, y, z) with the boundary or a building of one world."""
    r = p.radius
    lim = p.half_extent - r
    if z < r or z > p.ceiling - r or x < -lim or x > lim or y < -lim or y > lim:
        return HIT_BOUNDARY
    for j in range(buildings.shape[0]):
        bb = buildings[j]
        dx = max(bb[0] - x, 0.0, x - bb[3])
        dy = max(bb[1] - y, 0.0, y - bb[4])
        dz = max(bb[2] - z, 0.0, z - bb[5])
        if dx * dx + dy * dy + dz * dz < r * r:
            return HIT_BUILDING
    return HIT_NONE


@_njit
def _cell_centre(c, map_size):
    half = map_size // 2
    return float(c % map_size - half), float(c // map_size - half)


@_njit
def _layout_kernel(
    rows, rng, params, buildings, hubs, small_dest, big_dest, pos, vel, cargo, held, partner, dest, spawn
):
    """The draw of a new episode in worlds ``rows``: buildings, hubs, every box's pad, the spawns
    (the UAVs start there, free and at rest)."""
    p = params[0]
    n_cells = p.map_size * p.map_size
    m, n = buildings.shape[1], pos.shape[1]
    cells = np.empty(n_cells, np.int64)
    for r in range(rows.shape[0]):
        e = rows[r]
        for c in range(n_cells):
            cells[c] = c
        if p.reference:
            # The two hubs on independent random cells (they may coincide), then the buildings
            # on distinct cells without a hub: cells[:taken] are the hubs' cells.
            taken = 0
            for h in range(2):
                c = _randint(rng, e, n_cells)
                k = taken
                while k < n_cells and cells[k] != c:
                    k += 1
                if k < n_cells:
                    cells[taken], cells[k] = cells[k], cells[taken]
                    taken += 1
                cx, cy = _cell_centre(c, p.map_size)
                hubs[e, h, 0], hubs[e, h, 1], hubs[e, h, 2] = cx, cy, 0.0
            first = taken
        else:
            first = 0
        # Buildings (and, uavlds-v1, the two hubs after them) on distinct cells (partial Fisher-Yates).
        hub_cells = 0 if p.reference else 2
        for j in range(first, first + m + hub_cells):
            k = j + _randint(rng, e, n_cells - j)
            cells[j], cells[k] = cells[k], cells[j]
        for j in range(m):
            cx, cy = _cell_centre(cells[first + j], p.map_size)
            top = p.height_min + _uniform(rng, e) * (p.height_max - p.height_min)
            buildings[e, j, 0], buildings[e, j, 1], buildings[e, j, 2] = cx - 0.5, cy - 0.5, 0.0
            buildings[e, j, 3], buildings[e, j, 4], buildings[e, j, 5] = cx + 0.5, cy + 0.5, top
        for h in range(hub_cells):
            cx, cy = _cell_centre(cells[m + h], p.map_size)
            hubs[e, h, 0], hubs[e, h, 1], hubs[e, h, 2] = cx, cy, 0.0
        # Every box's pad: a random cell without a building or a hub.
        used = first + m + hub_cells
        for dests in (small_dest, big_dest):
            for k in range(dests.shape[1]):
                cx, cy = _cell_centre(cells[used + _randint(rng, e, n_cells - used)], p.map_size)
                dests[e, k, 0], dests[e, k, 1], dests[e, k, 2] = cx, cy, 0.0
        # Spawn: uniform box, redrawn (a bounded number of times) until clear of peers and buildings.
        for i in range(n):
            for _attempt in range(1000):
                x = (2.0 * _uniform(rng, e) - 1.0) * p.spawn_xy
                y = (2.0 * _uniform(rng, e) - 1.0) * p.spawn_xy
                z = p.spawn_z_min + _uniform(rng, e) * (p.spawn_z_max - p.spawn_z_min)
                clear = _static_hit(x, y, z, buildings[e], p) == HIT_NONE
                for j in range(i):
                    dd = (x - spawn[e, j, 0]) ** 2 + (y - spawn[e, j, 1]) ** 2 + (z - spawn[e, j, 2]) ** 2
                    if dd < 4.0 * p.radius * p.radius:
                        clear = False
                if clear:
                    break
            spawn[e, i, 0], spawn[e, i, 1], spawn[e, i, 2] = x, y, z
            for k in range(3):
                pos[e, i, k] = spawn[e, i, k]
                vel[e, i, k] = 0.0
                dest[e, i, k] = 0.0
            cargo[e, i] = CARGO_NONE
            held[e, i] = -1
            partner[e, i] = -1


@_njit
def _kinematics_kernel(rows, actions, directions, params, buildings, pos, vel, cargo, prev_pos, hit):
    """Lagged velocity, integration, blocked moves: pos (E, N, 3) moves (the old one kept in
    prev_pos), vel updates, hit (E, N) gets each UAV's contact code (``reference``: a UAV that
    a peer ran into gets HIT_UAV too, though it did not move)."""
    p = params[0]
    n = pos.shape[1]
    for r in range(rows.shape[0]):
        e = rows[r]
        prev_pos[e] = pos[e]
        for i in range(n):
            a = actions[e, i]
            for k in range(3):
                vel[e, i, k] += p.lag_alpha * (p.speed * directions[a, k] - vel[e, i, k])
                pos[e, i, k] = prev_pos[e, i, k] + vel[e, i, k] * p.dt
            if cargo[e, i] != CARGO_NONE and pos[e, i, 2] < p.min_hold_alt:
                pos[e, i, 2] = p.min_hold_alt
                vel[e, i, 2] = (pos[e, i, 2] - prev_pos[e, i, 2]) / p.dt
            code = _static_hit(pos[e, i, 0], pos[e, i, 1], pos[e, i, 2], buildings[e], p)
            hit[e, i] = code
            if code != HIT_NONE:
                for k in range(3):
                    pos[e, i, k] = prev_pos[e, i, k]
                    vel[e, i, k] = 0.0
        # UAV-UAV: revert moves that end in contact until none is left (each pass reverts >= 1).
        limit = 4.0 * p.radius * p.radius
        changed = True
        while changed:
            changed = False
            for i in range(n):
                for j in range(i + 1, n):
                    dd = 0.0
                    for k in range(3):
                        dd += (pos[e, i, k] - pos[e, j, k]) ** 2
                    if dd >= limit:
                        continue
                    for q in (i, j):
                        moved = False
                        for k in range(3):
                            if pos[e, q, k] != prev_pos[e, q, k]:
                                moved = True
                        if moved:
                            for k in range(3):
                                pos[e, q, k] = prev_pos[e, q, k]
                                vel[e, q, k] = 0.0
                            hit[e, q] = HIT_UAV
                            changed = True
                        elif p.reference and hit[e, q] == HIT_NONE:
                            hit[e, q] = HIT_UAV  # the contact is on both bodies


@_njit
def _contact_kernel(rows, params, buildings, prev_pos, new_pos, hit):
    """Collisions on given positions: a contact at new_pos that was not there at prev_pos."""
    p = params[0]
    n = new_pos.shape[1]
    limit = 4.0 * p.radius * p.radius
    for r in range(rows.shape[0]):
        e = rows[r]
        for i in range(n):
            now = _static_hit(new_pos[e, i, 0], new_pos[e, i, 1], new_pos[e, i, 2], buildings[e], p)
            before = _static_hit(prev_pos[e, i, 0], prev_pos[e, i, 1], prev_pos[e, i, 2], buildings[e], p)
            hit[e, i] = now if now != before else HIT_NONE
            if hit[e, i] == HIT_NONE:
                for j in range(n):
                    if j == i:
                        continue
                    d_now = 0.0
                    d_before = 0.0
                    for k in range(3):
                        d_now += (new_pos[e, i, k] - new_pos[e, j, k]) ** 2
                        d_before += (prev_pos[e, i, k] - prev_pos[e, j, k]) ** 2
                    if d_now < limit and d_before >= limit:
                        hit[e, i] = HIT_UAV
