"""The safety layer: each rule triggered on purpose, and left alone when the move is safe.

The separation tests fly hand-made encounters through :func:`check_move` with a point-mass
vehicle (:func:`fly`) that is a little quicker than the braking model assumes, like the JSBSim
vehicles (velocity ramp 2.5 u/s^2 and a short lag, against the model's 2.0 u/s^2 after 0.25 s:
:data:`EMULATION`). The last tests fly real ArduCopter's measured response against flightlink's defaults.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from flhelpers import closest_approach
from hypothesis import example, given, settings
from hypothesis import strategies as st

from flightlink.config import SafetyConfig, config_from_dict
from flightlink.errors import FlightlinkConfigError
from flightlink.safety import (
    Fence,
    big_box_partners,
    check_move,
    closest_on_path,
    fence_speed_limits,
    penetration,
    predict_tracks,
    stop_point,
)

EMULATION = {
    "reaction_s": 0.25,
    "brake_accel_u_per_s2": 2.0,
    "reaction_z_s": 0.25,
    "brake_accel_z_u_per_s2": 2.0,
}
"""The braking model for the JSBSim emulation (sim_bridge.eval.EMULATION_BRAKING), which :func:`fly`'s
vehicle imitates; flightlink's defaults are real ArduCopter's slower response (tested at the end)."""
CFG = SafetyConfig(
    max_speed_u_per_s=1.5, max_accel_u_per_s2=4.0, min_separation_u=1.0, keepout_margin_u=0.5, **EMULATION
)
FENCE = Fence.from_world(half_extent_u=6.5, ceiling_u=10.0, margin_u=0.5)
NO_BUILDINGS = np.zeros((0, 6))
NO_PEERS = np.zeros((0, 3))
DEFAULTS = SafetyConfig(**EMULATION)
CONTACT_U = 0.4
"""UAV-UAV contact in the default world: twice ``uav_radius_u``."""


def check(pos, vel, prev=(0, 0, 0), buildings=NO_BUILDINGS, peers=NO_PEERS, cfg=CFG, elapsed=0.5, **kw):
    return check_move(
        np.array(pos, float), np.array(vel, float), np.array(prev, float), elapsed, 0.5, FENCE,
        np.array(buildings, float).reshape(-1, 6), np.array(peers, float).reshape(-1, 3), cfg, **kw,
    )  # fmt: skip


def fly(starts, wants, decisions, cfg=DEFAULTS, accel=2.5, lag_s=0.1):
    """Fly vehicles (N, 3) through the safety layer for ``decisions`` periods of 0.5 s.

    ``wants[i](pos)`` is vehicle i's policy (a velocity). Each vehicle ramps its velocity
    target to the command at ``accel`` and follows it with a first-order ``lag_s``, 0.05 s steps.
    Returns the final positions (N, 3), the smallest distance between any two at any step and
    the interventions per vehicle.
    """
    pos = np.array(starts, float)
    n = len(pos)
    vel, target, cmd = np.zeros_like(pos), np.zeros_like(pos), np.zeros_like(pos)
    d_min, hits = np.inf, [[] for _ in range(n)]
    for _ in range(decisions):
        new = []
        for i in range(n):
            others = [j for j in range(n) if j != i]
            out = check_move(
                pos[i], np.asarray(wants[i](pos[i]), float), cmd[i], 0.5, 0.5, FENCE, NO_BUILDINGS,
                pos[others], cfg, peer_vel=vel[others], own_vel=vel[i],
            )  # fmt: skip
            new.append(out.vel.astype(float))
            hits[i].extend(out.interventions)
        cmd = np.array(new)
        for _ in range(10):
            dv = cmd - target
            norm = np.linalg.norm(dv, axis=1, keepdims=True)
            target += dv * np.minimum(1.0, accel * 0.05 / np.maximum(norm, 1e-12))
            vel += (target - vel) * 0.05 / lag_s
            pos += vel * 0.05
            gaps = [np.linalg.norm(pos[i] - pos[j]) for i in range(n) for j in range(i + 1, n)]
            d_min = min([d_min, *gaps])
    return pos, d_min, hits


def const(v):
    return lambda _pos: np.array(v, float)


# -- unchanged moves, speed, slew, NaN ------------------------------------------------------------


def test_a_safe_move_passes_unchanged() -> None:
    out = check((0, 0, 4), (1, 0, 0))
    assert out.interventions == ()
    np.testing.assert_allclose(out.vel, (1, 0, 0))


def test_speed_limit_scales_the_command() -> None:
    out = check((0, 0, 4), (2, 2, 0), prev=(2, 2, 0))
    assert out.interventions == ("speed",)
    assert np.linalg.norm(out.vel) == pytest.approx(1.5, rel=1e-5)
    np.testing.assert_allclose(out.vel[0], out.vel[1])


def test_acceleration_limit_slews_the_change() -> None:
    cfg = SafetyConfig(max_accel_u_per_s2=1.0)
    out = check((0, 0, 4), (1, 0, 0), prev=(0, 0, 0), cfg=cfg, elapsed=0.5)
    assert out.interventions == ("accel",)
    np.testing.assert_allclose(out.vel, (0.5, 0, 0), atol=1e-6)


def test_nan_becomes_hover() -> None:
    out = check((0, 0, 4), (np.nan, 0, 0))
    assert out.interventions[0] == "nan"
    assert np.all(np.isfinite(out.vel))


# -- braking model ---------------------------------------------------------------------------------


def test_a_braking_track_stops_after_the_reaction_time_and_the_braking_distance() -> None:
    cfg = SafetyConfig(reaction_s=0.25, brake_accel_u_per_s2=2.0)
    track = predict_tracks(np.zeros((1, 3)), np.array([[1.0, 0, 0]]), np.zeros((1, 3)), np.zeros(1), cfg, 40)
    assert track[-1, 0, 0] == pytest.approx(0.25 + 1.0 / (2 * 2.0), abs=0.03)
    assert np.all(np.diff(track[:, 0, 0]) >= 0)  # it never backs up
    move = predict_tracks(
        np.zeros((1, 3)), np.zeros((1, 3)), np.array([[1.0, 0, 0]]), np.array([0.5]), cfg, 40
    )
    assert move[-1, 0, 0] == pytest.approx(
        0.25 + 0.25, abs=0.03
    )  # from rest: 0.25 s still, 0.5 s ramp, brake
    stop = stop_point(np.zeros(3), np.array([2.0, 0, 0]), np.array([1.0, 0, -2]), 0.5, cfg)
    # x: 0.25 s at 2 u/s, slowing to 1 u/s at 2 u/s^2 (the whole period), braking; z: at -2 u/s
    # at once (speeding up is taken as immediate), then the vertical model's braking (0.5 u/s^2)
    np.testing.assert_allclose(stop, (0.5 + 0.75 + 0.25, 0, -1.0 - 4.0))
    same = SafetyConfig(**EMULATION)
    np.testing.assert_allclose(
        stop_point(np.zeros(3), np.zeros(3), np.array([1.0, 0, -2]), 0.5, same), (0.75, 0, -2)
    )


# -- geofence ----------------------------------------------------------------------------------------


def test_geofence_slows_down_so_the_stopping_point_stays_inside() -> None:
    out = check((5.5, 0, 4), (1, 0, 0))  # 0.5 u of room: 1 u/s would stop at 5.5 + 0.5 + 0.25
    assert out.interventions == ("geofence",)
    assert 0 < out.vel[0] < 1
    assert stop_point(np.array([5.5, 0, 4]), np.zeros(3), out.vel.astype(float), 0.5, CFG)[0] <= 6.0 + 1e-6
    assert check((4.5, 0, 4), (1, 0, 0)).interventions == ()  # far enough: full speed
    low = check((0, 0, 0.6), (0, 0, -1))  # ground margin 0.5
    assert "geofence" in low.interventions and -1 < low.vel[2] < 0


def test_geofence_speed_limits_solve_for_the_room_left() -> None:
    lo, hi = fence_speed_limits(
        np.array([5.0, 0.0, 5.0]), np.zeros(3), FENCE, 0.5, SafetyConfig(brake_accel_u_per_s2=2.0)
    )
    v = hi[0]  # 1 u of room: v T + v^2 / 2a = 1
    assert v * 0.5 + v * v / 4.0 == pytest.approx(1.0)
    assert lo[0] < -v and hi[2] == pytest.approx(-lo[2])  # z: centred between ground and ceiling margins


def test_geofence_pulls_a_vehicle_back_in() -> None:
    out = check((0, 0, 9.8), (0, 0, 0), prev=(0, 0, 0))  # above ceiling - margin = 9.5, hovering
    assert out.interventions[0] == "geofence" and out.vel[2] == pytest.approx(-0.6, abs=1e-6)


def test_a_vehicle_flown_at_the_wall_stops_inside_the_fence() -> None:
    end, _, hits = fly([(3.0, 0, 4)], [const((1.5, 0, 0))], decisions=20)
    assert "geofence" in hits[0]
    assert 5.5 < end[0, 0] <= FENCE.hi[0] + 0.05  # reaches the fence, does not run past it


# -- keep-out ------------------------------------------------------------------------------------------


def test_keepout_turns_a_move_into_a_building_into_hover() -> None:
    building = (2, -0.5, 0, 3, 0.5, 2)  # grown by 0.5: x from 1.5
    out = check((1.2, 0, 1), (1.5, 0, 0), prev=(1.5, 0, 0), buildings=building)  # would stop at 2.5
    assert "keepout" in out.interventions
    np.testing.assert_allclose(out.vel, 0, atol=1e-6)
    near = check((0.8, 0, 1), (1.0, 0, 0), prev=(1.0, 0, 0), buildings=building)  # would stop at 1.55
    assert "keepout" in near.interventions and 0.5 < near.vel[0] < 1.0  # slowed to stop at the margin
    assert stop_point(np.array([0.8, 0, 1]), np.array([1.0, 0, 0]), near.vel.astype(float), 0.5, CFG)[0] < 1.5
    away = check((1.7, 0, 1), (-1, 0, 0), prev=(-1, 0, 0), buildings=building)  # inside, leaving
    assert away.interventions == ()
    over = check((2.5, 0, 3.0), (1, 0, 0), prev=(1, 0, 0), buildings=building)  # above the top + margin
    assert over.interventions == ()


def test_a_pad_next_to_a_building_can_be_reached_with_the_default_margin() -> None:
    """A pad on the cell next to a building: its centre is 0.5 u from the wall. The ferry's final
    descent (0.15 u off the centre, towards the building) is allowed by the default margin (a
    UAV of radius 0.2 u keeps 0.15 u of air), refused by the old 0.5 u margin."""
    building = (-0.5, -0.5, 0.0, 0.5, 0.5, 2.0)  # cell (0, 0); the pad is the cell at x = 1
    above_pad = (1.0 - 0.15, 0.0, 2.8)  # at cruise height, 0.8 u above the roof
    defaults = DEFAULTS
    assert defaults.keepout_margin_u + 0.0 < 0.5 - 0.15  # the descent's column is outside the grown box
    out = check(above_pad, (0, 0, -1), prev=(0, 0, -1), buildings=building, cfg=defaults)
    assert out.interventions == () and out.vel[2] == pytest.approx(-1.0)
    old = check(  # from hover: a vehicle already descending would be carried into that margin anyway
        above_pad,
        (0, 0, -1),
        buildings=building,
        cfg=SafetyConfig(keepout_margin_u=0.5, **EMULATION),
        own_vel=np.zeros(3),
    )
    assert "keepout" in old.interventions
    assert 0.5 - 0.15 - 0.2 > 0  # and the UAV itself clears the wall


def test_a_descent_that_clips_a_buildings_margin_is_moved_sideways_out_of_it() -> None:
    """reports/fidelity, ferry5 episode 1 (the first run with the stopping-point keep-out): the
    ferry began its descent onto the pad at (-1, 6) 0.3 u short of the pad's centre, 0.05 u
    inside the margin of the building on the next cell (y up to 5.5, roof 1.23 u), and hovered
    there for the rest of the episode. Now the descent is shifted sideways out of the margin,
    first without descending (the vehicle is over the grown box), then down beside it."""
    building = (-1.5, 4.5, 0.0, -0.5, 5.5, 1.23)
    here = np.array([-0.96, 5.70, 1.83])
    out = check(here, (0, 0, -1), buildings=building, cfg=DEFAULTS, own_vel=np.zeros(3))
    assert out.interventions == ("keepout",)
    assert out.vel[2] == 0.0 and 0 < out.vel[1] < 0.3  # away, not down while over the grown box
    stop = stop_point(here, np.zeros(3), out.vel.astype(float), 0.5, DEFAULTS)
    assert stop[1] >= 5.5 + DEFAULTS.keepout_margin_u  # out of the margin

    def descend(p):
        return (0.0, 0.0, -1.0) if p[2] > 1.0 else (0.0, 0.0, 0.0)

    pos = here.copy()
    for _ in range(8):  # fly it down (no lag: the command is the velocity for each period)
        cmd = check(pos, descend(pos), buildings=building, cfg=DEFAULTS, own_vel=np.zeros(3)).vel
        pos = pos + cmd * 0.5
        assert pos[1] - 5.5 > 0.2 or pos[2] > 1.23 + 0.2  # the UAV (radius 0.2 u) never touches it
    assert pos[2] <= 1.05  # down at the pad


def fly_lagging_past(building, pos, vel, cmd, want, periods=12, tau_s=0.5):
    """Fly one vehicle through the safety layer next to ``building`` (6,), the policy asking
    for ``want`` every 0.5 s period, with a first-order velocity lag ``tau_s`` (the world's)
    in 0.05 s steps; asserts it never comes within the UAV radius (0.2 u). Returns the end position."""
    dt, lag = 0.05, 1.0 - np.exp(-0.05 / tau_s)
    for _ in range(periods):
        cmd = check(pos, want, prev=cmd, buildings=tuple(building), cfg=DEFAULTS, own_vel=vel).vel
        for _ in range(10):
            vel = vel + lag * (cmd - vel)
            pos = pos + vel * dt
            gap = np.maximum(np.maximum(building[:3] - pos, pos - building[3:]), 0.0)
            assert np.linalg.norm(gap) > 0.2, f"touched the building at {pos}"
    return pos


def test_a_lagging_vehicle_told_to_descend_over_a_corner_never_touches_the_building() -> None:
    """reports/fidelity default-v3, episode 5: vehicle 1, 0.27 u above the corner of a 1.59 u
    building and drifting along it, was told down; the keep-out shifted it sideways by 0.14 u/s
    and let it descend at 1 u/s, the quadrotor lagged the shift and clipped the corner.
    Replayed here with a first-order velocity lag (tau 0.5 s, as the world's) and the policy
    asking for down every period: it never comes within the UAV radius (0.2 u) of the building."""
    building = np.array([-3.5, -3.5, 0.0, -2.5, -2.5, 1.59])
    pos, vel = np.array([-2.29, -2.91, 1.86]), np.array([-0.16, 0.6, -0.28])
    fly_lagging_past(building, pos, vel, np.array([0.0, 1.0, 0.0]), want=(0, 0, -1))  # it was flying +y


def test_a_lagging_vehicle_flying_at_a_side_face_slides_past_without_touching() -> None:
    """reports/fidelity default-v3, episode 10: vehicle 3, low beside a building's west face
    and 0.22 u inside the margin of its south face, was told east (+x, into the building); the
    keep-out shifted it south while it flew on east at 1 u/s, and the lagging quadrotor
    touched the face. Replayed with a lag of 0.5 s and the policy asking for east every period."""
    building = np.array([-2.5, -1.5, 0.0, -1.5, -0.5, 1.17])
    pos = fly_lagging_past(building, np.array([-2.82, -1.53, 0.51]), np.zeros(3), np.zeros(3), want=(1, 0, 0))
    assert pos[0] > -1.5  # and it got past, east of the building


def test_a_vehicle_carried_into_a_margin_by_its_momentum_does_not_descend_into_it() -> None:
    """reports/fidelity default-maac (first run), episode 23: vehicle 2, flying +y at 1 u/s
    towards a building's south face 0.13 u short of its margin and 0.13 u above its grown roof,
    was told down; the keep-out shifted it back by 0.28 u/s and let it descend, and its
    momentum carried it into the margin while it came down."""
    building = np.array([0.5, 2.5, 0.0, 1.5, 3.5, 1.89])
    fly_lagging_past(
        building,
        np.array([1.17, 2.12, 2.27]),
        np.array([0.0, 1.0, 0.0]),
        np.array([0.0, 1.0, 0.0]),
        want=(0, 0, -1),
    )


def test_a_descent_onto_a_roof_still_becomes_hover() -> None:
    building = (-1.5, 4.5, 0.0, -0.5, 5.5, 1.23)
    out = check((-1.0, 5.0, 2.0), (0, 0, -1), buildings=building, cfg=DEFAULTS)
    assert out.interventions == ("keepout",)
    np.testing.assert_allclose(out.vel, 0)


# -- separation ---------------------------------------------------------------------------------------


def test_separation_refuses_a_move_that_ends_too_close() -> None:
    out = check((0, 0, 4), (1, 0, 0), prev=(1, 0, 0), peers=[(1.2, 0, 4)], own_vel=np.array([1.0, 0, 0]))
    assert out.interventions == ("separation",)
    np.testing.assert_allclose(out.vel, 0)  # straight at the peer: nothing left to slide on
    far = check((0, 0, 4), (1, 0, 0), prev=(1, 0, 0), peers=[(2.5, 0, 4)], own_vel=np.array([1.0, 0, 0]))
    assert far.interventions == ()  # stops 1.0 u ahead (0.25 s reaction, 0.5 s move, 0.25 u braking)
    passing = check((0, 0, 4), (1, 0, 0), prev=(1, 0, 0), peers=[(0.5, 1.5, 4)])  # closest 1.5 u, sideways
    assert passing.interventions == ()


def test_separation_accounts_for_the_peer_moving() -> None:
    """2.6 u apart, we at rest: alone our move stops 0.5 u ahead (fine); a peer coming at 1 u/s
    that holds its velocity for its next period stops 1.0 u closer: 1.1 u apart, still fine;
    at 2.0 u the same peer makes it 0.5 u: refused."""
    towards = np.array([[-1.0, 0, 0]])
    assert check((0, 0, 4), (1, 0, 0), peers=[(2.6, 0, 4)], peer_vel=towards).interventions == ()
    assert check((0, 0, 4), (1, 0, 0), peers=[(2.0, 0, 4)]).interventions == ()
    assert check((0, 0, 4), (1, 0, 0), peers=[(2.0, 0, 4)], peer_vel=towards).interventions == ("separation",)


def test_two_vehicles_flying_head_on_stop_before_contact() -> None:
    for speed in (1.0, 1.5):
        end, d_min, hits = fly([(-3, 0, 4), (3, 0, 4)], [const((speed, 0, 0)), const((-speed, 0, 0))], 16)
        assert "separation" in hits[0] and "separation" in hits[1]
        assert d_min > CONTACT_U + 0.5, (speed, d_min)
        assert end[0, 0] < end[1, 0]  # neither pushed through the other


def test_two_vehicles_slightly_off_head_on_slide_around_each_other() -> None:
    end, d_min, hits = fly([(-3, 0, 4), (3, 0.05, 4)], [const((1, 0, 0)), const((-1, 0, 0))], 16)
    assert "separation" in hits[0] and "separation" in hits[1]
    assert d_min > CONTACT_U + 0.5
    assert end[0, 0] > 1.5 and end[1, 0] < -1.5  # both got past


def test_a_vehicle_chasing_a_hovering_peer_stops_short_of_it() -> None:
    end, d_min, hits = fly([(0, 0, 4), (4, 0, 4)], [const((1.5, 0, 0)), const((0, 0, 0))], 12)
    assert "separation" in hits[0]
    assert d_min > CONTACT_U + 0.3 and end[0, 0] < end[1, 0]


def test_a_move_towards_a_peer_is_judged_as_if_the_vehicle_answered_at_once() -> None:
    """Drifting away from a hovering peer 1.2 u off at 0.2 u/s, told to fly at it at 1 u/s, with
    ArduCopter's braking model: kept 0.65 s at -0.2 u/s first, the move stops 1.12 u from the
    peer (allowed by the model alone); answered at once, as a tuned vehicle does, 0.99 u: refused.
    From 1.3 u it stops 1.09 u off either way: allowed."""
    drifting = np.array([-0.2, 0.0, 0.0])
    near = check(
        (0, 0, 4), (1, 0, 0), prev=drifting, peers=[(1.2, 0, 4)], own_vel=drifting, cfg=SafetyConfig()
    )
    assert near.interventions == ("separation",)
    np.testing.assert_allclose(near.vel, 0)
    far = check(
        (0, 0, 4), (1, 0, 0), prev=drifting, peers=[(1.3, 0, 4)], own_vel=drifting, cfg=SafetyConfig()
    )
    assert far.interventions == ()


def test_two_vehicles_inside_the_floor_back_off_from_each_other() -> None:
    """0.36 u apart (ardupilot-json-paper-maac-keepout episode 4), both told to hover: the rule
    that only refuses moves left them there; now each backs off until they are
    ``close_separation_u`` apart, and no farther than the limit. A pair in staging, allowed the
    0.3 u between its spawn points, is left alone."""
    end, d_min, hits = fly([(0, 0, 4), (0.36, 0, 4)], [const((0, 0, 0))] * 2, 6)
    gap = float(np.linalg.norm(end[0] - end[1]))
    assert CFG.close_separation_u <= gap < CFG.min_separation_u, gap
    assert "separation" in hits[0] and "separation" in hits[1]
    assert d_min > CONTACT_U - 0.05
    staging = check((0, 0, 4), (0, 0, 0), peers=[(0.36, 0, 4)], separation_u=np.array([0.3]))
    assert staging.interventions == ()
    np.testing.assert_allclose(staging.vel, 0)


def test_a_move_towards_a_peer_at_an_angle_slides_past_it() -> None:
    """Hovering 0.9 u from a hovering peer, told to fly at it at 45 degrees: the component towards
    the peer is dropped, the sideways rest flown."""
    out = check((0, 0, 4), (np.sqrt(0.5), np.sqrt(0.5), 0), peers=[(0.9, 0, 4)])
    assert out.interventions == ("separation",)
    assert out.vel[0] == pytest.approx(0.0, abs=1e-6) and out.vel[1] == pytest.approx(np.sqrt(0.5), rel=1e-5)


@settings(max_examples=150, deadline=None)
@given(
    gap=st.floats(0.45, 3.0),
    direction=st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1)).filter(
        lambda d: np.linalg.norm(d) > 0.1
    ),
    away_speed=st.floats(0.1, 1.5),
    own_speed=st.floats(0.0, 1.5),
    peer_speed=st.floats(0.0, 1.5),
    peer_side=st.floats(-1.5, 1.5),
)
def test_separating_vehicles_are_never_blocked(
    gap, direction, away_speed, own_speed, peer_speed, peer_side
) -> None:
    """Moving straight away from a peer (already moving away or at rest) is never refused, whatever
    the peer does as long as it does not come at us: holding still, moving away or sideways.
    Inside ``close_separation_u`` the move is sped up, never slowed (the back-off)."""
    n = np.array(direction) / np.linalg.norm(direction)
    side = np.cross(n, (0.0, 0.0, 1.0) if abs(n[2]) < 0.9 else (1.0, 0.0, 0.0))
    side /= np.linalg.norm(side)
    pos = np.array([0.0, 0.0, 5.0])
    peer = pos + gap * n
    out = check(
        pos, -away_speed * n, prev=-own_speed * n, peers=[peer], own_vel=-own_speed * n,
        peer_vel=(peer_speed * n + peer_side * side)[None], cfg=SafetyConfig(max_accel_u_per_s2=100.0, **EMULATION),
    )  # fmt: skip
    assert float(out.vel @ -n) >= away_speed * (1 - 1e-5) - 1e-6
    if gap >= CFG.close_separation_u:
        assert "separation" not in out.interventions


def test_the_reported_deadlock_gets_unstuck() -> None:
    """reports/fidelity, ferry5 episode 4 with the old rule: the ferry (descending to its cruise
    height) hovered 1.03 u above a climbing peer for the whole episode, each one's move refused
    because it closed on the other. Now both slide past and reach their heights, never near contact."""

    def down(p):
        return (0, 0, -1.0) if p[2] > 3.0 else (0, 0, 0)

    def up(p):
        return (0, 0, 1.0) if p[2] < 6.0 else (0, 0, 0)

    for ferry, climber in (
        ((0.54, 0.27, 4.98), (0.87, 1.16, 4.58)),
        ((-1.31, -0.49, 4.61), (-1.91, -0.3, 4.3)),
    ):
        end, d_min, hits = fly([ferry, climber], [down, up], 30)
        assert "separation" in hits[0] + hits[1]
        assert end[0, 2] < 3.2 and end[1, 2] > 5.8, end
        assert d_min > CONTACT_U + 0.2


def test_the_big_box_partner_gets_the_smaller_limit() -> None:
    """A pair carrying a big box 1.2 u apart may close to 0.95 u (0.7 u if the partner mirrors
    us); a stranger at the same distance may not."""
    args = dict(peers=[(1.2, 0, 4)], own_vel=np.zeros(3))
    assert check((0, 0, 4), (0.5, 0, 0), **args).interventions == ("separation",)
    assert check((0, 0, 4), (0.5, 0, 0), partner=np.array([True]), **args).interventions == ()
    touching = check((0, 0, 4), (1, 0, 0), prev=(1, 0, 0), peers=[(0.7, 0, 4)], partner=np.array([True]))
    assert touching.interventions == ("separation",)  # but not into contact


def payload(cargo, dest=None):
    return SimpleNamespace(cargo=cargo, dest_enu_u=dest)


def test_big_box_partners_from_the_snapshot_payloads() -> None:
    pad_a, pad_b = (3.0, 3.0, 0.0), (-2.0, 1.0, 0.0)
    payloads = {
        0: payload(2, pad_a),
        1: payload(2, pad_a),
        2: payload(2, pad_b),
        3: payload(1, pad_a),
        4: payload(0),
    }
    ids = np.array([1, 2, 3, 4])
    np.testing.assert_array_equal(
        big_box_partners(0, payloads, ids), [True, False, False, False]
    )  # lifted pair
    free = big_box_partners(4, payloads, np.array([0, 1, 2, 3]))
    np.testing.assert_array_equal(free, [False, False, True, False])  # 2 waits alone for a partner
    assert not big_box_partners(3, payloads, np.array([0, 1, 2, 4])).any()  # a small box has no partner
    assert big_box_partners(0, {}, np.array([1])).tolist() == [False]


# -- helpers -----------------------------------------------------------------------------------------


def test_penetration_sign() -> None:
    boxes = np.array([[0, 0, 0, 2, 2, 2.0]])
    assert penetration(np.array([1, 1, 1.0]), boxes)[0] == pytest.approx(1.0)
    assert penetration(np.array([3, 1, 1.0]), boxes)[0] < 0


def test_fence_that_leaves_no_room_is_refused() -> None:
    with pytest.raises(ValueError, match="no room"):
        Fence.from_world(1.0, 10.0, 1.0)


def test_braking_model_settings_are_checked() -> None:
    with pytest.raises(FlightlinkConfigError, match="safety.brake_accel_u_per_s2: must be positive"):
        config_from_dict({"safety": {"brake_accel_u_per_s2": 0}})
    with pytest.raises(FlightlinkConfigError, match="safety.reaction_s: must be >= 0"):
        config_from_dict({"safety": {"reaction_s": -0.1}})
    with pytest.raises(FlightlinkConfigError, match="separation_lookahead_s: unknown field"):
        config_from_dict({"safety": {"separation_lookahead_s": 0.5}})  # the old rule's setting is gone


def test_the_braking_model_follows_the_autopilot() -> None:
    assert config_from_dict({}).safety == SafetyConfig()  # ArduCopter's response, the default
    px4 = config_from_dict({"link": {"autopilot": "px4"}}).safety
    assert (px4.reaction_s, px4.brake_accel_u_per_s2, px4.reaction_z_s, px4.brake_accel_z_u_per_s2) == (
        0.6,
        0.9,
        0.35,
        2.0,
    )  # PX4's measured stops (tests/flightlink/test_safety_px4.py)
    own = config_from_dict({"link": {"autopilot": "px4"}, "safety": {"reaction_s": 0.4}}).safety
    assert own.reaction_s == 0.4 and own.brake_accel_u_per_s2 == 0.9  # the fleet file wins, key by key
    with pytest.raises(FlightlinkConfigError, match="safety.brake_accel_z_u_per_s2: must be positive"):
        config_from_dict({"safety": {"brake_accel_z_u_per_s2": 0}})


# -- real ArduCopter's response --------------------------------------------------------------------------


class ArduCopterResponse:
    """ArduCopter 4.7 SITL's GUIDED velocity response (its own quad model), per axis: the velocity
    target is shaped with an acceleration limit and a jerk limit and the vehicle follows it with
    a first-order lag; descents are limited to WPNAV_SPEED_DN (1.5 m/s = 0.75 u/s).

    Horizontal 1.67 u/s^2, 2.5 u/s^3 (PSC_JERK_XY 5 m/s^3), lag 0.33 s; vertical 0.5 u/s^2
    (WPNAV_ACCEL_Z 1 m/s^2), 2.5 u/s^3, 0.05 s. These reproduce the stops measured on the real
    binary (docs/sim_bridge.md): 0.39, 0.93, 1.63 u from 0.5, 1, 1.5 u/s level; 0.33, 0.65 u
    from 0.5, 0.75 u/s vertically (the model here: 0.38, 0.94, 1.64; 0.32, 0.66)."""

    ACCEL, JERK, LAG_S = np.array([1.67, 1.67, 0.5]), np.array([2.5, 2.5, 2.5]), np.array([0.33, 0.33, 0.05])
    DESCENT = 0.75
    DT = 0.01

    def __init__(self, pos, vel) -> None:
        self.pos, self.vel = np.array(pos, float), np.array(vel, float)
        self.target, self.accel = self.vel.copy(), np.zeros(3)

    def step(self, cmd: np.ndarray) -> None:
        cmd = np.array(cmd, float)
        cmd[2] = max(cmd[2], -self.DESCENT)
        err = cmd - self.target
        # the acceleration that jerk can still bring to 0 exactly as the error closes
        want = np.sign(err) * np.minimum(self.ACCEL, np.sqrt(2.0 * self.JERK * np.abs(err)))
        self.accel += np.clip(want - self.accel, -self.JERK * self.DT, self.JERK * self.DT)
        self.target += self.accel * self.DT
        self.vel += (self.target - self.vel) * self.DT / self.LAG_S
        self.pos += self.vel * self.DT


class TunedArduCopterResponse(ArduCopterResponse):
    """ArduCopter with the launcher's velocity-response tuning (sitl.ARDUPILOT_TRACKING: WPNAV_ACCEL
    and WPNAV_ACCEL_Z 5 m/s^2, PSC_JERK_XY and PSC_JERK_Z 30 m/s^3, WPNAV_SPEED_DN 2.5 m/s), with
    a shorter lag: it stops a level motion well within the braking model's reaction time."""

    ACCEL, JERK, LAG_S = np.array([2.5, 2.5, 2.5]), np.array([15.0, 15.0, 15.0]), np.array([0.15, 0.15, 0.05])
    DESCENT = 1.25


def clearance(pos: np.ndarray, building: np.ndarray) -> float:
    """Distance from a point to a box, u (0 inside)."""
    return float(np.linalg.norm(np.maximum(np.maximum(building[:3] - pos, pos - building[3:]), 0.0)))


def test_the_arducopter_response_reproduces_the_measured_stops() -> None:
    for v, measured in ((0.5, 0.39), (1.0, 0.93), (1.5, 1.63)):
        copter = ArduCopterResponse((0, 0, 4), (v, 0, 0))
        for _ in range(600):
            copter.step(np.zeros(3))
        assert copter.pos[0] == pytest.approx(measured, abs=0.04)
        braking = stop_point(np.zeros(3), np.array([v, 0, 0]), np.array([v, 0, 0]), 0.0, SafetyConfig())
        assert braking[0] >= measured - 0.01  # flightlink's model of the stop is not shorter
    copter = ArduCopterResponse((0, 0, 4), (0, 0, -0.75))
    for _ in range(600):
        copter.step(np.zeros(3))
    assert 4.0 - copter.pos[2] == pytest.approx(0.65, abs=0.04)
    down = np.array([0, 0, -0.75])
    assert stop_point(np.zeros(3), down, down, 0.0, SafetyConfig())[2] <= -0.65


def test_an_arducopter_flown_at_a_building_stops_clear_of_it() -> None:
    """reports/fidelity, ardupilot-default episode 1 and ardupilot-paper-maac episode 1: a building
    contact on real ArduCopter that the kinematic run did not have. The keep-out rule braked on
    the emulation's model (2 u/s^2 after 0.25 s), which ArduCopter's jerk-limited response does
    not follow: a vehicle flown at a wall ran through the 0.25 u margin into the building.
    flightlink's default model (ArduCopter's measured stops) keeps it clear, level and from above;
    at 1.5 u/s its stopping point lies past the building, so the keep-out rule tests the path."""
    side = np.array([2.0, -0.5, 0.0, 3.0, 0.5, 2.0])
    old = SafetyConfig(**EMULATION)
    assert (
        closest_approach(ArduCopterResponse((0, 0, 1), (1.0, 0, 0)), side, (1.0, 0, 0), old) < 0.2
    )  # the contact
    assert (
        closest_approach(ArduCopterResponse((0, 0, 1), (1.0, 0, 0)), side, (1.0, 0, 0), SafetyConfig()) > 0.2
    )
    fast = closest_approach(ArduCopterResponse((-2, 0, 1), (1.5, 0, 0)), side, (1.5, 0, 0), SafetyConfig())
    assert fast > 0.2  # its stopping point lies beyond the building: the path through it is refused
    roof = np.array([-0.5, -0.5, 0.0, 0.5, 0.5, 1.2])
    assert (
        closest_approach(ArduCopterResponse((0, 0, 3.5), (0, 0, -0.75)), roof, (0, 0, -1), SafetyConfig())
        > 0.2
    )


def test_an_arducopter_descending_while_told_to_fly_level_does_not_sink_into_a_building() -> None:
    """reports/fidelity, ardupilot-paper-maac (10 episodes with ArduCopter's braking model),
    episode 2: vehicle 3, 0.43 u above a roof's grown top and 0.35 u short of its west face,
    still descending at about 0.5 u/s, was told east (level) onto the roof. The keep-out rule
    took it as level at once after the reaction time, ArduCopter went on down while it flew
    east, and touched the building. The model brakes a vehicle faster than its command from its
    own velocity, so the move is refused until the descent has stopped."""
    building = np.array([3.5, -4.5, 0.0, 4.5, -3.5, 1.37])
    assert (
        closest_approach(
            ArduCopterResponse((3.15, -3.55, 1.8), (0, 0, -0.5)), building, (1, 0, 0), SafetyConfig(), 8
        )
        > 0.2
    )
    braking = stop_point(np.zeros(3), np.array([0, 0, -0.5]), np.zeros(3), 0.5, SafetyConfig())
    assert braking[2] == pytest.approx(-0.1 - 0.25)  # 0.2 s at 0.5 u/s, then 0.5^2 / (2 x 0.5)


def test_a_move_slid_past_a_peer_below_is_not_refused_with_arducopters_response() -> None:
    """The staging of an ardupilot-default run: vehicle 3, 0.74 u above and beside vehicle 0
    (hovering at its spawn point), told down and south past it to its own. Slid sideways of the
    peer the move was still refused, for good, while the separation tracks started the vertical
    part of the move 0.45 s before the horizontal one (ArduCopter's shorter vertical reaction):
    the track first closed in. The tracks use one reaction time, so the slid move is flown."""
    peers = np.array([[0.64, -0.1, 2.28], [1.56, 0.45, 2.02], [-1.37, -0.31, 1.76], [-1.68, -1.68, 2.43]])
    out = check(
        (0.99, 0.01, 2.92), (0.34, -0.82, -0.47), peers=peers, cfg=SafetyConfig(), own_vel=np.zeros(3)
    )
    assert out.interventions == ("separation",)
    assert np.linalg.norm(out.vel) > 0.5  # slid past, not hover


ROOF = np.array([3.5, -4.5, 0.0, 4.5, -3.5, 1.37])
"""The roof of ardupilot-paper-maac episode 2's encounters (reports/fidelity, "Real ArduCopter SITL")."""


def test_a_vehicle_sinking_beside_a_roof_edge_keeps_its_clearance() -> None:
    """The keep-out rule compares clearances to the building itself, not depths into its grown box.
    A vehicle 0.22 u beside a roof edge and 0.22 u above it (0.31 u from the edge) is inside the
    grown box by 0.03 u, and so is a point 0.22 u above the roof: by depth, flying over the roof
    is no deeper than braking and was allowed, though it halves the air between the UAV (radius
    0.2 u) and the roof. By clearance it is refused; along the wall or away it is not."""
    here = np.array([3.5 - 0.22, -4.0, 1.37 + 0.22])
    over = check(here, (0.5, 0, 0), buildings=ROOF, cfg=SafetyConfig(), own_vel=np.zeros(3))
    assert "keepout" in over.interventions and over.vel[0] <= 0.0
    along = check(here, (0, 0.5, 0), buildings=ROOF, cfg=SafetyConfig(), own_vel=np.zeros(3))
    assert along.interventions == ()
    up = check(here, (0, 0, 0.5), buildings=ROOF, cfg=SafetyConfig(), own_vel=np.zeros(3))
    assert up.interventions == ()


def test_an_arducopter_sinking_beside_a_roof_edge_is_not_let_onto_the_roof() -> None:
    """ardupilot-paper-maac episode 2 (6 building contacts, kinematic 0; ardupilot-default episode 4
    likewise): a vehicle sinking at 0.5 u/s beside a roof edge while it flew at it, its momentum
    taking it into the corner of the margin whatever it did, was then let fly onto the roof
    (by depth into the grown box, over the roof was no deeper than over the edge) and touched it.
    Replayed with ArduCopter's measured response; compared by clearance it stays off the roof."""
    start, vel = (2.816, -4.0, 2.021), (0.63, -0.29, -0.53)
    assert (
        closest_approach(ArduCopterResponse(start, vel), ROOF, (0, 0, 0), SafetyConfig(), 8) > 0.2
    )  # braking is clear
    assert (
        closest_approach(ArduCopterResponse(start, vel), ROOF, (1.41, 0.06, -0.35), SafetyConfig(), 8) > 0.2
    )


def test_an_arducopter_drifting_back_is_not_taken_as_slow_to_start_at_a_roof() -> None:
    """A vehicle drifting back at 0.02 u/s, told at the roof at 1.4 u/s, was taken to reverse at the
    braking deceleration (its stop 0.4 u on), one at rest to be at the command at once (1.4 u on):
    ArduCopter stopped 0.6 u on and touched the roof. A reversal now slows down to rest and is
    then at the command at once, as from rest."""
    drifting = stop_point(np.zeros(3), np.array([-0.02, 0, 0]), np.array([1.4, 0, 0]), 0.5, SafetyConfig())
    at_rest = stop_point(np.zeros(3), np.zeros(3), np.array([1.4, 0, 0]), 0.5, SafetyConfig())
    assert drifting[0] == pytest.approx(at_rest[0], abs=0.05)
    start, vel = (2.79, -4.0, 1.596), (-0.02, 0.08, -0.07)
    assert (
        closest_approach(ArduCopterResponse(start, vel), ROOF, (1.44, -0.35, -0.28), SafetyConfig(), 8) > 0.2
    )


def test_an_arducopter_carried_into_the_margin_over_a_roof_climbs_out_of_it() -> None:
    """ardupilot-paper-maac episode 6, flown with the clearance rule (3 building contacts, kinematic 0):
    vehicle 1 flew east at 1 u/s, 0.17 u above a roof's height, at the roof's west face; braking
    could not keep it out of the margin, so flying on was no closer than braking, and once over
    the roof flying level kept its clearance: it flew 1.4 u over the roof 0.17 u above it (the UAV's
    radius is 0.2 u). Inside a margin the move now gets the speed away from the building that
    leaves it within one period, as ArduPilot's simple avoidance backs away (AVOID_BACKUP_SPD)."""
    roof = np.array([-4.5, 0.5, 0.0, -3.5, 1.5, 1.26])
    copter = ArduCopterResponse((-5.5, 0.97, 1.43), (1.0, 0, 0))
    cmd, in_contact_s, over_roof = np.array([1.0, 0, 0]), 0.0, []
    for _ in range(8):
        out = check_move(
            copter.pos, np.array([1.0, 0, 0]), cmd, 0.5, 0.5, FENCE, roof[None], NO_PEERS, SafetyConfig(),
            own_vel=copter.vel.copy(),
        )  # fmt: skip
        cmd = out.vel.astype(float)
        for _ in range(50):
            copter.step(cmd)
            in_contact_s += ArduCopterResponse.DT * (clearance(copter.pos, roof) < 0.2)
        if roof[0] < copter.pos[0] < roof[3]:
            over_roof.append(copter.pos[2] - roof[5])
    assert in_contact_s < 0.5  # flying on level: 1.6 s
    assert over_roof[-1] > SafetyConfig().keepout_margin_u  # out of the margin before the far edge


def path_clearance(pos, vel, cmd, horizon_s, cfg) -> float:
    return float(closest_on_path(pos, vel, cmd, ROOF[None], horizon_s, cfg)[0][0])


@settings(max_examples=300, deadline=None)
@given(
    pos=st.tuples(
        st.floats(2.9, 3.9), st.floats(-4.5, -3.5), st.floats(0.8, 1.9)
    ),  # about the west roof edge
    vel=st.tuples(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), st.floats(-0.75, 0.75)),
    want=st.tuples(st.floats(-1.5, 1.5), st.floats(-1.5, 1.5), st.floats(-1.5, 1.5)),
    emulation=st.booleans(),
)
@example(pos=(3.28, -4.0, 1.59), vel=(0.0, 0.0, 0.0), want=(0.5, 0.0, 0.0), emulation=False)  # over the edge
@example(
    pos=(3.4375, -4.21875, 1.0), vel=(1.0, 1.0, 0.0), want=(0.0, 0.0, 0.0), emulation=True
)  # momentum in
@example(
    pos=(3.375, -4.0, 1.0), vel=(0.5, 1.0, 0.0), want=(0.0, 0.0, 0.0), emulation=False
)  # backing out takes part of the braking along the wall
def test_no_allowed_move_brings_the_path_closer_to_a_building(pos, vel, want, emulation) -> None:
    """Whatever the state and the policy's move, the move flightlink lets through has a path to its
    stopping point that stays out of the keep-out margin, or comes no closer to the building
    than braking now (for ArduCopter's and the emulation's braking models; the vehicle about a
    roof edge, where the margin's faces meet)."""
    cfg = SafetyConfig(**EMULATION) if emulation else SafetyConfig()
    pos, vel = np.array(pos), np.array(vel)
    if penetration(pos, ROOF[None])[0] > 0.0:
        return  # inside the building: nothing to keep out of
    out = check(pos, want, prev=vel, buildings=ROOF, cfg=cfg, own_vel=vel).vel.astype(float)
    if not np.any(out):
        return  # hover: braking now
    braking = path_clearance(pos, vel, np.zeros(3), 0.0, cfg)
    # both paths are sampled (PATH_SAMPLES points): a move that brakes as hard as braking may find its
    # closest sample a few mm off braking's (1.5 mm, carried 0.33 u in by its momentum either way)
    assert path_clearance(pos, vel, out, 0.5, cfg) >= min(cfg.keepout_margin_u, braking) - 5e-3


