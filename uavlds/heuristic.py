"""A scripted planner: the sanity baseline and the proof that the default world is solvable.

It reads the world's true state (it is privileged: no learning, no partial observation) and
decides every UAV's move each step, in numba over all worlds at once:

1. **Assignment, greedy**: the waiting small box needs one free UAV, the waiting big box
   two (one once a UAV holds it alone); free UAVs take the nearest open slot, closest pair
   first. A lone big-box holder backs off 1.5 u from the box so that its partner can reach
   it. Free UAVs without a slot park beside the small hub.
2. **Flight**: each UAV cruises at its own altitude layer, above every building
   (``building_height_max_u + 1`` and up, 0.7 u apart), so horizontal legs never meet a
   building or a peer's horizontal leg: climb or descend to the layer (also before any leg
   that starts below the building tops), fly the longer horizontal axis first, then descend
   (holders aim below ``min_hold_alt_u`` so that the clamp puts the box on the pad). A lifted
   pair flies at the lower member's layer and hovers either side of the pad (see
   :func:`_pair_goal`), so that the box at the midpoint lands on it.
3. **Avoidance**: in index order, a move that would end within ``2 r + 0.15`` of a peer while
   closing in (one-step prediction with the env's own kinematics) is replaced by the first
   clear move from a rotating start, else stay.
"""

from __future__ import annotations

import numba
import numpy as np

from uavlds.layout import CARGO_BIG, CARGO_NONE, CARGO_SMALL
from uavlds.world import World

_njit = numba.njit(cache=True, nogil=True)

_TOL = 0.25
"""Per-axis distance within which a UAV counts as at its goal (a move covers 0.3-0.5 u)."""
_LAYER_GAP = 0.7
"""Vertical gap between the cruise layers of consecutive UAVs."""
_CLEARANCE = 0.15
"""Margin over the contact distance 2 r that avoidance keeps."""
_HOLD_OFFSET = 1.5
"""How far a lone big-box holder backs off from the box."""
_PAIR_OFFSET = 0.6
_CORNER_OFFSET = 0.5
_LAYER_FIRST = 1.0
"""Horizontal distance beyond which a UAV climbs or descends to its layer before flying there."""


@_njit
def _building_at(buildings, x, y):
    for j in range(buildings.shape[0]):
        b = buildings[j]
        if b[0] < x < b[3] and b[1] < y < b[4]:
            return True
    return False


@_njit
def _side_free(buildings, pad, axis, side, p):
    """Whether the cell next to ``pad`` on ``axis`` towards ``side`` (+1/-1) is in the map and free."""
    x, y = pad[0], pad[1]
    if axis == 0:
        x += side
    else:
        y += side
    edge = p.map_size // 2
    return abs(x) <= edge and abs(y) <= edge and not _building_at(buildings, x, y)


@_njit
def _pair_goal(goal, pad, i, j, pos, buildings, p):
    """Where member i of a lifted pair (partner j) hovers so that the box between them is on the pad.

    Along an axis with both neighbour cells free: 0.6 u either side. Else with a free x side and
    a free y side: one member 0.5 u towards each (the box is then 0.35 u off the pad centre,
    inside the delivery radius). Else with one free side: one member 0.6 u towards it, the
    other 0.1 u the other way (0.25 u off). A pad boxed in on every side is treated as the last.
    """
    goal[0], goal[1] = pad[0], pad[1]
    first = i < j
    for axis in range(2):
        if _side_free(buildings, pad, axis, 1.0, p) and _side_free(buildings, pad, axis, -1.0, p):
            mine, other = pos[i, axis], pos[j, axis]
            sign = 1.0 if (mine > other or (mine == other and first)) else -1.0
            goal[axis] += _PAIR_OFFSET * sign
            return
    free_x = 0.0
    free_y = 0.0
    for side in (1.0, -1.0):
        if _side_free(buildings, pad, 0, side, p):
            free_x = side
        if _side_free(buildings, pad, 1, side, p):
            free_y = side
    if free_x != 0.0 and free_y != 0.0:
        if first:
            goal[0] += _CORNER_OFFSET * free_x
        else:
            goal[1] += _CORNER_OFFSET * free_y
        return
    axis = 1 if free_x == 0.0 and free_y != 0.0 else 0
    side = free_y if axis == 1 else (free_x if free_x != 0.0 else 1.0)
    goal[axis] += side * (_PAIR_OFFSET if first else -0.1)


