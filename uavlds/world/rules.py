"""Numba kernels of the cargo rules and rewards: the boxes of a new episode, and the rules of
one step (travel, collisions, delivery, pair drop, single release, attach and lift, new
boxes, episode end) on positions that are already new.

The kernels call only functions of this file (see :mod:`uavlds.world.physics`).
"""

from __future__ import annotations

import math

import numba

from uavlds.layout import CARGO_BIG, CARGO_NONE, CARGO_SMALL
from uavlds.world.state import (
    BOX_DELIVERED,
    BOX_HELD,
    BOX_SUPPLY,
    BOX_WAITING,
    E_BIG_DELIVERED,
    E_BIG_FIRST_ATTACH,
    E_BIG_LIFT,
    E_BUILDING_COLLISION,
    E_PAIR_DROP,
    E_SINGLE_RELEASE,
    E_SMALL_DELIVERED,
    E_SMALL_PICKUP,
    HIT_BOUNDARY,
    HIT_BUILDING,
    HIT_NONE,
    T_BIG_ATTACH,
    T_BIG_DELIVER,
    T_COLLISION,
    T_PAIR_DROP,
    T_SINGLE_RELEASE,
    T_SMALL_DELIVER,
    T_SMALL_PICKUP,
    T_TRAVEL,
)

_njit = numba.njit(cache=True, nogil=True)


@_njit
def _dist(a, b):
    return math.sqrt((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2 + (a[2] - b[2]) ** 2)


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
    # reference: the box rests on its hub; uavlds-v1: it hangs box_height above it.
    big_box[e, 2] += p.big_half if p.reference else p.box_height
    small_box[e, 2] += p.small_half if p.reference else p.box_height
    big_present[e] = big_wait[e] >= 0
    small_present[e] = small_wait[e] >= 0


@_njit
def _start_kernel(
    rows,
    params,
    steps,
    hubs,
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
    shipped_at,
    contact,
    travel_dist,
):
    """The cargo of a new episode in worlds ``rows``: every box in the supply, the first of each
    kind waiting at its hub, nothing delivered, no contact, step 0."""
    p = params[0]
    for r in range(rows.shape[0]):
        e = rows[r]
        small_status[e, :] = BOX_SUPPLY
        big_status[e, :] = BOX_SUPPLY
        small_wait[e], small_next[e] = _refill(small_status[e], 0)
        big_wait[e], big_next[e] = _refill(big_status[e], 0)
        big_first[e] = -1
        _place_boxes(e, hubs, p, small_wait, big_wait, small_box, big_box, small_present, big_present)
        delivered[e, 0] = 0
        delivered[e, 1] = 0
        shipped_at[e] = -1
        contact[e, :] = HIT_NONE
        travel_dist[e, :] = 0.0
        steps[e] = 0


@_njit
def _delivers(x, y, z, pad, box_half, pad_half, p):
    """Whether a box held at (x, y) by a holder (a pair's midpoint) at height z is on its pad.

    reference: the box's cube, hanging at max(hang_min, z - hang_drop), touches the square pad;
    uavlds-v1: the box, tether below, is within the round delivery zone and low enough.
    """
    if p.reference:
        reach = box_half + pad_half
        bottom = max(p.hang_min, z - p.hang_drop) - box_half
        return abs(x - pad[0]) < reach and abs(y - pad[1]) < reach and bottom <= p.pad_reach
    d2 = (x - pad[0]) ** 2 + (y - pad[1]) ** 2
    return d2 <= p.deliver_radius**2 and z - p.tether <= p.deliver_height


@_njit
def _touches(q, box, box_half, p):
    """Whether a UAV at q reaches a waiting box: reference, its sphere touches the box's cube;
    uavlds-v1, it is within the attach radius of the box's centre."""
    if not p.reference:
        return _dist(q, box) <= p.attach_radius
    d2 = 0.0
    for k in range(3):
        d = max(abs(q[k] - box[k]) - box_half, 0.0)
        d2 += d * d
    return d2 < p.radius * p.radius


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
    shipped_at,
    pos,
    vel,
    cargo,
    held,
    partner,
    dest,
    contact,
    travel_dist,
):
    """Cargo rules and rewards of one step; ``pos`` already holds the new positions, ``prev_pos``
    those of the decision, ``hit`` each UAV's contact code of the move."""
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
            if p.reference:
                # As the reference: measured at the decision, so a step pays the previous move
                # (against the distance stored then, whatever its target), nothing at the first.
                if travel_dist[e, i] != 0.0:
                    t[T_TRAVEL] = p.r_travel_scale * (travel_dist[e, i] - d0)
                travel_dist[e, i] = d0
            else:
                t[T_TRAVEL] = p.r_travel_scale * (d0 - d1)
            # Collisions: uavlds-v1 pays every blocked move; reference pays a contact when it
            # begins and nothing for the ground or the map's bounds (its scene has none to hit).
            code = hit[e, i]
            if code != HIT_NONE and not (p.reference and code == contact[e, i]):
                ev[E_BUILDING_COLLISION + code - HIT_BUILDING] += 1
                if not (p.reference and code == HIT_BOUNDARY):
                    t[T_COLLISION] = p.r_collision
            contact[e, i] = code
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
                z = 0.5 * (pos[e, i, 2] + pos[e, j, 2])
                if not _delivers(x, y, z, big_dest[e, b], p.big_half, p.big_pad_half, p):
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
            if _delivers(
                pos[e, i, 0], pos[e, i, 1], pos[e, i, 2], small_dest[e, b], p.small_half, p.small_pad_half, p
            ):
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
                if cargo[e, i] == CARGO_NONE and _touches(pos[e, i], small_box[e], p.small_half, p):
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
                if cargo[e, i] != CARGO_NONE or not _touches(pos[e, i], big_box[e], p.big_half, p):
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
        shipped = delivered[e, 0] == small_status.shape[1] and delivered[e, 1] == big_status.shape[1]
        if shipped and shipped_at[e] < 0:
            shipped_at[e] = steps[e]
        # reference: no early end (the reference never ends an episode; its trainer cuts at a
        # step count); uavlds-v1: the episode ends once every box is delivered.
        terminated[e] = shipped and not p.reference
        truncated[e] = steps[e] >= p.episode_steps and not terminated[e]