def test_a_vehicle_between_two_parked_peers_slides_past_both() -> None:
    """Staging between two parked peers both inside the limit (ardupilot-default-backup, before
    episode 2): dropping the component towards one peer, then towards the other, heads back
    towards the first, and the move was hover for good. The slid move heads towards neither."""
    pos, target = np.array((0.058, -0.632, 2.339)), np.array((1.14, 0.145, 2.031))
    peers = np.array(((0.103, -1.128, 2.928), (0.188, -0.093, 2.094)))  # 0.77 u and 0.61 u away
    want = (target - pos) / np.linalg.norm(target - pos)
    out = check(
        pos, want, peers=peers, cfg=SafetyConfig(), separation_u=np.array((1.0, 0.94)), own_vel=np.zeros(3)
    )
    assert out.interventions == ("separation",)
    assert np.linalg.norm(out.vel) > 0.3
    towards = (peers - pos) / np.linalg.norm(peers - pos, axis=1, keepdims=True)
    assert np.all(towards @ out.vel <= 1e-6)
    assert out.vel @ want > 0.0  # still on its way


WALL = np.array([0.5, -2.5, 0.0, 1.5, -1.5, 1.60236886])
"""ardupilot-json-paper-maac-tuned episode 2's building at (1, -2), u, as the world server sent it."""


