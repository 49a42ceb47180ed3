"""The UAV-LDS world, batched over many independent worlds (docs/environment.md).

State lives in flat numpy arrays shaped ``(n_envs, ...)`` (see :class:`World`); numba kernels
loop over the worlds, so a step costs the same per world at 1 and at 16,384 worlds, with no
Python loop over worlds or agents. A step has two halves that can run apart:

* **kinematics** (:meth:`World.step`): commanded velocity ``speed * direction``, first-order
  lag, integration over ``dt``; a move into a building, a peer, the ground, a wall or the
  ceiling does not happen (and counts as a collision); a holding UAV stays above
  ``min_hold_alt_u``;
* **rules** (:meth:`World.step_positions` runs them alone, on positions from elsewhere, e.g.
  a flight simulator): travel reward, collisions, delivery, pair drop, single release,
  attach and lift, new boxes, episode end.

Every random draw of an episode (buildings, hubs, destination pads of every box, spawn
positions) is made at reset from the world's own splitmix64 stream, seeded from
``numpy.random.SeedSequence(seed)``; a step draws nothing. Same seed, same trajectory, bit
for bit.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numba
import numpy as np

from uavlds._jit import compiled
from uavlds.config import WorldConfig
from uavlds.geometry import RAY_DIRECTIONS_F64, _ray_rows
from uavlds.layout import ACTION_DIRECTIONS, CARGO_BIG, CARGO_NONE, CARGO_SMALL, N_ACTIONS, N_RAYS
from uavlds.observation import _observation_rows
from uavlds.wire import Payload, WorldSnapshot

log = logging.getLogger(__name__)

_njit = numba.njit(cache=True, nogil=True)
_ray_kernel = compiled(_ray_rows)
_obs_kernel = compiled(_observation_rows)

REWARD_TERMS = (
    "travel",
    "small_pickup",
    "small_deliver",
    "big_attach",
    "big_deliver",
    "pair_drop",
    "single_release",
    "collision",
)
"""Names of the reward terms, in the order of ``StepResult.terms[..., k]``; they sum to the reward."""
(
    T_TRAVEL,
    T_SMALL_PICKUP,
    T_SMALL_DELIVER,
    T_BIG_ATTACH,
    T_BIG_DELIVER,
    T_PAIR_DROP,
    T_SINGLE_RELEASE,
    T_COLLISION,
) = range(8)

EVENTS = (
    "small_pickup",
    "small_delivered",
    "big_first_attach",
    "big_lift",
    "big_delivered",
    "pair_drop",
    "single_release",
    "building_collision",
    "boundary_collision",
    "uav_collision",
)
"""Names of the per-step event counts, in the order of ``StepResult.events[..., k]``.

Collisions count UAVs (two UAVs flying into each other are two UAV collisions); a boundary
collision is one with the ground, a wall or the ceiling."""
(
    E_SMALL_PICKUP,
    E_SMALL_DELIVERED,
    E_BIG_FIRST_ATTACH,
    E_BIG_LIFT,
    E_BIG_DELIVERED,
    E_PAIR_DROP,
    E_SINGLE_RELEASE,
    E_BUILDING_COLLISION,
    E_BOUNDARY_COLLISION,
    E_UAV_COLLISION,
) = range(10)

HIT_NONE, HIT_BUILDING, HIT_BOUNDARY, HIT_UAV = 0, 1, 2, 3
"""Contact codes of a UAV's move."""

BOX_SUPPLY, BOX_WAITING, BOX_HELD, BOX_DELIVERED = 0, 1, 2, 3
"""Status of each box of an episode."""


