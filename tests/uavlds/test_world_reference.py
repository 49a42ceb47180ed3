"""The ``reference`` rules (the default) against ``uavlds-v1``, one scenario per rule.

Each scenario runs on both variants and checks what each does, so each one fails on the
other variant's behaviour (docs/environment.md, "Rules"; the reference is LogisticsEnv's
Assets/Scripts/*.cs and prefabs).
"""

from __future__ import annotations

import numpy as np
import pytest
from world_helpers import hold, place

from uavlds.config import ConfigError, WorldConfig
from uavlds.layout import CARGO_BIG, CARGO_NONE, CARGO_SMALL
from uavlds.world import EVENTS, REWARD_TERMS, World

FAR = np.array([[-5.0, -5.0, 8.0], [-3.0, -5.0, 8.0], [-1.0, -5.0, 8.0], [1.0, -5.0, 8.0], [3.0, -5.0, 8.0]])
"""Parking spots far from everything."""

BOTH = pytest.mark.parametrize("rules", ["reference", "uavlds-v1"])


def term(res, name: str) -> np.ndarray:
    return res.terms[0, :, REWARD_TERMS.index(name)]


def event(res, name: str) -> int:
    return int(res.events[0, EVENTS.index(name)])


def world(rules: str, **overrides) -> World:
    """One world with hubs at (0, 0) (big) and (2, 0) (small), pads at (-4, 2) (small) and
    (4, 2) (big), one building at (5, 5), the waiting boxes where the rules put them."""
    w = World(WorldConfig(rules=rules, **overrides), n_envs=1, seed=0)
    s = w.state
    s.buildings[0] = [
        [4.5, 4.5, 0.0, 5.5, 5.5, 2.0],
        [4.5, -1.5, 0.0, 5.5, -0.5, 2.0],
        [-6.5, 5.5, 0.0, -5.5, 6.5, 1.0],
    ][: w.config.n_buildings]
    s.hubs[0] = [[0.0, 0.0, 0.0], [2.0, 0.0, 0.0]]
    s.small_dest[0] = [-4.0, 2.0, 0.0]
    s.big_dest[0] = [4.0, 2.0, 0.0]
    up = rules == "uavlds-v1"
    s.big_box[0] = [0.0, 0.0, 5.0 if up else 0.5]
    s.small_box[0] = [2.0, 0.0, 5.0 if up else 0.25]
    s.pos[0], s.vel[0] = FAR, 0.0
    return w


def step(w: World, actions: dict[int, int]):
    a = np.zeros((1, w.n_agents), np.int64)
    for i, act in actions.items():
        a[0, i] = act
    return w.step(a)


def test_the_default_rules_are_the_reference_and_an_unknown_variant_is_a_config_error() -> None:
    assert WorldConfig().rules == "reference"
    with pytest.raises(ConfigError, match="world.rules: must be one of reference, uavlds-v1"):
        WorldConfig(rules="unity")


@BOTH
def test_a_waiting_box_rests_on_its_hub(rules: str) -> None:
    """1. The reference's box falls from hub + 5 onto the hub (a Rigidbody with gravity)."""
    w = World(WorldConfig(rules=rules), n_envs=8, seed=2)
    s = w.state
    lift = (0.5, 0.25) if rules == "reference" else (5.0, 5.0)
    np.testing.assert_array_equal(s.big_box, s.hubs[:, 0] + [0.0, 0.0, lift[0]])
    np.testing.assert_array_equal(s.small_box, s.hubs[:, 1] + [0.0, 0.0, lift[1]])
    assert (w.config.waiting_box_height_u(big=True), w.config.waiting_box_height_u(big=False)) == lift


@BOTH
def test_attach_is_contact_with_the_box_cube(rules: str) -> None:
    """2. A UAV 0.65 u beside the big box's centre touches its 1 u cube (0.15 u < r) but is
    outside the 0.6 u attach radius; one 0.6 u from the small box's centre is inside the radius
    but 0.35 u from its 0.5 u cube."""
    w = world(rules)
    s = w.state
    s.big_box[0] = s.small_box[0] = [0.0, 0.0, 0.5]
    s.small_box[0, 0] = 2.0
    res = w.step_positions(place(w, {0: (0.65, 0.0, 0.5), 1: (2.0, 0.6, 0.5)}))
    ref = rules == "reference"
    assert (s.cargo[0, 0] == CARGO_BIG) == ref and (event(res, "big_first_attach") == 1) == ref
    assert (s.cargo[0, 1] == CARGO_SMALL) == (not ref)