def test_a_descent_beside_a_wall_may_not_rely_on_momentum_carrying_the_vehicle_away() -> None:
    """ardupilot-json-paper-maac-tuned episode 2 (1 building contact, kinematic 0): vehicle 0,
    0.08 u west of the wall's line and 0.32 u short of its south end, 0.55 u above its roof,
    moving west at 0.69 u/s and north at 0.41 u/s, was told to descend. By the braking model its
    westward momentum would carry it 0.6 u clear before it got down, so the move was let through;
    the tuned vehicle stopped moving west within 0.5 s, went on north, and came down 0.15 u from
    the wall. The move is now judged also with each level axis answering the command at once."""
    pos, vel = np.array([0.42312, -2.81908, 2.15294]), np.array([-0.68977, 0.40874, 0.09960])
    out = check(pos, (0, 0, -1), prev=(0, 1, 0), buildings=WALL, cfg=SafetyConfig(), own_vel=vel)
    assert "keepout" in out.interventions and out.vel[2] >= 0.0  # not down beside the wall
    away = check(pos, (-1, 0, 0), prev=(0, 1, 0), buildings=WALL, cfg=SafetyConfig(), own_vel=vel)
    assert away.interventions == ()  # on west, away from it: free
    for response in (TunedArduCopterResponse, ArduCopterResponse):
        copter = response(pos, vel)
        copter.target = np.array([0.0, 1.0, 0.0])  # its last command, north
        assert closest_approach(copter, WALL, (0, 0, -1), SafetyConfig(), 4) > SafetyConfig().keepout_margin_u