class Params(NamedTuple):
    """The config's numbers as the kernels take them (float64 / int)."""

    map_size: int
    half_extent: float
    ceiling: float
    height_min: float
    height_max: float
    box_height: float
    episode_steps: int
    dt: float
    speed: float
    lag_alpha: float
    radius: float
    attach_radius: float
    tether: float
    min_hold_alt: float
    deliver_radius: float
    deliver_height: float
    pair_max_sep: float
    single_release_dist: float
    spawn_xy: float
    spawn_z_min: float
    spawn_z_max: float
    r_small_pickup: float
    r_small_deliver: float
    r_big_first: float
    r_big_second_first: float
    r_big_second_second: float
    r_big_deliver: float
    r_pair_drop: float
    r_single_release: float
    r_travel_scale: float
    r_collision: float
    r_travel_to_box: int = 0
    """1: a free UAV's travel target is the nearer waiting box (``travel_target: box``).
    Fields added later go last, with a default, so worlds pickled before still load."""

    def record(self) -> np.ndarray:
        """The same numbers as a 1-element structured array: what the kernels take (numba
        dispatches an array in well under a microsecond, a 31-field tuple in several)."""
        dtype = np.dtype(
            [(name, np.int64 if isinstance(v, int) else np.float64) for name, v in self._asdict().items()]
        )
        return np.array([tuple(self)], dtype=dtype)

    @classmethod
    def from_config(cls, c: WorldConfig) -> Params:
        r = c.rewards
        return cls(
            c.map_size,
            c.half_extent_u,
            c.ceiling_u,
            c.building_height_min_u,
            c.building_height_max_u,
            c.box_spawn_height_u,
            c.episode_steps,
            c.dt_s,
            c.speed_u_per_s,
            1.0 - math.exp(-c.dt_s / c.lag_tau_s),
            c.uav_radius_u,
            c.attach_radius_u,
            c.tether_u,
            c.min_hold_alt_u,
            c.deliver_radius_u,
            c.deliver_height_u,
            c.pair_max_sep_u,
            c.single_release_dist_u,
            c.spawn_xy_u,
            c.spawn_z_min_u,
            c.spawn_z_max_u,
            r.small_pickup,
            r.small_deliver,
            r.big_first_attach,
            r.big_second_attach_first,
            r.big_second_attach_second,
            r.big_deliver,
            r.pair_drop,
            r.single_release,
            r.travel_scale,
            r.collision,
            int(r.travel_target == "box"),
        )


class WorldState:
    """Arrays of a batch of worlds; E worlds, N UAVs, M buildings, S small and B big boxes.

    Per world: ``rng`` (E,) uint64 stream state; ``steps`` (E,) steps into the episode;
    ``buildings`` (E, M, 6); ``hubs`` (E, 2, 3) big hub then small hub (ground level);
    ``small_dest`` (E, S, 3) and ``big_dest`` (E, B, 3) pad of every box; ``small_status``,
    ``big_status`` (E, S|B) one of ``BOX_*``; ``small_wait``, ``big_wait`` (E,) index of the
    waiting box or -1; ``small_next``, ``big_next`` (E,) boxes taken from the supply so far;
    ``big_first`` (E,) UAV attached alone to the waiting big box or -1; ``small_box``,
    ``big_box`` (E, 3) waiting box positions and ``small_present``, ``big_present`` (E,);
    ``delivered`` (E, 2) small and big boxes delivered this episode.

    Per UAV: ``pos``, ``vel`` (E, N, 3); ``cargo`` (E, N) ``CARGO_*`` (big from the first
    attach on); ``held`` (E, N) index of the held box or -1; ``partner`` (E, N) the other UAV
    of a lifted big box or -1; ``dest`` (E, N, 3) pad of the held box; ``spawn`` (E, N, 3).
    """

    def __init__(self, cfg: WorldConfig, n_envs: int) -> None:
        e, n, m, s, b = n_envs, cfg.n_uavs, cfg.n_buildings, cfg.max_small, cfg.max_big
        f64, i64 = np.float64, np.int64
        self.rng = np.zeros(e, np.uint64)
        self.steps = np.zeros(e, i64)
        self.buildings = np.zeros((e, m, 6), f64)
        self.hubs = np.zeros((e, 2, 3), f64)
        self.small_dest = np.zeros((e, s, 3), f64)
        self.big_dest = np.zeros((e, b, 3), f64)
        self.small_status = np.zeros((e, s), np.int8)
        self.big_status = np.zeros((e, b), np.int8)
        self.small_wait = np.full(e, -1, i64)
        self.big_wait = np.full(e, -1, i64)
        self.small_next = np.zeros(e, i64)
        self.big_next = np.zeros(e, i64)
        self.big_first = np.full(e, -1, i64)
        self.small_box = np.zeros((e, 3), f64)
        self.big_box = np.zeros((e, 3), f64)
        self.small_present = np.zeros(e, np.bool_)
        self.big_present = np.zeros(e, np.bool_)
        self.delivered = np.zeros((e, 2), i64)
        self.pos = np.zeros((e, n, 3), f64)
        self.vel = np.zeros((e, n, 3), f64)
        self.cargo = np.zeros((e, n), i64)
        self.held = np.full((e, n), -1, i64)
        self.partner = np.full((e, n), -1, i64)
        self.dest = np.zeros((e, n, 3), f64)
        self.spawn = np.zeros((e, n, 3), f64)

    def world_arrays(self) -> tuple[np.ndarray, ...]:
        """The arrays the rule kernels take, in their argument order."""
        return (
            self.steps,
            self.buildings,
            self.hubs,
            self.small_dest,
            self.big_dest,
            self.small_status,
            self.big_status,
            self.small_wait,
            self.big_wait,
            self.small_next,
            self.big_next,
            self.big_first,
            self.small_box,
            self.big_box,
            self.small_present,
            self.big_present,
            self.delivered,
            self.pos,
            self.vel,
            self.cargo,
            self.held,
            self.partner,
            self.dest,
        )


