"""The safety layer: each rule triggered on purpose, and left alone when the move is safe."""

from __future__ import annotations

import numpy as np
import pytest

from flightlink.config import SafetyConfig
from flightlink.safety import Fence, check_move, closest_approach, penetration

CFG = SafetyConfig(max_speed_u_per_s=1.5, max_accel_u_per_s2=4.0, min_separation_u=1.0, keepout_margin_u=0.5)
FENCE = Fence.from_world(half_extent_u=6.5, ceiling_u=10.0, margin_u=0.5)
NO_BUILDINGS = np.zeros((0, 6))
NO_PEERS = np.zeros((0, 3))


def check(pos, vel, prev=(0, 0, 0), buildings=NO_BUILDINGS, peers=NO_PEERS, cfg=CFG, elapsed=0.5):
    return check_move(
        np.array(pos, float), np.array(vel, float), np.array(prev, float), elapsed, 0.5, FENCE,
        np.array(buildings, float).reshape(-1, 6), np.array(peers, float).reshape(-1, 3), cfg,
    )  # fmt: skip


def test_a_safe_move_passes_unchanged() -> None:
    out = check((0, 0, 4), (1, 0, 0))
    assert out.interventions == ()
    np.testing.assert_allclose(out.vel, (1, 0, 0))


def test_geofence_clamps_the_target_into_the_world_box() -> None:
    out = check((5.8, 0, 4), (1, 0, 0))  # target 6.3 > 6.0
    assert out.interventions == ("geofence",)
    assert 5.8 + out.vel[0] * 0.5 == pytest.approx(6.0, abs=1e-6)
    low = check((0, 0, 0.6), (0, 0, -1))  # ground margin 0.5
    assert "geofence" in low.interventions and low.vel[2] == pytest.approx(-0.2, abs=1e-6)


def test_geofence_pulls_a_vehicle_back_in() -> None:
    out = check((0, 0, 9.8), (0, 0, 0), prev=(0, 0, 0))  # above ceiling - margin = 9.5, hovering
    assert out.interventions[0] == "geofence" and out.vel[2] < 0


def test_keepout_turns_a_move_into_a_building_into_hover() -> None:
    building = (2, -0.5, 0, 3, 0.5, 2)  # grown by 0.5: x from 1.5
    out = check((0.8, 0, 1), (1.5, 0, 0), prev=(1.5, 0, 0), buildings=building)  # target 1.55
    assert "keepout" in out.interventions
    np.testing.assert_allclose(out.vel, 0, atol=1e-6)
    away = check((1.7, 0, 1), (-1, 0, 0), prev=(-1, 0, 0), buildings=building)  # inside, leaving
    assert away.interventions == ()
    over = check((2.5, 0, 3.0), (1, 0, 0), prev=(1, 0, 0), buildings=building)  # above the top + margin
    assert over.interventions == ()


def test_separation_turns_a_closing_move_into_hover() -> None:
    out = check((0, 0, 4), (1, 0, 0), prev=(1, 0, 0), peers=[(1.2, 0, 4)])  # 1.2 -> 0.7 < 1.0
    assert out.interventions == ("separation",)
    np.testing.assert_allclose(out.vel, 0)
    opening = check((0, 0, 4), (-1, 0, 0), prev=(-1, 0, 0), peers=[(0.5, 0, 4)])  # too close but opening
    assert opening.interventions == ()
    far = check((0, 0, 4), (1, 0, 0), prev=(1, 0, 0), peers=[(2.1, 0, 4)])  # 1 s ahead: 1.1 u left
    assert far.interventions == ()
    passing = check((0, 0, 4), (1, 0, 0), prev=(1, 0, 0), peers=[(0.5, 1.5, 4)])  # closest 1.5 u, sideways
    assert passing.interventions == ()


def test_separation_looks_ahead_and_accounts_for_the_peer_moving() -> None:
    """1.8 u apart head-on, both at 1 u/s: the move ends 0.8 u apart: hover. The same gap with
    a peer that holds still closes to 1.8 - 1.0 (period + look-ahead) = 0.8 u: hover too; with
    no look-ahead it ends 1.3 u apart and passes."""
    peer, fwd = np.array([[1.8, 0, 4.0]]), np.array([1.0, 0, 0])
    args = (np.array([0, 0, 4.0]), fwd, fwd, 0.5, 0.5, FENCE, NO_BUILDINGS, peer)
    assert check_move(*args, CFG, np.array([[-1.0, 0, 0]])).interventions == ("separation",)
    assert check_move(*args, CFG).interventions == ("separation",)
    no_lookahead = SafetyConfig(separation_lookahead_s=0.0, min_separation_u=1.0)
    assert check_move(*args, no_lookahead).interventions == ()


def test_closest_approach() -> None:
    d = closest_approach(np.array([[2.0, 0, 0], [2.0, 1, 0]]), np.array([[-1.0, 0, 0], [1.0, 0, 0]]), 1.0)
    np.testing.assert_allclose(d, [1.0, np.sqrt(5)])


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


def test_penetration_sign() -> None:
    boxes = np.array([[0, 0, 0, 2, 2, 2.0]])
    assert penetration(np.array([1, 1, 1.0]), boxes)[0] == pytest.approx(1.0)
    assert penetration(np.array([3, 1, 1.0]), boxes)[0] < 0


def test_fence_that_leaves_no_room_is_refused() -> None:
    with pytest.raises(ValueError, match="no room"):
        Fence.from_world(1.0, 10.0, 1.0)