@BOTH
def test_a_held_box_hangs_at_max_0_3_and_1_2_below_and_square_pads_deliver_by_contact(rules: str) -> None:
    """3. Offsets the reference delivers: a small box 0.55 u off its pad on both axes, a big
    pair's midpoint 1.0 u off, the pair at 1.6 u (box at 0.4 u); a small holder at 1.6 u
    (box bottom 0.15 u) is too high."""
    ref = rules == "reference"
    w = world(rules)
    hold(w, 0, CARGO_SMALL, 0)
    res = w.step_positions(place(w, {0: (-4.0 + 0.55, 2.0 + 0.55, 1.0)}))
    assert (term(res, "small_deliver")[0] == 20.0) == ref
    w = world(rules)
    hold(w, 1, CARGO_BIG, 0, partner=3)
    hold(w, 3, CARGO_BIG, 0, partner=1)
    res = w.step_positions(place(w, {1: (4.4, 3.0, 1.6), 3: (5.6, 3.0, 1.6)}))
    assert (term(res, "big_deliver")[[1, 3]] == 30.0).all() == ref
    w = world(rules)
    hold(w, 0, CARGO_SMALL, 0)
    res = w.step_positions(place(w, {0: (-4.0, 2.0, 1.6)}))
    assert term(res, "small_deliver")[0] == 0.0
    assert w.config.hang_height_u(1.0) == (0.3 if ref else 0.5)
    assert w.config.hang_height_u(3.0) == pytest.approx(1.8 if ref else 2.5)


@BOTH
def test_a_lone_big_holder_is_measured_to_the_box_on_the_hub(rules: str) -> None:
    """4. 6 u straight above the big hub: 5.5 u from the box on the hub (lets go, -8), 1 u
    from a box hanging at hub + 5 (keeps it)."""
    w = world(rules)
    box = w.state.big_box[0].copy()
    w.step_positions(place(w, {1: (box[0], box[1] + 0.6, box[2])}))
    assert w.state.big_first[0] == 1
    res = w.step_positions(place(w, {1: (0.0, 0.0, 6.0)}))
    released = rules == "reference"
    assert (term(res, "single_release")[1] == -8.0) == released
    assert (w.state.cargo[0, 1] == CARGO_NONE) == released


@BOTH
def test_pushing_into_a_building_costs_10_once_when_contact_begins(rules: str) -> None:
    """5. Three steps pushing against a building: one contact (reference), three (uavlds-v1)."""
    w = world(rules)
    s = w.state
    s.pos[0, 0], s.vel[0, 0] = (4.1, 5.0, 1.0), (1.0, 0.0, 0.0)
    paid = [float(term(step(w, {0: 1}), "collision")[0]) for _ in range(3)]
    assert paid == ([-10.0, 0.0, 0.0] if rules == "reference" else [-10.0, -10.0, -10.0])
    step(w, {0: 2})  # backs off: the contact ends
    s.pos[0, 0], s.vel[0, 0] = (4.1, 5.0, 1.0), (1.0, 0.0, 0.0)
    assert term(step(w, {0: 1}), "collision")[0] == -10.0  # a new contact


@BOTH
def test_a_uav_hit_by_a_peer_is_penalised_too(rules: str) -> None:
    """6. The contact fires on both bodies in the reference: -10 to the hovering UAV as well."""
    w = world(rules)
    s = w.state
    s.pos[0, 0] = (0.0, 3.0, 4.0)
    s.pos[0, 1] = (0.5, 3.0, 4.0)
    s.vel[0, 0] = (1.0, 0.0, 0.0)
    res = step(w, {0: 1})
    assert term(res, "collision")[0] == -10.0
    assert term(res, "collision")[1] == (-10.0 if rules == "reference" else 0.0)
    assert event(res, "uav_collision") == (2 if rules == "reference" else 1)


@BOTH
def test_the_ground_and_the_map_bounds_block_but_cost_nothing_in_the_reference(rules: str) -> None:
    """7. The reference's floor is untagged (no reward) and its scene has no walls; here the
    ground, walls and ceiling still block (counted as boundary contacts)."""
    w = world(rules)
    s = w.state
    s.pos[0, 0] = (0.0, 3.0, 0.3)
    s.pos[0, 1] = (6.2, 3.0, 4.0)
    s.pos[0, 2] = (-2.0, 3.0, 9.7)
    before = s.pos[0, :3].copy()
    res = step(w, {0: 6, 1: 1, 2: 5})
    np.testing.assert_array_equal(s.pos[0, :3], before)
    assert event(res, "boundary_collision") == 3
    assert (term(res, "collision")[:3] == (0.0 if rules == "reference" else -10.0)).all()