@dataclass
class StepResult:
    """What one step of E worlds produced.

    ``rewards`` (E, N) float32, the sum of ``terms`` (E, N, len(REWARD_TERMS)) float32;
    ``events`` (E, len(EVENTS)) int64 counts; ``terminated`` (E,) every box delivered;
    ``truncated`` (E,) step limit reached without that.
    """

    rewards: np.ndarray
    terms: np.ndarray
    events: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray

    def term_dict(self) -> dict[str, np.ndarray]:
        """Reward term name -> (E, N) float32 view."""
        return {name: self.terms[..., k] for k, name in enumerate(REWARD_TERMS)}

    def event_dict(self) -> dict[str, np.ndarray]:
        """Event name -> (E,) int64 view."""
        return {name: self.events[..., k] for k, name in enumerate(EVENTS)}


# ---------------------------------------------------------------------------------------------
# Kernels
# ---------------------------------------------------------------------------------------------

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
def _dist(a, b):
    return math.sqrt((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2 + (a[2] - b[2]) ** 2)


@_njit
def _cell_centre(c, map_size):
    half = map_size // 2
    return float(c % map_size - half), float(c // map_size - half)


@_njit
def _refill(status, nxt):
    """Index of the box that waits next: a returned one first, else the next from the supply."""
    for k in range(status.shape[0]):
        if status[k] == BOX_WAITING:
            return k, nxt
    if nxt < status.shape[0]:
        status[nxt] = BOX_WAITING
        return nxt, nxt + 1
    return -1, nxt


@_njit
def _place_boxes(e, hubs, p, small_wait, big_wait, small_box, big_box, small_present, big_present):
    for k in range(3):
        big_box[e, k] = hubs[e, 0, k]
        small_box[e, k] = hubs[e, 1, k]
    big_box[e, 2] += p.box_height
    small_box[e, 2] += p.box_height
    big_present[e] = big_wait[e] >= 0
    small_present[e] = small_wait[e] >= 0


@_njit
def _reset_kernel(
    rows,
    rng,
    params,
    steps,
    buildings,
    hubs,
    small_dest,
    big_dest,
    small_status,
    big_status,
    small_wait,
    big_wait,
    small_next,
    big_next,
    big_first,
    small_box,
    big_box,
    small_present,
    big_present,
    delivered,
    pos,
    vel,
    cargo,
    held,
    partner,
    dest,
    spawn,
):
    p = params[0]
    n_cells = p.map_size * p.map_size
    m, n = buildings.shape[1], pos.shape[1]
    cells = np.empty(n_cells, np.int64)
    for r in range(rows.shape[0]):
        e = rows[r]
        # Buildings and the two hubs on distinct random cells (partial Fisher-Yates).
        for c in range(n_cells):
            cells[c] = c
        for j in range(m + 2):
            k = j + _randint(rng, e, n_cells - j)
            cells[j], cells[k] = cells[k], cells[j]
        for j in range(m):
            cx, cy = _cell_centre(cells[j], p.map_size)
            top = p.height_min + _uniform(rng, e) * (p.height_max - p.height_min)
            buildings[e, j, 0], buildings[e, j, 1], buildings[e, j, 2] = cx - 0.5, cy - 0.5, 0.0
            buildings[e, j, 3], buildings[e, j, 4], buildings[e, j, 5] = cx + 0.5, cy + 0.5, top
        for h in range(2):
            cx, cy = _cell_centre(cells[m + h], p.map_size)
            hubs[e, h, 0], hubs[e, h, 1], hubs[e, h, 2] = cx, cy, 0.0
        # Every box's pad: a random cell without a building or a hub.
        n_free = n_cells - m - 2
        for dests in (small_dest, big_dest):
            for k in range(dests.shape[1]):
                cx, cy = _cell_centre(cells[m + 2 + _randint(rng, e, n_free)], p.map_size)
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
        small_status[e, :] = BOX_SUPPLY
        big_status[e, :] = BOX_SUPPLY
        small_wait[e], small_next[e] = _refill(small_status[e], 0)
        big_wait[e], big_next[e] = _refill(big_status[e], 0)
        big_first[e] = -1
        _place_boxes(e, hubs, p, small_wait, big_wait, small_box, big_box, small_present, big_present)
        delivered[e, 0] = 0
        delivered[e, 1] = 0
        steps[e] = 0


@_njit
def _kinematics_kernel(rows, actions, directions, params, buildings, pos, vel, cargo, prev_pos, hit):
    """Lagged velocity, integration, blocked moves: pos (E, N, 3) moves (the old one kept in
    prev_pos), vel updates, hit (E, N) gets each UAV's contact code."""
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


@_njit
def _on_pad(x, y, z, pad, p):
    return (x - pad[0]) ** 2 + (y - pad[1]) ** 2 <= p.deliver_radius**2 and z <= p.deliver_height


@_njit
def _free(e, i, cargo, held, partner, dest):
    cargo[e, i] = CARGO_NONE
    held[e, i] = -1
    partner[e, i] = -1
    for k in range(3):
        dest[e, i, k] = 0.0


@_njit
def _rules_kernel(
    rows,
    params,
    prev_pos,
    hit,
    terms,
    events,
    rewards,
    terminated,
    truncated,
    steps,
    buildings,
    hubs,
    small_dest,
    big_dest,
    small_status,
    big_status,
    small_wait,
    big_wait,
    small_next,
    big_next,
    big_first,
    small_box,
    big_box,
    small_present,
    big_present,
    delivered,
    pos,
    vel,
    cargo,
    held,
    partner,
    dest,
):
    """Cargo rules and rewards of one step; ``pos`` already holds the new positions."""
    p = params[0]
    n, nt = pos.shape[1], terms.shape[2]
    for r in range(rows.shape[0]):
        e = rows[r]
        ev = events[e]
        ev[:] = 0
        for i in range(n):
            t = terms[e, i]
            t[:] = 0.0
            # Travel: towards the held box's pad, else the nearer hub or waiting box (targets of
            # the step's start: nothing has been picked up yet this step).
            if cargo[e, i] != CARGO_NONE:
                d0 = _dist(prev_pos[e, i], dest[e, i])
                d1 = _dist(pos[e, i], dest[e, i])
            elif p.r_travel_to_box and (small_present[e] or big_present[e]):
                d0 = d1 = math.inf
                if small_present[e]:
                    d0 = min(d0, _dist(prev_pos[e, i], small_box[e]))
                    d1 = min(d1, _dist(pos[e, i], small_box[e]))
                if big_present[e]:
                    d0 = min(d0, _dist(prev_pos[e, i], big_box[e]))
                    d1 = min(d1, _dist(pos[e, i], big_box[e]))
            else:
                d0 = min(_dist(prev_pos[e, i], hubs[e, 0]), _dist(prev_pos[e, i], hubs[e, 1]))
                d1 = min(_dist(pos[e, i], hubs[e, 0]), _dist(pos[e, i], hubs[e, 1]))
            t[T_TRAVEL] = p.r_travel_scale * (d0 - d1)
            if hit[e, i] != HIT_NONE:
                t[T_COLLISION] = p.r_collision
                ev[E_BUILDING_COLLISION + hit[e, i] - HIT_BUILDING] += 1
        # Lifted big boxes: drop when the pair is too far apart, else deliver on the pad.
        for i in range(n):
            j = partner[e, i]
            if cargo[e, i] != CARGO_BIG or j < i:
                continue
            b = held[e, i]
            if _dist(pos[e, i], pos[e, j]) > p.pair_max_sep:
                terms[e, i, T_PAIR_DROP] += p.r_pair_drop
                terms[e, j, T_PAIR_DROP] += p.r_pair_drop
                ev[E_PAIR_DROP] += 1
                big_status[e, b] = BOX_WAITING
                if big_wait[e] < 0:
                    big_wait[e] = b
            else:
                x = 0.5 * (pos[e, i, 0] + pos[e, j, 0])
                y = 0.5 * (pos[e, i, 1] + pos[e, j, 1])
                z = 0.5 * (pos[e, i, 2] + pos[e, j, 2]) - p.tether
                if not _on_pad(x, y, z, big_dest[e, b], p):
                    continue
                terms[e, i, T_BIG_DELIVER] += p.r_big_deliver
                terms[e, j, T_BIG_DELIVER] += p.r_big_deliver
                ev[E_BIG_DELIVERED] += 1
                big_status[e, b] = BOX_DELIVERED
                delivered[e, 1] += 1
            _free(e, i, cargo, held, partner, dest)
            _free(e, j, cargo, held, partner, dest)
        # Small boxes hang under their holder.
        for i in range(n):
            if cargo[e, i] != CARGO_SMALL:
                continue
            b = held[e, i]
            if _on_pad(pos[e, i, 0], pos[e, i, 1], pos[e, i, 2] - p.tether, small_dest[e, b], p):
                terms[e, i, T_SMALL_DELIVER] += p.r_small_deliver
                ev[E_SMALL_DELIVERED] += 1
                small_status[e, b] = BOX_DELIVERED
                delivered[e, 0] += 1
                _free(e, i, cargo, held, partner, dest)
        # A lone holder of the waiting big box lets go when it strays too far.
        f = big_first[e]
        if f >= 0 and _dist(pos[e, f], big_box[e]) > p.single_release_dist:
            terms[e, f, T_SINGLE_RELEASE] += p.r_single_release
            ev[E_SINGLE_RELEASE] += 1
            big_first[e] = -1
            _free(e, f, cargo, held, partner, dest)
        # Attach: a free UAV within the attach radius of a waiting box (lowest index first).
        s = small_wait[e]
        if s >= 0:
            for i in range(n):
                if cargo[e, i] == CARGO_NONE and _dist(pos[e, i], small_box[e]) <= p.attach_radius:
                    cargo[e, i] = CARGO_SMALL
                    held[e, i] = s
                    dest[e, i, :] = small_dest[e, s]
                    terms[e, i, T_SMALL_PICKUP] += p.r_small_pickup
                    ev[E_SMALL_PICKUP] += 1
                    small_status[e, s] = BOX_HELD
                    small_wait[e] = -1
                    break
        b = big_wait[e]
        if b >= 0:
            for i in range(n):
                if cargo[e, i] != CARGO_NONE or _dist(pos[e, i], big_box[e]) > p.attach_radius:
                    continue
                cargo[e, i] = CARGO_BIG
                held[e, i] = b
                dest[e, i, :] = big_dest[e, b]
                f = big_first[e]
                if f < 0:
                    big_first[e] = i
                    terms[e, i, T_BIG_ATTACH] += p.r_big_first
                    ev[E_BIG_FIRST_ATTACH] += 1
                else:
                    partner[e, i] = f
                    partner[e, f] = i
                    terms[e, f, T_BIG_ATTACH] += p.r_big_second_first
                    terms[e, i, T_BIG_ATTACH] += p.r_big_second_second
                    ev[E_BIG_LIFT] += 1
                    big_status[e, b] = BOX_HELD
                    big_first[e] = -1
                    big_wait[e] = -1
                    break
        # A new box waits where one was taken; episode end.
        if small_wait[e] < 0:
            small_wait[e], small_next[e] = _refill(small_status[e], small_next[e])
        if big_wait[e] < 0:
            big_wait[e], big_next[e] = _refill(big_status[e], big_next[e])
        _place_boxes(e, hubs, p, small_wait, big_wait, small_box, big_box, small_present, big_present)
        for i in range(n):
            total = 0.0
            for k in range(nt):
                total += terms[e, i, k]
            rewards[e, i] = total
        steps[e] += 1
        terminated[e] = delivered[e, 0] == small_status.shape[1] and delivered[e, 1] == big_status.shape[1]
        truncated[e] = steps[e] >= p.episode_steps and not terminated[e]


# ---------------------------------------------------------------------------------------------
# The batched world
# ---------------------------------------------------------------------------------------------


class World:
    """E independent UAV-LDS worlds.

    Args:
        config: the world's numbers.
        n_envs: E, the number of worlds.
        seed: seeds every world's stream through ``numpy.random.SeedSequence(seed)``;
            None draws fresh entropy. :meth:`reset` takes a new seed too.
    """

    def __init__(self, config: WorldConfig | None = None, n_envs: int = 1, seed: int | None = None) -> None:
        self.config = config or WorldConfig()
        if not isinstance(n_envs, int) or n_envs < 1:
            raise ValueError(f"n_envs: must be a positive integer, got {n_envs!r}")
        self.n_envs = n_envs
        self.n_agents = self.config.n_uavs
        self.params = Params.from_config(self.config)
        self._p = self.params.record()
        self.state = WorldState(self.config, n_envs)
        self._all = np.arange(n_envs, dtype=np.int64)
        self._prev_pos = np.zeros_like(self.state.pos)
        self._hit = np.zeros((n_envs, self.n_agents), np.int64)
        self._directions = ACTION_DIRECTIONS.astype(np.float64)
        self._rays = np.ones((n_envs, self.n_agents, N_RAYS), np.float64)
        self._peer_present = np.ones((n_envs, self.n_agents), np.bool_)
        self.seed(seed)
        self.reset()

    def __getstate__(self) -> dict:
        """Pickled (checkpoints hold their worlds) without the kernel parameters, which
        :meth:`__setstate__` derives from the config again: a checkpoint written before a
        parameter was added loads into this version with that parameter's default."""
        state = self.__dict__.copy()
        del state["params"], state["_p"]
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.params = Params.from_config(self.config)
        self._p = self.params.record()

    # -- lifecycle ------------------------------------------------------------------------------

    def seed(self, seed: int | None) -> None:
        """Reseed every world's stream (takes effect at the next reset)."""
        words = np.random.SeedSequence(seed).generate_state(self.n_envs, dtype=np.uint64)
        self.state.rng[:] = words

    def reset(self, mask: np.ndarray | None = None, seed: int | None = None) -> None:
        """Start a new episode in every world, or in those where ``mask`` (E,) bool is set."""
        if seed is not None:
            self.seed(seed)
        rows = self._all if mask is None else np.flatnonzero(mask).astype(np.int64)
        self.reset_rows(rows)

    def reset_rows(self, rows: np.ndarray, seeds: np.ndarray | None = None) -> None:
        """Start a new episode in the worlds ``rows`` (int64 indices).

        With ``seeds`` (one int per row), each of those worlds first gets a fresh stream from
        ``SeedSequence(seed)``: the episode then depends on its seed alone, not on the batch.
        """
        s = self.state
        if seeds is not None:
            for row, seed in zip(rows, seeds, strict=True):
                s.rng[row] = np.random.SeedSequence(int(seed)).generate_state(1, dtype=np.uint64)[0]
        _reset_kernel(rows, s.rng, self._p, *s.world_arrays(), s.spawn)

    # -- the two halves of a step ---------------------------------------------------------------

    def step(self, actions: np.ndarray) -> StepResult:
        """Kinematics then rules for every world; ``actions`` (E, N) int in [0, 7)."""
        actions = np.asarray(actions)
        if actions.shape != (self.n_envs, self.n_agents):
            raise ValueError(f"actions: expected shape {(self.n_envs, self.n_agents)}, got {actions.shape}")
        if actions.dtype != np.int64:
            actions = actions.astype(np.int64)
        if actions.size and (actions.min() < 0 or actions.max() >= N_ACTIONS):
            raise ValueError(
                f"actions: must be integers in [0, {N_ACTIONS}), got {actions.min()}..{actions.max()}"
            )
        s = self.state
        _kinematics_kernel(
            self._all,
            actions,
            self._directions,
            self._p,
            s.buildings,
            s.pos,
            s.vel,
            s.cargo,
            self._prev_pos,
            self._hit,
        )
        return self._rules()

    def step_positions(self, new_pos: np.ndarray, new_vel: np.ndarray | None = None) -> StepResult:
        """Rules alone on positions from elsewhere (a flight simulator); new_pos (E, N, 3) or (N, 3).

        A collision is a contact at ``new_pos`` that was not there before (the move is not
        undone: the vehicles are where they are). ``new_vel`` only feeds the observation.
        """
        new_pos = np.asarray(new_pos, dtype=np.float64).reshape(self.state.pos.shape)
        s = self.state
        self._prev_pos[...] = s.pos
        _contact_kernel(self._all, self._p, s.buildings, self._prev_pos, new_pos, self._hit)
        s.pos[...] = new_pos
        if new_vel is not None:
            s.vel[...] = np.asarray(new_vel, dtype=np.float64).reshape(s.vel.shape)
        return self._rules()

    def _rules(self) -> StepResult:
        e, n = self.n_envs, self.n_agents
        res = StepResult(
            rewards=np.empty((e, n), np.float32),
            terms=np.empty((e, n, len(REWARD_TERMS)), np.float32),
            events=np.empty((e, len(EVENTS)), np.int64),
            terminated=np.empty(e, np.bool_),
            truncated=np.empty(e, np.bool_),
        )
        _rules_kernel(
            self._all,
            self._p,
            self._prev_pos,
            self._hit,
            res.terms,
            res.events,
            res.rewards,
            res.terminated,
            res.truncated,
            *self.state.world_arrays(),
        )
        return res

    # -- sensing --------------------------------------------------------------------------------

    def observe(self, rows: np.ndarray | None = None, out: np.ndarray | None = None) -> np.ndarray:
        """Observations (E, N, D) float32 (rays, then :func:`uavlds.observation.build_observation`'s kernel).

        With ``rows``, only those worlds' rows of ``out`` are written.
        """
        s = self.state
        rows = self._all if rows is None else rows
        if out is None:
            alloc = np.empty if rows is self._all else np.zeros
            out = alloc((self.n_envs, self.n_agents, self.obs_size), np.float32)
        _ray_kernel(rows, s.pos, s.buildings, RAY_DIRECTIONS_F64, self.config.ray_length_u, self._rays)
        _obs_kernel(
            rows,
            s.pos,
            s.vel,
            s.cargo,
            self._rays,
            s.hubs,
            s.big_box,
            s.big_present,
            s.small_box,
            s.small_present,
            s.dest,
            self._peer_present,
            self.config.box_visible_range_u,
            out,
        )
        return out

    @property
    def obs_size(self) -> int:
        return 36 + 7 * (self.n_agents - 1) + 20

    # -- accessors for the world server ---------------------------------------------------------

    @property
    def buildings(self) -> np.ndarray:
        """(E, M, 6) boxes (x_min, y_min, z_min, x_max, y_max, z_max)."""
        return self.state.buildings

    @property
    def hubs(self) -> np.ndarray:
        """(E, 2, 3) big hub, small hub."""
        return self.state.hubs

    def waiting_boxes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(big_box (E, 3), big_present (E,), small_box (E, 3), small_present (E,))."""
        s = self.state
        return s.big_box, s.big_present, s.small_box, s.small_present

    def payloads(self) -> tuple[np.ndarray, np.ndarray]:
        """(cargo (E, N) codes, dest (E, N, 3) pad of the held box, zeros when free)."""
        return self.state.cargo, self.state.dest

    def pads(self) -> tuple[np.ndarray, np.ndarray]:
        """Pads of every box of the episode: (small (E, S, 3), big (E, B, 3))."""
        return self.state.small_dest, self.state.big_dest

    @property
    def spawn(self) -> np.ndarray:
        """(E, N, 3) spawn positions of this episode."""
        return self.state.spawn

    def snapshot(
        self,
        env: int = 0,
        time_s: float = 0.0,
        episode: int = 0,
        phase: str = "running",
        vehicle_ids: Sequence[int] | None = None,
    ) -> WorldSnapshot:
        """World ``env`` as the world server publishes it (:class:`uavlds.wire.WorldSnapshot`).

        ``vehicle_ids[i]`` is the vehicle id of UAV i (default: i).
        """
        s = self.state
        ids = list(range(self.n_agents)) if vehicle_ids is None else list(vehicle_ids)

        def vec(a: np.ndarray) -> tuple[float, float, float]:
            return (float(a[0]), float(a[1]), float(a[2]))

        return WorldSnapshot(
            time_s=float(time_s),
            episode=int(episode),
            step=int(s.steps[env]),
            hubs=(vec(s.hubs[env, 0]), vec(s.hubs[env, 1])),
            big_box=vec(s.big_box[env]) if s.big_present[env] else None,
            small_box=vec(s.small_box[env]) if s.small_present[env] else None,
            buildings=tuple(tuple(float(v) for v in b) for b in s.buildings[env]),
            payloads={
                vid: Payload(int(s.cargo[env, i]), vec(s.dest[env, i]) if s.cargo[env, i] else None)
                for i, vid in enumerate(ids)
            },
            phase=phase,
            spawn={vid: vec(s.spawn[env, i]) for i, vid in enumerate(ids)},
        )

    @property
    def delivered(self) -> np.ndarray:
        """(E, 2) small and big boxes delivered this episode."""
        return self.state.delivered


__all__ = [
    "BOX_DELIVERED",
    "BOX_HELD",
    "BOX_SUPPLY",
    "BOX_WAITING",
    "EVENTS",
    "HIT_BOUNDARY",
    "HIT_BUILDING",
    "HIT_NONE",
    "HIT_UAV",
    "REWARD_TERMS",
    "Params",
    "StepResult",
    "World",
    "WorldState",
]
