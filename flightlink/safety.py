"""The safety layer: applied to every move after the policy and before any setpoint.

It does not trust the policy. A move is a commanded velocity ``cmd`` (ENU, u/s) held for one
decision period ``horizon_s``; the next decision is the first chance to change it. The rules
reason about *stopping points*: a vehicle told to stop keeps its velocity for
``reaction_s`` (setpoint latency, the autopilot's velocity shaping), then decelerates at
``brake_accel_u_per_s2``; vertically ``reaction_z_s`` and ``brake_accel_z_u_per_s2`` (the
autopilot's measured response: :func:`response`). The rules, in order,
each named in the returned interventions when it changed the move:

``speed``      the commanded speed is scaled down to the limit;
``geofence``   each axis's speed towards a wall, the ground or the ceiling is limited so that
               the stopping point after the move stays in the world box shrunk by a margin
               (a vehicle outside it is pulled back in within one period);
``keepout``    a move whose path to its stopping point comes within a margin of a building of
               the known map, and closer to the building than braking now would (the clearance:
               the distance to the building itself, so a corner is farther than the faces
               beside it), becomes hover; if it only clips the margin, the move is first
               shifted sideways out of it; a vehicle inside a margin is given the speed away
               from the building that leaves it within one period (with PX4, whose position
               wanders beyond the velocity it reports, a wider margin and more speed);
``separation`` a vehicle nearer a peer than ``close_separation_u`` first backs off from it (at
               least the speed away that leaves that floor within one period); then the move
               against braking now, for every fresh peer (the peer holding its velocity until
               its next decision, braking, or mirroring our move; we with the braking model's
               reaction time and without it): a move whose track comes closer to a peer than
               the limit, and heads towards it or comes closer than braking would, is refused. A refused move first becomes the
               nearest move that heads towards none of the offending peers (it slides past
               them; a peer the slid move endangers in turn joins them); only if that still
               fails does it become hover. Moving apart or sideways is never refused,
               so hovering next to a peer is never the only way out. The other holder of the
               same big box gets the smaller ``close_separation_u`` (a pair flies close);
``accel``      the change from the previous command is limited (slew rate), unless the slewed
               move would bring the path closer to a building than braking now.

Policy failures (an exception, NaN logits, a missed deadline) are turned into hover by the
decision loop before this layer runs, and counted there. Pure functions on numpy arrays.

Bounded whatever the input: a non-finite (or absurd) own position, velocity or command is hover
(``nan``); peers with a non-finite state are ignored, faster ones are taken at
``max_peer_speed_u_per_s``; the tracks stop at :data:`MAX_TRACK_STEPS`; the result is finite
and no faster than ``max_speed_u_per_s``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from flightlink.config import SafetyConfig
from uavlds.layout import CARGO_BIG, CARGO_NONE

TRACK_STEP_S = 0.05
"""Time step of the predicted tracks (0.05 u of travel at 1 u/s)."""
KEEPOUT_CLEAR_U = 0.02
"""A move sideways out of a building's margin aims this far beyond it."""
NOT_CLOSER_TOL_U = 1e-6
"""A move is "closer than braking" only beyond this (float noise of equal tracks)."""
PATH_SAMPLES = 33
"""Points on a move's path to its stopping point that the keep-out rule tests (every 0.05 u of a
1.6 u stop; a grown building is at least 1.5 u wide)."""
MOMENTUM_KEPT = np.array([[1.0, 1.0, 1.0], [0.0, 1.0, 1.0], [1.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
"""(4, 3): per level axis, whether the vehicle keeps its measured velocity for the reaction time
(1, the braking model) or answers the command at once (0); the keep-out rule tests the policy's
move under each (:func:`_entered`). Vertically the braking model alone: a descent answered at
once would refuse every move that leaves a roof's edge while it starts down, and the move out
of the margin that replaced it turned back over the roof
(``test_an_arducopter_sinking_beside_a_roof_edge_is_not_let_onto_the_roof``)."""
STOP_TRIALS = 61
"""Commands tried per axis (every 0.05 u/s over +- 1.5 u/s) for the fastest that stops at a point."""
MAX_COORD_U = 1e6
"""An own position beyond this (or not finite) is no position: hover (``nan``)."""
MAX_TRACK_STEPS = 400
"""Cap on the predicted tracks' length (20 s at :data:`TRACK_STEP_S`): whatever the inputs,
one check costs at most (400 + 1) x (3 K + 2) x 3 floats and as many steps."""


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

    def with_floor_raised(self, lift_u: float) -> Fence:
        """The same box with its floor ``lift_u`` higher (at most half way up to the ceiling)."""
        lo = self.lo.copy()
        lo[2] = min(lo[2] + lift_u, (lo[2] + self.hi[2]) / 2.0)
        return Fence(lo, self.hi)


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


def clearance(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Signed distance from each of ``points`` (S, 3) to each box ``(M, 6)``: (S, M) u. Outside,
    the Euclidean distance to the box (beside a roof edge, farther than the roof's height above
    it); inside, minus the depth (:func:`penetration`)."""
    lo, hi = boxes[None, :, :3], boxes[None, :, 3:]
    p = points[:, None, :]
    depth = np.minimum(p - lo, hi - p).min(axis=2)
    gap = np.linalg.norm(np.maximum(np.maximum(lo - p, p - hi), 0.0), axis=2)
    return np.where(depth > 0.0, -depth, gap)


def response(cfg: SafetyConfig) -> tuple[np.ndarray, np.ndarray]:
    """The braking model per ENU axis: reaction times (3,) s and decelerations (3,) u/s^2."""
    r, rz = cfg.reaction_s, cfg.reaction_z_s
    a, az = cfg.brake_accel_u_per_s2, cfg.brake_accel_z_u_per_s2
    return np.array((r, r, rz)), np.array((a, a, az))


def _ramp(vel: np.ndarray, cmd: np.ndarray, horizon_s: float, a: np.ndarray) -> tuple[np.ndarray, ...]:
    """Per axis, the move after the reaction time: (direction of the velocity change, its
    duration, the velocity it ends at). Slowing down, the velocity goes from ``vel`` towards
    ``cmd`` at ``a`` for at most ``horizon_s``; speeding up, it is ``cmd`` at once (the worst
    case: a vehicle still accelerating brakes later than one at steady speed); reversing, it
    slows down to rest at ``a`` and is then ``cmd`` at once (so a vehicle drifting back at
    0.02 u/s is not taken as far slower to start than one at rest)."""
    faster = (cmd * vel >= 0.0) & (np.abs(cmd) >= np.abs(vel))
    reverse = cmd * vel < 0.0
    goal = np.where(reverse, 0.0, cmd)
    sign = np.where(faster, 0.0, np.sign(goal - vel))
    t_ramp = np.where(faster, 0.0, np.minimum(np.abs(goal - vel) / a, horizon_s))
    at_rest = reverse & (np.abs(vel) <= a * horizon_s)
    return sign, t_ramp, np.where(faster | at_rest, cmd, vel + sign * a * t_ramp)


def stop_point(
    pos: np.ndarray, vel: np.ndarray, cmd: np.ndarray, horizon_s: float, cfg: SafetyConfig
) -> np.ndarray:
    """Where a vehicle at ``pos`` moving at ``vel`` comes to rest, per axis, (3,) u: it keeps
    ``vel`` for the reaction time, then its velocity goes towards ``cmd`` (3,) for ``horizon_s``
    and then to zero, at the deceleration of :func:`response` (a vehicle faster than its command
    brakes from its own velocity, not from the command's)."""
    r, a = response(cfg)
    sign, t_ramp, v_end = _ramp(vel, cmd, horizon_s, a)
    ramp = vel * t_ramp + 0.5 * sign * a * t_ramp**2 + v_end * (horizon_s - t_ramp)
    return pos + vel * r + ramp + v_end * np.abs(v_end) / (2.0 * a)


def track_points(
    pos: np.ndarray, vel: np.ndarray, cmd: np.ndarray, horizon_s: float, cfg: SafetyConfig, n: int
) -> np.ndarray:
    """The path of :func:`stop_point`'s model at ``n`` times from now to the stop: (n, 3) u."""
    r, a = response(cfg)
    sign, t_ramp, v_end = _ramp(vel, cmd, horizon_s, a)
    t_brake = np.abs(v_end) / a
    t = np.linspace(0.0, float(np.max(r + horizon_s + t_brake)), n)[:, None]
    t_react = np.minimum(t, r)
    t_r = np.clip(t - r, 0.0, t_ramp)
    t_hold = np.clip(t - r - t_ramp, 0.0, horizon_s - t_ramp)
    t_b = np.clip(t - r - horizon_s, 0.0, t_brake)
    return (
        pos
        + vel * (t_react + t_r)
        + 0.5 * sign * a * t_r**2
        + v_end * (t_hold + t_b)
        - 0.5 * np.sign(v_end) * a * t_b**2
    )


def speed_to_stop_within(room: np.ndarray, horizon_s: float, brake_accel: float | np.ndarray) -> np.ndarray:
    """The largest speed ``v`` (>= 0) whose :func:`stop_point` lies within ``room`` (>= 0): ``v T + v^2 / 2a = room``."""
    return brake_accel * (np.sqrt(horizon_s**2 + 2.0 * np.maximum(room, 0.0) / brake_accel) - horizon_s)


def fence_speed_limits(
    pos: np.ndarray, vel: np.ndarray, fence: Fence, horizon_s: float, cfg: SafetyConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Per-axis (lo, hi) command velocity, u/s, that keeps :func:`stop_point` inside ``fence``.

    The room left after the reaction time at ``vel``; with none left (or outside the fence)
    the command must bring the vehicle back within ``T``.
    """
    r, a = response(cfg)
    drift = vel * r

    def towards(room: np.ndarray) -> np.ndarray:
        inside = speed_to_stop_within(room, horizon_s, a)
        return np.where(room >= 0.0, inside, room / horizon_s)

    return -towards(pos + drift - fence.lo), towards(fence.hi - pos - drift)


def predict_tracks(
    pos: np.ndarray,
    vel: np.ndarray,
    cmd: np.ndarray,
    hold_s: np.ndarray,
    cfg: SafetyConfig,
    n_steps: int,
    at_once: np.ndarray | None = None,
) -> np.ndarray:
    """Positions of K vehicles on a :data:`TRACK_STEP_S` grid: (K, 3) each, ``hold_s`` (K,) -> (n_steps + 1, K, 3) u.

    Each keeps ``vel`` for the longest reaction time of :func:`response` (one for every axis, so
    that a move's track runs straight along it: a move sideways of a peer never closes on it),
    then steers its velocity towards ``cmd`` for ``hold_s`` (the move), then brakes to rest; the
    velocity change takes ``|dv / a|`` seconds (each axis at its deceleration ``a``, all ending
    at once). ``hold_s = 0`` is braking now. Rows where ``at_once`` (K,) is True have no reaction
    time: they steer from the start (start them at ``vel = cmd`` for a vehicle that answers its
    command at once).
    """
    p, v = np.array(pos, np.float64), np.array(vel, np.float64)
    r_axes, a = response(cfg)
    r = np.full((len(p), 1), float(r_axes.max()))
    if at_once is not None:
        r[np.asarray(at_once, bool)] = 0.0
    stop_at = r + np.asarray(hold_s, np.float64)[:, None]  # (K, 1)
    out = [p.copy()]
    for k in range(n_steps):
        t = k * TRACK_STEP_S
        steering = t >= r  # (K, 1)
        if steering.any():
            dv = np.where(t < stop_at, cmd, 0.0) - v
            need_s = np.linalg.norm(dv / a, axis=1, keepdims=True)
            v = np.where(steering, v + dv * np.minimum(1.0, TRACK_STEP_S / np.maximum(need_s, 1e-12)), v)
        p = p + v * TRACK_STEP_S
        out.append(p.copy())
    return np.stack(out)


def separation_violations(
    pos: np.ndarray,
    vel: np.ndarray,
    cmd: np.ndarray,
    horizon_s: float,
    peers: np.ndarray,
    peer_vel: np.ndarray,
    limit_u: np.ndarray,
    cfg: SafetyConfig,
) -> np.ndarray:
    """Which peers the move ``cmd`` endangers: (K,) bool.

    Own track with the move against own track braking now, under two assumptions about us: the
    braking model (we keep ``vel`` for the reaction time), and answering at once (the same
    velocity changes without the reaction time): a tuned vehicle answers faster than the
    braking model, and a move towards a peer judged by the model alone let it turn towards the
    peer sooner than the rule saw (ardupilot-json-paper-maac-keepout episode 4, one contact added). Each against
    each peer's track under three assumptions: it holds its velocity for the reaction time and one
    decision period (it has not reacted to us yet); it brakes now (its safety layer refuses its
    move, as ours would); it mirrors us, closing in at least as fast as our move closes on it (it
    decides at the same moment, with the same rule, and has not seen our move yet). A peer is
    endangered when, under either assumption about us, the move's closest approach is below
    ``limit_u`` (K,) (for a mirroring peer: below ``cfg.close_separation_u``, the floor that holds
    even then) and the move either heads towards the peer or comes closer than braking would:
    moving apart or sideways is never refused.
    """
    k = len(peers)
    towards = (peers - pos) / np.maximum(np.linalg.norm(peers - pos, axis=1, keepdims=True), 1e-9)  # (K, 3)
    closing = towards @ cmd  # (K,) our move's speed towards each peer
    extra = np.maximum(closing + np.einsum("kj,kj->k", peer_vel, towards), 0.0)
    mirror = peer_vel - towards * extra[:, None]
    r, a = response(cfg)
    brake_s = np.linalg.norm(np.vstack([vel, cmd, mirror]) / a, axis=1).max()  # the longest stop
    steps = np.ceil((r.max() + horizon_s + brake_s) / TRACK_STEP_S) + 1
    n_steps = int(min(np.nan_to_num(steps, nan=MAX_TRACK_STEPS), MAX_TRACK_STEPS))
    zeros, hold = np.zeros((k, 3)), np.full(k, horizon_s)
    # rows: own move and braking, with the reaction time and without (answered at once),
    # then the peers holding their velocity, braking, mirroring us
    tracks = predict_tracks(
        np.vstack([pos, pos, pos, pos, peers, peers, peers]),
        np.vstack([vel, vel, vel, vel, peer_vel, peer_vel, peer_vel]),
        np.vstack([cmd, np.zeros(3), cmd, np.zeros(3), peer_vel, zeros, mirror]),
        np.concatenate([[horizon_s, 0.0, horizon_s, 0.0], hold, np.zeros(k), hold]),
        cfg,
        n_steps,
        at_once=np.arange(4 + 3 * k) // 2 == 1,
    )
    holding, stopping, mirroring = tracks[:, 4 : 4 + k], tracks[:, 4 + k : 4 + 2 * k], tracks[:, 4 + 2 * k :]

    def closest(own: np.ndarray, theirs: np.ndarray) -> np.ndarray:
        return np.linalg.norm(own - theirs, axis=2).min(axis=0)

    bad = np.zeros(k, bool)
    for moving, braking in ((tracks[:, 0:1], tracks[:, 1:2]), (tracks[:, 2:3], tracks[:, 3:4])):
        d_hold, d_stop, d_mirror = (
            closest(moving, holding),
            closest(moving, stopping),
            closest(moving, mirroring),
        )
        worse = (
            (d_hold < closest(braking, holding) - NOT_CLOSER_TOL_U)
            | (d_stop < closest(braking, stopping) - NOT_CLOSER_TOL_U)
            | (d_mirror < closest(braking, holding) - NOT_CLOSER_TOL_U)  # a mirror of braking holds on
        )
        too_close = (np.minimum(d_hold, d_stop) < limit_u) | (
            d_mirror < np.minimum(limit_u, cfg.close_separation_u)
        )
        bad |= too_close & (worse | (closing > NOT_CLOSER_TOL_U))
    return bad


def big_box_partners(me: int, payloads: Mapping[int, Any], peer_ids: np.ndarray) -> np.ndarray:
    """Which of ``peer_ids`` (K,) is this vehicle's big-box partner: (K,) bool.

    From the world snapshot's payloads (vehicle id -> ``cargo``, ``dest_enu_u``): while this
    vehicle holds a big box, the other vehicle holding a big box for the same pad; while it is
    free, the lone holder of the waiting big box (the one it would lift the box with). A pad
    shared by two big boxes makes the partner ambiguous; the nearest holder is not guessed:
    every candidate is a partner (each still kept ``close_separation_u`` away).
    """
    own = payloads.get(me)
    big = {
        vid: tuple(p.dest_enu_u) if p.dest_enu_u is not None else None
        for vid, p in payloads.items()
        if p.cargo == CARGO_BIG and vid != me
    }
    if own is not None and own.cargo == CARGO_BIG:
        dest = tuple(own.dest_enu_u) if own.dest_enu_u is not None else None
        mine = {vid for vid, d in big.items() if d == dest}
    elif own is None or own.cargo == CARGO_NONE:
        shared = list(big.values())
        mine = {vid for vid, d in big.items() if shared.count(d) == 1}  # lone holders
    else:
        mine = set()
    return np.array([int(v) in mine for v in peer_ids], bool)


def keepout_reach(cfg: SafetyConfig, horizon_s: float) -> float:
    """The keep-out margin (u) a move's path must stay out of: ``keepout_margin_u``, grown where
    the autopilot's position moves beyond the velocity it reports (``position_wander_u_per_s``,
    PX4) by what that adds up to before a new command has acted (the reaction time and one
    period of ``horizon_s``): the braking model does not see that motion, so a path that kept
    only the margin was carried into a roof's corner (px4-paper-maac-braking episode 2). The same
    as the margin where the wander is 0 (ArduCopter)."""
    return cfg.keepout_margin_u + cfg.position_wander_u_per_s * (cfg.reaction_s + horizon_s)


def closest_on_path(
    pos: np.ndarray,
    vel: np.ndarray,
    cmd: np.ndarray,
    buildings: np.ndarray,
    horizon_s: float,
    cfg: SafetyConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """Along the move's path to its :func:`stop_point`, sampled at :data:`PATH_SAMPLES` times
    (:func:`track_points`): its smallest :func:`clearance` to each of ``buildings`` (M, 6), (M,) u,
    and where, (M, 3). Not the stopping point alone: ArduCopter's stops (1.6 u from 1.5 u/s) reach
    past the far side of a 1 u building grown by its margin, and a vehicle descending while it
    is told to fly level goes on down for a while."""
    points = track_points(pos, vel, cmd, horizon_s, cfg, PATH_SAMPLES)  # (S, 3)
    gaps = clearance(points, buildings)
    at = gaps.argmin(axis=0)  # (M,)
    return gaps[at, np.arange(len(buildings))], points[at]


def _entered(
    pos: np.ndarray,
    vel: np.ndarray,
    cmd: np.ndarray,
    buildings: np.ndarray,
    horizon_s: float,
    cfg: SafetyConfig,
    momentum: np.ndarray = MOMENTUM_KEPT[:1],
) -> np.ndarray:
    """Which buildings (M,) the move's path to its stopping point comes within the keep-out margin
    of, and closer to than braking now does (its momentum is not the move's doing). Inside the
    margin a move may keep its clearance (fly along the wall or the roof) or widen it, never
    narrow it (ArduPilot's simple avoidance likewise limits only the velocity towards the
    obstacle's nearest point, AC_Avoid).

    ``momentum`` (K, 3): the cases of :data:`MOMENTUM_KEPT` judged, the braking model's first; with
    more than that one, a move is also refused at its worst over them against braking's worst.
    The policy's move is judged with all: the reaction time is the longest a vehicle keeps its
    momentum, not the shortest, so a move may not rely on momentum carrying the vehicle away from
    a building (ardupilot-json-paper-maac-tuned episode 2: moving west at 0.69 u/s beside a wall,
    told to descend, the vehicle stopped its westward motion within 0.5 s, kept its northward one
    and went down beside the wall into it). The rule's own corrections (out of a margin, backing
    out) are judged by the braking model alone: a correction that left a roof's edge while it
    started down was refused, and the vehicle turned back over the roof."""
    paths = [
        closest_on_path(pos, vel * k + cmd * (1.0 - k), cmd, buildings, horizon_s, cfg)[0] for k in momentum
    ]
    stops = [closest_on_path(pos, vel * k, np.zeros(3), buildings, 0.0, cfg)[0] for k in momentum]
    reach = keepout_reach(cfg, horizon_s)
    worst = np.min(paths, axis=0) < np.minimum(np.min(stops, axis=0), reach) - NOT_CLOSER_TOL_U
    return worst | (paths[0] < np.minimum(stops[0], reach) - NOT_CLOSER_TOL_U)


def _out_of_margin(
    pos: np.ndarray,
    vel: np.ndarray,
    cmd: np.ndarray,
    building: np.ndarray,
    horizon_s: float,
    cfg: SafetyConfig,
) -> np.ndarray | None:
    """``cmd`` with one horizontal axis changed so the stopping point leaves ``building`` (6,) grown
    by the keep-out margin (:func:`keepout_reach`) by the side face nearest to it (to the path's
    point closest to the building where the stopping point lies beyond the grown box), or None
    if that face is farther than the margin (the move ends over or passes through the building
    itself, not the margin around it).

    Until the vehicle is clear of the box along the shift's axis, where it is and where its
    present velocity would carry it before it stops, the rest of the move does not head
    towards the building (a component towards it, from outside the building along that axis,
    is held at 0; within the margin too: flying on over a roof's edge inside it grazed the
    roof, ardupilot-json-paper-maac-corner episode 2): a real vehicle lags the
    sideways shift, and flying on at the same time took JSBSim quadrotors into a building's
    corner and side (reports/fidelity, default-v3 episodes 5 and 10; default-maac episode 23,
    carried into the margin by its own momentum). The move goes on from a later decision,
    once clear.

    From inside the grown box the shift is :func:`_slowest_out_past` the face, never back
    towards the building: where the vehicle's momentum carried its stopping point out past the
    face whatever it was told, the command that stopped closest to the face was full speed
    towards the building, which the braking model allowed (the momentum outlasts the reaction
    time), and a vehicle that answered at once flew into the wall
    (ardupilot-json-paper-maac-backoff episode 2: at a roof's corner, moving away south at
    0.82 u/s, told to descend, sent north at 1.3 u/s)."""
    margin = keepout_reach(cfg, horizon_s)
    box = building + np.array([-1, -1, -1, 1, 1, 1]) * margin
    deep = stop_point(pos, vel, cmd, horizon_s, cfg)
    if penetration(deep, box[None])[0] <= 0.0:  # the stopping point is beyond it: the path crosses it
        _, (deep,) = closest_on_path(pos, vel, cmd, building[None], horizon_s, cfg)
    depths = np.array([deep[0] - box[0], box[3] - deep[0], deep[1] - box[1], box[4] - deep[1]])
    face = int(np.argmin(depths))
    if depths[face] > margin:
        return None
    axis, sign = face // 2, (-1.0, 1.0)[face % 2]
    target = (box[axis] - KEEPOUT_CLEAR_U) if sign < 0 else (box[axis + 3] + KEEPOUT_CLEAR_U)
    out = cmd.copy()
    if box[axis] < pos[axis] < box[axis + 3]:
        out[axis] = _slowest_out_past(pos, vel, out, axis, target, sign, horizon_s, cfg)
    else:
        approaching = pos[axis] >= box[axis + 3] if sign > 0 else pos[axis] <= box[axis]
        out[axis] = _fastest_to_stop_at(pos, vel, out, axis, target, horizon_s, cfg, approaching)
    coast = stop_point(pos, vel, vel, 0.0, cfg)[axis]  # braking now from the present velocity
    if box[axis] < pos[axis] < box[axis + 3] or box[axis] < coast < box[axis + 3]:
        for j in {0, 1, 2} - {axis}:
            if (pos[j] <= building[j] and out[j] > 0) or (pos[j] >= building[j + 3] and out[j] < 0):
                out[j] = 0.0
    return out


def _slowest_out_past(
    pos: np.ndarray,
    vel: np.ndarray,
    cmd: np.ndarray,
    axis: int,
    target: float,
    sign: float,
    horizon_s: float,
    cfg: SafetyConfig,
) -> float:
    """For a vehicle inside a building's grown box: the slowest command on ``axis`` out along
    ``sign`` (u/s, never back towards the building) whose :func:`stop_point` reaches ``target``
    both by the braking model and if the vehicle answers it at once; full speed out where none
    does. Judged by the braking model alone, the momentum out carried the stop past the face,
    so the correction asked for almost nothing out (0.05 u/s) and flew the rest of the move; a
    vehicle that answered at once stayed in the margin, flew along a roof's edge 0.15 u above
    it and grazed it (ardupilot-json-paper-maac-corner episode 2)."""
    trial = np.repeat(cmd[None], STOP_TRIALS, axis=0)
    trial[:, axis] = sign * np.linspace(0.0, cfg.max_speed_u_per_s, STOP_TRIALS)
    braked, answered = _axis_stops(pos, vel, trial, axis, horizon_s, cfg)
    ok = (sign * (braked - target) >= 0.0) & (sign * (answered - target) >= 0.0)
    return float(trial[np.argmax(ok), axis]) if ok.any() else sign * cfg.max_speed_u_per_s


def _fastest_to_stop_at(
    pos: np.ndarray,
    vel: np.ndarray,
    cmd: np.ndarray,
    axis: int,
    target: float,
    horizon_s: float,
    cfg: SafetyConfig,
    at_once: bool = False,
) -> float:
    """The command on ``axis`` (towards ``target``, u/s) whose :func:`stop_point` comes closest to
    ``target`` without passing it; away from it at full speed where even braking now passes it.

    ``at_once``: the stop may not pass ``target`` either if the vehicle answers the command on
    ``axis`` at once (as :data:`MOMENTUM_KEPT`'s second cases). For a vehicle approaching a
    building's margin from outside: the braking model alone counts the reaction time at the
    present velocity, so from near rest it allowed a faster approach than the policy's move
    (1.45 u/s against 1), and the vehicle reached the wall (a paper-world flight over the JSON
    backend on d1d8eed, episode 2)."""
    towards = 1.0 if target >= pos[axis] else -1.0
    trial = np.repeat(cmd[None], STOP_TRIALS, axis=0)
    trial[:, axis] = towards * np.linspace(cfg.max_speed_u_per_s, -cfg.max_speed_u_per_s, STOP_TRIALS)
    braked, answered = _axis_stops(pos, vel, trial, axis, horizon_s, cfg)
    ok = towards * (target - braked) >= 0.0
    if at_once:
        ok &= towards * (target - answered) >= 0.0
    return float(trial[np.argmax(ok), axis]) if ok.any() else -towards * cfg.max_speed_u_per_s


def _axis_stops(
    pos: np.ndarray, vel: np.ndarray, trial: np.ndarray, axis: int, horizon_s: float, cfg: SafetyConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Where each of the ``trial`` commands (T, 3) stops on ``axis`` (T,) u: by the braking model
    (``vel`` kept for the reaction time), and if the vehicle answers the command on ``axis`` at once."""
    answered = np.repeat(vel[None], len(trial), axis=0)
    answered[:, axis] = trial[:, axis]
    return (
        stop_point(pos, vel, trial, horizon_s, cfg)[:, axis],
        stop_point(pos, answered, trial, horizon_s, cfg)[:, axis],
    )


def _limit_to_fence_and_buildings(
    pos: np.ndarray,
    vel: np.ndarray,
    cmd: np.ndarray,
    horizon_s: float,
    fence: Fence,
    buildings: np.ndarray,
    cfg: SafetyConfig,
    hit: list[str],
) -> np.ndarray:
    """The geofence and keep-out rules on ``cmd`` (3,): the command they leave, naming them in ``hit``.

    ``buildings`` (M, 6) are the map's boxes, not grown. A move refused by keep-out whose stopping
    point only clips a building's margin is first moved sideways out of it (the vehicle descends
    beside the building instead of hovering for good); if that still comes too close to a
    building, or the stopping point is over the building itself, it becomes hover.
    """
    lo, hi = fence_speed_limits(pos, vel, fence, horizon_s, cfg)
    limited = np.clip(cmd, lo, hi)
    if np.any(limited != cmd):
        hit.append("geofence")
        cmd = limited
    if len(buildings):
        entered = _entered(pos, vel, cmd, buildings, horizon_s, cfg, MOMENTUM_KEPT)
        if np.any(entered):
            hit.append("keepout")
            out = _out_of_margin(pos, vel, cmd, buildings[np.argmax(entered)], horizon_s, cfg)
            if out is not None:
                out = np.clip(out, lo, hi)
            cmd = (
                np.zeros(3)
                if out is None or np.any(_entered(pos, vel, out, buildings, horizon_s, cfg))
                else out
            )
        backed = np.clip(_back_out(pos, cmd, buildings, horizon_s, cfg), lo, hi)
        if np.any(backed != cmd) and not np.any(_entered(pos, vel, backed, buildings, horizon_s, cfg)):
            hit += [] if "keepout" in hit else ["keepout"]
            cmd = backed
    return cmd


def _back_out(
    pos: np.ndarray, cmd: np.ndarray, buildings: np.ndarray, horizon_s: float, cfg: SafetyConfig
) -> np.ndarray:
    """``cmd`` with, for each building whose keep-out margin the vehicle is in, at least the speed
    away from the building's nearest point that leaves the margin within one period: a move
    that only keeps its clearance would let a vehicle carried into the margin fly on in it (level
    over a roof 0.17 u above it, ardupilot-paper-maac episode 6). ArduPilot's simple avoidance
    backs away from an obstacle inside its margin likewise (AVOID_BACKUP_SPD). Not applied where
    it would bring the path closer than braking: carried towards a wall, the speed away takes
    part of the braking of the velocity along it (9 mm closer, found by hypothesis).

    Where the autopilot's position moves beyond the velocity it reports
    (``position_wander_u_per_s``, PX4), the margin is grown by what it adds up to before a new
    command has acted (the reaction time and one period) and the speed away raised by it: PX4
    holds its estimated velocity, so a vehicle hovering 0.4 u from a wall drifted into it
    (px4-paper-maac episode 2)."""
    wander = cfg.position_wander_u_per_s
    reach = keepout_reach(cfg, horizon_s)
    for box in buildings[clearance(pos[None], buildings)[0] < reach]:
        away = pos - np.clip(pos, box[:3], box[3:])
        gap = float(np.linalg.norm(away))
        if gap == 0.0:
            continue  # inside the building: no way out to prefer
        n = away / gap
        need = (reach + KEEPOUT_CLEAR_U - gap) / horizon_s + wander
        cmd = cmd + max(need - float(cmd @ n), 0.0) * n
    return cmd


def _back_off(
    pos: np.ndarray, cmd: np.ndarray, peers: np.ndarray, floor_u: np.ndarray, horizon_s: float
) -> np.ndarray:
    """``cmd`` with, for each of ``peers`` (K, 3) nearer than its ``floor_u`` (K,), at least the
    speed straight away from it that leaves the floor within one period. The separation rule
    alone only refuses moves: two vehicles already inside the floor (carried there by their
    momentum, or by a peer that answered faster than the braking model) were let hover there and
    drifted into contact (two vehicles without cargo 0.36 u apart, one still rising;
    ardupilot-json-paper-maac-keepout episode 4). Each of the two backs off, so together they
    separate at twice the speed; a peer at the same point gives no direction and is skipped."""
    for peer, floor in zip(peers, floor_u):
        away = pos - peer
        gap = float(np.linalg.norm(away))
        if gap >= floor or gap == 0.0:
            continue
        n = away / gap
        need = (floor + KEEPOUT_CLEAR_U - gap) / horizon_s
        cmd = cmd + max(need - float(cmd @ n), 0.0) * n
    return cmd


def _slide(cmd: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """The move nearest ``cmd`` (3,) that heads towards none of the unit ``normals`` (K, 3) (the
    directions to the offending peers): the projection onto the cone ``normals @ v <= 0``. Its
    nearest point lies on at most two of the planes (three meet only at hover), so it is the
    longest of the candidates that drop the component along one normal or keep only the part
    along the line where two planes meet. Dropping the components one peer after another does
    not do it: between two parked peers the second drop heads back towards the first
    (staging between two spawn points, ardupilot-default-backup episode 2)."""
    candidates = [cmd] + [cmd - (cmd @ n) * n for n in normals]
    for i in range(len(normals)):
        for j in range(i + 1, len(normals)):
            line = np.cross(normals[i], normals[j])
            if line @ line > 1e-12:
                candidates.append((cmd @ line) / (line @ line) * line)
    ok = [v for v in candidates if np.all(normals @ v <= NOT_CLOSER_TOL_U * 1e-3)]
    return max(ok, key=lambda v: float(v @ v), default=np.zeros(3))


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
    own_vel: np.ndarray | None = None,
    partner: np.ndarray | None = None,
    separation_u: np.ndarray | None = None,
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
        peer_vel: (K, 3) their velocities, u/s (None: they hold still).
        own_vel: (3,) own measured velocity, u/s (None: ``prev_vel``, the last command).
        partner: (K,) True for the big-box partner (see :func:`big_box_partners`); None: none.
        separation_u: (K,) a smaller separation limit per peer, u (staging: how far apart the
            two spawn points are); None: the configured limits.
    """
    pos = np.asarray(pos, dtype=np.float64).reshape(3)
    cmd = np.asarray(vel, dtype=np.float64).reshape(3).copy()
    own = np.asarray(prev_vel if own_vel is None else own_vel, np.float64).reshape(3)
    prev_vel = _capped(np.nan_to_num(np.asarray(prev_vel, np.float64).reshape(3)), cfg.max_speed_u_per_s)
    hit: list[str] = []
    if not (np.all(np.abs(pos) < MAX_COORD_U) and np.all(np.isfinite(own)) and 0 < horizon_s < MAX_COORD_U):
        return Checked(np.zeros(3, np.float32), ("nan",))  # nowhere or no time to reason about: hover
    own = _capped(own, cfg.max_peer_speed_u_per_s)
    elapsed_s = float(np.clip(elapsed_s, 0.0, 10.0 * horizon_s)) if np.isfinite(elapsed_s) else horizon_s
    if not np.all(np.isfinite(cmd)):  # internal callers hover on NaN already; stay safe anyway
        cmd[:] = 0.0
        hit.append("nan")

    speed = float(np.linalg.norm(cmd))
    if speed > cfg.max_speed_u_per_s:
        hit.append("speed")
        cmd *= cfg.max_speed_u_per_s / speed

    buildings = np.asarray(buildings, dtype=np.float64).reshape(-1, 6)
    buildings = buildings[np.all(np.isfinite(buildings), axis=1)]
    cmd = _limit_to_fence_and_buildings(pos, own, cmd, horizon_s, fence, buildings, cfg, hit)

    peers = np.asarray(peers, dtype=np.float64).reshape(-1, 3)
    pv = np.zeros_like(peers) if peer_vel is None else np.asarray(peer_vel, np.float64).reshape(-1, 3)
    limit = np.full(len(peers), cfg.min_separation_u)
    if partner is not None:
        limit = np.where(np.asarray(partner, bool), cfg.close_separation_u, limit)
    if separation_u is not None:
        limit = np.minimum(limit, np.nan_to_num(np.asarray(separation_u, np.float64), nan=0.0))
    known = np.all(np.isfinite(peers), axis=1) & np.all(np.isfinite(pv), axis=1)
    peers, pv, limit = peers[known], _capped(pv[known], cfg.max_peer_speed_u_per_s), limit[known]
    pushed = _back_off(pos, cmd, peers, np.minimum(limit, cfg.close_separation_u), horizon_s)
    if np.any(pushed != cmd):
        fenced: list[str] = []
        pushed = _limit_to_fence_and_buildings(pos, own, pushed, horizon_s, fence, buildings, cfg, fenced)
        if "keepout" not in fenced:
            hit.append("separation")
            cmd = pushed
    if len(peers) and np.any(cmd != 0.0):
        bad = separation_violations(pos, own, cmd, horizon_s, peers, pv, limit, cfg)
        if np.any(bad):
            hit.append("separation")
            towards = peers - pos
            unit = towards / np.maximum(np.linalg.norm(towards, axis=1, keepdims=True), 1e-9)
            wanted, refused = cmd, bad
            for _ in range(len(peers)):  # slide past the refused peers, and any the slide endangers
                slid: list[str] = []
                cmd = _slide(wanted, unit[refused])
                cmd = _limit_to_fence_and_buildings(pos, own, cmd, horizon_s, fence, buildings, cfg, slid)
                bad = separation_violations(pos, own, cmd, horizon_s, peers, pv, limit, cfg)
                if "keepout" in slid or not np.any(bad & ~refused):
                    break
                refused = refused | bad
            if "keepout" in slid or np.any(bad):
                cmd = np.zeros(3)

    dv = cmd - prev_vel
    max_dv = cfg.max_accel_u_per_s2 * max(elapsed_s, 0.0)
    dv_norm = float(np.linalg.norm(dv))
    slewed = prev_vel + dv * (max_dv / max(dv_norm, 1e-300))
    if dv_norm > max_dv + 1e-9 and not np.any(_entered(pos, own, slewed, buildings, horizon_s, cfg)):
        hit.append("accel")  # a slew that would bring the path closer to a building is not made
        cmd = slewed

    if not np.all(np.isfinite(cmd)):  # overflow on absurd but finite inputs
        cmd, hit = np.zeros(3), [*hit, "nan"]
    speed = float(np.linalg.norm(cmd))
    if speed > cfg.max_speed_u_per_s:  # the fence's pull-back from far outside
        cmd *= cfg.max_speed_u_per_s / speed
        hit += [] if "speed" in hit else ["speed"]
    return Checked(cmd.astype(np.float32), tuple(hit))


def _capped(v: np.ndarray, limit: float) -> np.ndarray:
    """Vectors ``v`` (..., 3) scaled down to norm ``limit`` where longer."""
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", over="ignore"):
        return np.where(norm > limit, v * (limit / np.maximum(norm, 1e-300)), v)