def test_a_move_out_of_a_margin_never_approaches_a_wall_faster_than_the_policy_asked() -> None:
    """A paper-world flight over the JSON backend on d1d8eed, episode 2 (1 building contact,
    kinematic 0): vehicle 3, 1.6 u east of the wall, below its roof, drifting north at 0.52 u/s,
    was told west at 1 u/s. Refused (stopping its northward drift at once, it would stop 0.17 u
    from the wall), the move was replaced by the fastest one whose stop the braking model puts
    at the margin: 1.45 u/s west, since the model keeps the present velocity, about 0, for the
    reaction time. Two periods later the vehicle was too fast to stop and reached the wall
    0.07 u away. The approach is now also bounded as if the vehicle answered it at once.

    The first assertion is the one the old rule fails. The response models drift north out of
    the wall's reach before they get there, so the flown check only guards the new rule."""
    pos, vel = np.array([3.12802, -1.57675, 0.90683]), np.array([0.04, 0.52, 0.07])
    out = check(pos, (-1, 0, 0), buildings=WALL, cfg=SafetyConfig(), own_vel=vel)
    assert "keepout" in out.interventions and -1.0 <= out.vel[0] < 0.0  # slower than asked, not faster
    for response in (TunedArduCopterResponse, ArduCopterResponse):
        copter = response(pos, vel)
        copter.target = vel.copy()
        assert (
            closest_approach(copter, WALL, (-1, 0, 0), SafetyConfig(), 8)
            > SafetyConfig().keepout_margin_u - 0.02
        )