@_njit
def _move(dx, dy, dz, tol):
    """Action index towards (dx, dy, dz): the larger horizontal axis first, then vertical."""
    if max(abs(dx), abs(dy)) > tol:
        if abs(dx) >= abs(dy):
            return 1 if dx > 0 else 2
        return 3 if dy > 0 else 4
    if abs(dz) > tol:
        return 5 if dz > 0 else 6
    return 0


@_njit
def _clear(e, i, c, p, directions, pos, vel, cargo, actions):
    """Whether move c of UAV i keeps it clear of its peers (or at least does not close in).

    Positions one step ahead follow the env's kinematics exactly: a lower index with its
    planned move, a higher index (not planned yet) as if it stayed.
    """
    for j in range(pos.shape[1]):
        if j == i:
            continue
        d_now = 0.0
        d_next = 0.0
        for k in range(3):
            vi = vel[e, i, k] + p.lag_alpha * (p.speed * directions[c, k] - vel[e, i, k])
            cj = actions[e, j] if j < i else 0
            vj = vel[e, j, k] + p.lag_alpha * (p.speed * directions[cj, k] - vel[e, j, k])
            qi = pos[e, i, k] + p.dt * vi
            qj = pos[e, j, k] + p.dt * vj
            if k == 2 and cargo[e, i] != CARGO_NONE:
                qi = max(qi, p.min_hold_alt)
            if k == 2 and cargo[e, j] != CARGO_NONE:
                qj = max(qj, p.min_hold_alt)
            d_next += (qi - qj) ** 2
            d_now += (pos[e, i, k] - pos[e, j, k]) ** 2
        if d_next < (2.0 * p.radius + _CLEARANCE) ** 2 and (
            d_next < d_now or d_next < (2.0 * p.radius + 0.05) ** 2
        ):
            return False
    return True


@_njit
def _heuristic_kernel(
    params,
    directions,
    layers,
    steps,
    buildings,
    hubs,
    big_dest,
    small_wait,
    big_wait,
    big_first,
    small_box,
    big_box,
    pos,
    vel,
    cargo,
    held,
    partner,
    dest,
    actions,
    goals,
    n_envs,
):
    p = params[0]
    n = pos.shape[1]
    goal = np.zeros((n, 3))
    layer_of = np.zeros(n)
    lim = p.half_extent - 0.5  # the outermost cell centres
    for e in range(n_envs):
        # -- goals of the UAVs that hold something ---------------------------------------------
        free = np.ones(n, np.bool_)
        for i in range(n):
            layer_of[i] = layers[i]
            if cargo[e, i] == CARGO_SMALL:
                goal[i, 0], goal[i, 1], goal[i, 2] = dest[e, i, 0], dest[e, i, 1], p.min_hold_alt - 0.5
                free[i] = False
            elif cargo[e, i] == CARGO_BIG and partner[e, i] >= 0:
                j = partner[e, i]
                pad = big_dest[e, held[e, i]]
                _pair_goal(goal[i], pad, i, j, pos[e], buildings[e], p)
                goal[i, 2] = p.min_hold_alt - 0.5
                layer_of[i] = layers[min(i, j)]
                free[i] = False
            elif cargo[e, i] == CARGO_BIG:
                # Alone on the waiting big box: back off 1.5 u so that the partner can reach it,
                # at the box's height or the lowest a holder can fly (the box may rest on its hub).
                side = _HOLD_OFFSET if big_box[e, 0] < 0.0 else -_HOLD_OFFSET
                hold_z = max(big_box[e, 2], p.min_hold_alt)
                goal[i, 0], goal[i, 1], goal[i, 2] = big_box[e, 0] + side, big_box[e, 1], hold_z
                layer_of[i] = hold_z
                free[i] = False
        # -- greedy assignment of free UAVs to the open slots ----------------------------------
        n_slots = 0
        slot_pos = np.zeros((3, 3))
        if small_wait[e] >= 0:
            slot_pos[n_slots] = small_box[e]
            n_slots += 1
        if big_wait[e] >= 0:
            slot_pos[n_slots] = big_box[e]
            n_slots += 1
            if big_first[e] < 0:
                slot_pos[n_slots] = big_box[e]
                n_slots += 1
        taken = np.zeros(3, np.bool_)
        assigned = np.zeros(n, np.bool_)
        for _round in range(n_slots):
            best, bi, bs = 1e300, -1, -1
            for i in range(n):
                if not free[i] or assigned[i]:
                    continue
                for s in range(n_slots):
                    if taken[s]:
                        continue
                    d = 0.0
                    for k in range(3):
                        d += (pos[e, i, k] - slot_pos[s, k]) ** 2
                    if d < best:
                        best, bi, bs = d, i, s
            if bi < 0:
                break
            taken[bs] = True
            assigned[bi] = True
            goal[bi] = slot_pos[bs]
        park_x = hubs[e, 1, 0]
        park_y = hubs[e, 1, 1] + (2.0 if hubs[e, 1, 1] < 0.0 else -2.0)
        for i in range(n):
            if free[i] and not assigned[i]:
                goal[i, 0], goal[i, 1], goal[i, 2] = park_x, park_y, layers[i]
        # -- moves: to the layer, horizontal, vertical; then avoid peers -----------------------
        for i in range(n):
            for k in range(2):
                goal[i, k] = min(max(goal[i, k], -lim), lim)
            dx = goal[i, 0] - pos[e, i, 0]
            dy = goal[i, 1] - pos[e, i, 1]
            # Climb to the layer first for a long leg, or for any real leg below the building tops.
            low = pos[e, i, 2] < p.height_max + p.radius + 0.3
            far = max(abs(dx), abs(dy)) > (0.5 if low else _LAYER_FIRST)
            if far and abs(layer_of[i] - pos[e, i, 2]) > _TOL:
                a = 5 if layer_of[i] > pos[e, i, 2] else 6
            else:
                a = _move(dx, dy, goal[i, 2] - pos[e, i, 2], _TOL)
            # Avoidance: the planned move, else the first clear one from a rotating start (so that
            # two UAVs that block each other do not wait forever), else stay.
            start = (steps[e] + i) % 6
            for attempt in range(8):
                c = a if attempt == 0 else (1 + (start + attempt - 1) % 6 if attempt < 7 else 0)
                if _clear(e, i, c, p, directions, pos, vel, cargo, actions):
                    break
            actions[e, i] = c
            goals[e, i] = goal[i]