@BOTH
def test_travel_reward_pays_the_previous_move_as_the_reference(rules: str) -> None:
    """8. The reference measures at the decision, before the move: the first step pays 0, each
    step the move before it, and a pick-up is not reset (the next step pays d_hub - d_pad)."""
    d = lambda a, b: float(np.linalg.norm(np.subtract(a, b)))  # noqa: E731
    w = world(rules)
    a, b, c = (0.0, -3.0, 4.0), (0.0, -2.0, 4.0), (0.0, -1.5, 4.0)
    w.state.pos[0, 0] = a
    first = float(term(w.step_positions(place(w, {0: b})), "travel")[0])
    second = float(term(w.step_positions(place(w, {0: c})), "travel")[0])
    hub = (0.0, 0.0, 0.0)
    if rules == "reference":
        assert first == 0.0
        assert second == pytest.approx(0.5 * (d(a, hub) - d(b, hub)), abs=1e-6)
    else:
        assert first == pytest.approx(0.5 * (d(a, hub) - d(b, hub)), abs=1e-6)
        assert second == pytest.approx(0.5 * (d(b, hub) - d(c, hub)), abs=1e-6)
    # A pick-up: the step after it pays the stored hub distance minus the pad distance.
    w = world(rules)
    box = tuple(w.state.small_box[0])
    before_pickup, at_pickup, pad = (2.0, 1.0, box[2]), (2.0, 0.1, box[2]), (-4.0, 2.0, 0.0)
    w.state.pos[0, 0] = (2.0, 1.5, box[2])
    w.step_positions(place(w, {0: before_pickup}))
    w.step_positions(place(w, {0: at_pickup}))  # touches the box: picks it up
    assert w.state.cargo[0, 0] == CARGO_SMALL
    after = float(term(w.step_positions(place(w, {0: (2.0, 0.1, 1.5)})), "travel")[0])
    if rules == "reference":  # the hub distance stored at the pick-up's decision
        expect = 0.5 * (d(before_pickup, (2.0, 0.0, 0.0)) - d(at_pickup, pad))
    else:
        expect = 0.5 * (d(at_pickup, pad) - d((2.0, 0.1, 1.5), pad))
    assert after == pytest.approx(expect, abs=1e-6)


@BOTH
def test_an_episode_runs_on_after_the_last_delivery_in_the_reference(rules: str) -> None:
    """9. The reference never ends an episode (its trainer cuts at a step count)."""
    w = World(WorldConfig(rules=rules, max_small=1, max_big=0, episode_steps=5), n_envs=1, seed=0)
    s = w.state
    s.pos[0] = FAR
    hold(w, 0, CARGO_SMALL, 0)
    pad = s.small_dest[0, 0]
    res = w.step_positions(place(w, {0: (pad[0], pad[1], 1.0)}))
    assert s.delivered[0, 0] == 1 and res.shipped_at[0] == 1
    assert res.terminated[0] == (rules == "uavlds-v1")
    if rules == "reference":
        flags = [bool(w.step_positions(w.state.pos[0]).truncated[0]) for _ in range(4)]
        assert flags == [False, False, False, True] and w.state.shipped_at[0] == 1


@BOTH
def test_hubs_are_independent_cells_and_buildings_and_pads_avoid_them(rules: str) -> None:
    """10. The reference draws each hub on its own random cell: they coincide 1 time in 169
    on the 13 x 13 map (about 12 of 2,000 worlds)."""
    cfg = WorldConfig(rules=rules)
    w = World(cfg, n_envs=2000, seed=3)
    s = w.state
    same = (s.hubs[:, 0] == s.hubs[:, 1]).all(-1)
    if rules == "reference":
        assert 2 <= same.sum() <= 40
    else:
        assert not same.any()
    cells = lambda xy: set(map(tuple, np.round(xy).astype(int).tolist()))  # noqa: E731
    for e in range(0, 2000, 7):
        centres = (s.buildings[e, :, :2] + s.buildings[e, :, 3:5]) / 2
        hubs = cells(s.hubs[e, :, :2])
        assert len(cells(centres)) == cfg.n_buildings and not cells(centres) & hubs
        assert not (cells(s.small_dest[e, :, :2]) | cells(s.big_dest[e, :, :2])) & (cells(centres) | hubs)