ROOF_CORNER = np.array([3.5, -4.5, 0.0, 4.5, -3.5, 1.37031859])
"""ardupilot-json-paper-maac-backoff episode 2's building at (4, -4), u, as the world server sent it."""


def test_a_move_out_of_a_margin_from_inside_never_turns_back_towards_the_building() -> None:
    """ardupilot-json-paper-maac-backoff episode 2 (1 building contact, kinematic 0): vehicle 3,
    at the grown corner of a roof (0.06 u west and 0.22 u south of its edges, level with the
    margin's top), moving away south at 0.82 u/s, was told to descend. The correction out of the
    margin by its south face found that even full speed north stops south of the face (the
    braking model keeps the momentum for the reaction time) and sent it north at 1.31 u/s; the
    tuned vehicle turned at once and flew into the wall below the roof. From inside the grown
    box the shift now never heads back towards the building.

    The first assertion is the one the old rule fails: the response models here keep more of
    the southward momentum than the flown vehicle did and stay 0.34 u clear under either rule,
    so the flown check only guards the new one."""
    pos, vel = np.array([3.43898, -4.72219, 1.61859]), np.array([0.12, -0.82, -0.02])
    out = check(pos, (0, 0, -1), prev=(1, 0, 0), buildings=ROOF_CORNER, cfg=SafetyConfig(), own_vel=vel)
    assert "keepout" in out.interventions and out.vel[1] <= 0.0  # not back north, towards the wall
    for response in (TunedArduCopterResponse, ArduCopterResponse):
        copter = response(pos, vel)
        copter.target = vel.copy()
        assert closest_approach(copter, ROOF_CORNER, (0, 0, -1), SafetyConfig(), 6) > CONTACT_U / 2