class HeuristicPolicy:
    """The scripted planner, bound to a :class:`~uavlds.world.World` whose state it reads.

    ``act(obs)`` follows the policy protocol (``(E, N, D) -> (E, N) int64``) but ignores
    ``obs`` beyond its batch shape: the plan comes from the world's true state.
    """

    def __init__(self, world: World) -> None:
        self.world = world
        cfg = world.config
        base = cfg.building_height_max_u + 1.0
        top = cfg.ceiling_u - 2.0 * cfg.uav_radius_u
        gap = min(_LAYER_GAP, (top - base) / max(cfg.n_uavs - 1, 1))
        self.layers = base + gap * np.arange(cfg.n_uavs, dtype=np.float64)
        self._directions = world._directions
        self.goals = np.zeros((world.n_envs, world.n_agents, 3))
        """(E, N, 3) the goal point of each UAV at the last :meth:`act` (for pictures)."""

    def act(self, obs: np.ndarray | None = None, worlds: int | None = None) -> np.ndarray:
        """(E, N) int64 actions for the bound world's current state; with ``worlds`` = k, only
        the first k worlds are planned and (k, N) is returned (the trainer's demonstrations)."""
        s = self.world.state
        k = self.world.n_envs if worlds is None else worlds
        actions = np.zeros((k, self.world.n_agents), np.int64)
        if self.goals.shape[0] != self.world.n_envs:
            self.goals = np.zeros((self.world.n_envs, self.world.n_agents, 3))
        _heuristic_kernel(
            self.world._p,
            self._directions,
            self.layers,
            s.steps,
            s.buildings,
            s.hubs,
            s.big_dest,
            s.small_wait,
            s.big_wait,
            s.big_first,
            s.small_box,
            s.big_box,
            s.pos,
            s.vel,
            s.cargo,
            s.held,
            s.partner,
            s.dest,
            actions,
            self.goals,
            k,
        )
        return actions


__all__ = ["HeuristicPolicy"]