def test_a_move_out_of_a_margin_from_inside_gets_out_even_if_the_vehicle_answers_at_once() -> None:
    """ardupilot-json-paper-maac-corner episode 2 (1 building contact, kinematic 0): vehicle 3,
    inside the grown box of a roof 0.15 u above it and 0.24 u east of its edge, drifting south
    (out) at 0.37 u/s, was told west, over the roof. The correction shifted it out by the south
    face, but by the braking model the drift alone carried the stop out, so it asked 0.05 u/s
    south and flew the west move on; the tuned vehicle stopped drifting at once and flew west
    along the roof's edge 0.15 u above it, grazing it. Now the shift reaches the face also if
    the vehicle answers it at once, and the move does not head over the roof until it is out.

    The first assertion is the one the old rule fails; the flown check guards the new rule."""
    pos, vel = np.array([1.736, -2.451, 1.747]), np.array([0.04, -0.37, 0.0])
    out = check(pos, (-1, 0, 0), buildings=WALL, cfg=SafetyConfig(), own_vel=vel)
    assert "keepout" in out.interventions and out.vel[0] == 0.0 and out.vel[1] < -0.2  # out south first
    for response in (TunedArduCopterResponse, ArduCopterResponse):
        copter = response(pos, vel)
        copter.target = vel.copy()
        assert closest_approach(copter, WALL, (-1, 0, 0), SafetyConfig(), 6) > CONTACT_U / 2
