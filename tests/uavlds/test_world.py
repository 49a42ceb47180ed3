"""Every cargo rule, reward term and collision of docs/environment.md on hand-built states.

The hand-built scenarios here run the ``uavlds-v1`` rules (the shipped bundles' rules);
tests/uavlds/test_world_reference.py has one scenario per rule where ``reference`` differs.
"""

from __future__ import annotations

import numpy as np
import pytest
from world_helpers import hold, place

from uavlds.config import WorldConfig
from uavlds.layout import CARGO_BIG, CARGO_NONE, CARGO_SMALL
from uavlds.world import BOX_DELIVERED, BOX_HELD, BOX_WAITING, EVENTS, REWARD_TERMS, World

V1 = WorldConfig(rules="uavlds-v1")

FAR = np.array([[-5.0, -5.0, 8.0], [-3.0, -5.0, 8.0], [-1.0, -5.0, 8.0], [1.0, -5.0, 8.0], [3.0, -5.0, 8.0]])
"""Parking spots far from everything (the hand-built states put the UAVs under test elsewhere)."""


def term(res, name: str) -> np.ndarray:
    """(N,) values of one reward term in world 0."""
    return res.terms[0, :, REWARD_TERMS.index(name)]


def event(res, name: str) -> int:
    return int(res.events[0, EVENTS.index(name)])


@pytest.fixture
def world() -> World:
    """One world with hubs, a pad and one building at known cells; every UAV parked far away."""
    w = World(V1, n_envs=1, seed=0)
    s = w.state
    s.buildings[0] = [
        [4.5, 4.5, 0.0, 5.5, 5.5, 2.0],
        [4.5, -1.5, 0.0, 5.5, -0.5, 2.0],
        [-6.5, 5.5, 0.0, -5.5, 6.5, 1.0],
    ]
    s.hubs[0] = [[0.0, 0.0, 0.0], [2.0, 0.0, 0.0]]  # big hub, small hub
    s.small_dest[0] = [-4.0, 2.0, 0.0]
    s.big_dest[0] = [4.0, 2.0, 0.0]
    s.big_box[0] = [0.0, 0.0, 5.0]
    s.small_box[0] = [2.0, 0.0, 5.0]
    s.pos[0] = FAR
    s.vel[0] = 0.0
    return w


def test_small_pickup_gives_20_and_a_new_box_waits(world: World) -> None:
    s = world.state
    res = world.step_positions(place(world, {0: (2.0, 0.3, 5.0)}))
    assert term(res, "small_pickup")[0] == 20.0
    assert term(res, "small_pickup")[1:].sum() == 0.0
    assert s.cargo[0, 0] == CARGO_SMALL and s.held[0, 0] == 0
    np.testing.assert_array_equal(s.dest[0, 0], s.small_dest[0, 0])
    assert s.small_wait[0] == 1 and s.small_status[0, 1] == BOX_WAITING and s.small_present[0]
    assert event(res, "small_pickup") == 1


def test_out_of_attach_radius_does_not_pick_up(world: World) -> None:
    res = world.step_positions(place(world, {0: (2.0, 0.7, 5.0)}))
    assert res.terms[0, :, 1:].sum() == 0.0
    assert world.state.cargo[0, 0] == CARGO_NONE


def test_small_delivery_gives_20_when_the_box_reaches_its_pad(world: World) -> None:
    s = world.state
    hold(world, 0, CARGO_SMALL, 0)
    s.pos[0, 0] = (-4.0, 2.0, 1.5)
    res = world.step_positions(place(world, {0: (-4.2, 2.1, 1.0)}))  # box hangs at 0.5
    assert term(res, "small_deliver")[0] == 20.0
    assert s.cargo[0, 0] == CARGO_NONE and s.small_status[0, 0] == BOX_DELIVERED
    assert s.delivered[0, 0] == 1 and event(res, "small_delivered") == 1


def test_small_box_above_its_pad_is_not_delivered(world: World) -> None:
    hold(world, 0, CARGO_SMALL, 0)
    res = world.step_positions(place(world, {0: (-4.0, 2.0, 1.2)}))  # box at 0.7 > 0.6
    assert term(res, "small_deliver")[0] == 0.0
    assert world.state.cargo[0, 0] == CARGO_SMALL


def test_big_box_first_attach_10_second_attach_10_and_20_then_lift(world: World) -> None:
    s = world.state
    res = world.step_positions(place(world, {1: (0.0, 0.2, 5.0)}))
    assert term(res, "big_attach")[1] == 10.0 and term(res, "big_attach").sum() == 10.0
    assert s.big_first[0] == 1 and s.cargo[0, 1] == CARGO_BIG and s.big_status[0, 0] == BOX_WAITING
    assert event(res, "big_first_attach") == 1
    res = world.step_positions(place(world, {3: (0.0, -0.3, 5.0)}))
    assert term(res, "big_attach")[1] == 10.0 and term(res, "big_attach")[3] == 20.0
    assert s.partner[0, 1] == 3 and s.partner[0, 3] == 1 and s.big_status[0, 0] == BOX_HELD
    assert s.big_first[0] == -1 and s.big_wait[0] == 1  # the next big box waits
    assert event(res, "big_lift") == 1


def test_big_delivery_gives_30_to_each_of_the_pair(world: World) -> None:
    s = world.state
    hold(world, 1, CARGO_BIG, 0, partner=3)
    hold(world, 3, CARGO_BIG, 0, partner=1)
    res = world.step_positions(
        place(world, {1: (3.5, 2.0, 1.0), 3: (4.5, 2.0, 1.0)})
    )  # box at the pad, 0.5 up
    assert term(res, "big_deliver")[1] == 30.0 and term(res, "big_deliver")[3] == 30.0
    assert term(res, "big_deliver").sum() == 60.0
    assert s.cargo[0, 1] == s.cargo[0, 3] == CARGO_NONE and s.big_status[0, 0] == BOX_DELIVERED
    assert s.delivered[0, 1] == 1


def test_pair_separation_over_5_drops_the_box_back_to_its_hub(world: World) -> None:
    s = world.state
    hold(world, 1, CARGO_BIG, 0, partner=3)
    hold(world, 3, CARGO_BIG, 0, partner=1)
    s.big_status[0, 1] = BOX_WAITING  # the next one waits already
    s.big_wait[0] = 1
    res = world.step_positions(place(world, {1: (-2.6, 2.0, 4.0), 3: (2.6, 2.0, 4.0)}))
    assert term(res, "pair_drop")[1] == -15.0 and term(res, "pair_drop")[3] == -15.0
    assert s.cargo[0, 1] == s.cargo[0, 3] == CARGO_NONE
    assert s.big_status[0, 0] == BOX_WAITING  # back at the hub, queued behind box 1
    assert s.big_wait[0] == 1 and event(res, "pair_drop") == 1


def test_pair_within_5_keeps_the_box(world: World) -> None:
    hold(world, 1, CARGO_BIG, 0, partner=3)
    hold(world, 3, CARGO_BIG, 0, partner=1)
    res = world.step_positions(place(world, {1: (-2.4, 2.0, 4.0), 3: (2.4, 2.0, 4.0)}))
    assert term(res, "pair_drop").sum() == 0.0 and world.state.partner[0, 1] == 3


def test_single_holder_farther_than_5_lets_go_with_minus_8(world: World) -> None:
    s = world.state
    world.step_positions(place(world, {1: (0.0, 0.2, 5.0)}))
    assert s.big_first[0] == 1
    res = world.step_positions(place(world, {1: (0.0, 5.3, 5.0)}))
    assert term(res, "single_release")[1] == -8.0 and term(res, "single_release").sum() == -8.0
    assert s.big_first[0] == -1 and s.cargo[0, 1] == CARGO_NONE and s.big_wait[0] == 0


def test_travel_reward_is_half_the_progress_towards_the_target(world: World) -> None:
    s = world.state
    s.pos[0, 0] = (0.0, -3.0, 4.0)  # free: target is the nearest hub, (0, 0, 0)
    hold(world, 2, CARGO_SMALL, 0)  # holding: target is its pad (-4, 2, 0)
    s.pos[0, 2] = (-4.0, 5.0, 4.0)
    res = world.step_positions(place(world, {0: (0.0, -2.0, 4.0), 2: (-4.0, 6.0, 4.0)}))
    d = lambda a, b: float(np.linalg.norm(np.subtract(a, b)))  # noqa: E731
    assert term(res, "travel")[0] == pytest.approx(
        0.5 * (d((0, -3, 4), (0, 0, 0)) - d((0, -2, 4), (0, 0, 0))), abs=1e-6
    )
    assert term(res, "travel")[0] > 0
    assert term(res, "travel")[2] == pytest.approx(
        0.5 * (d((-4, 5, 4), (-4, 2, 0)) - d((-4, 6, 4), (-4, 2, 0))), abs=1e-6
    )
    assert term(res, "travel")[2] < 0
    np.testing.assert_array_equal(res.rewards[0], res.terms[0].sum(-1))


def test_travel_target_box_rewards_approaching_the_nearer_waiting_box() -> None:
    from uavlds.config import RewardConfig

    w = World(WorldConfig(rules="uavlds-v1", rewards=RewardConfig(travel_target="box")), n_envs=1, seed=0)
    s = w.state
    s.hubs[0] = [[0.0, 0.0, 0.0], [2.0, 0.0, 0.0]]
    s.big_box[0], s.small_box[0] = [0.0, 0.0, 5.0], [2.0, 0.0, 5.0]
    s.pos[0], s.vel[0] = FAR, 0.0
    s.pos[0, 0] = (2.0, -3.0, 5.0)  # level with the small box, 3 u from it
    d = lambda a, b: float(np.linalg.norm(np.subtract(a, b)))  # noqa: E731
    # Climbing away from the hubs, towards the box: rewarded (the hub target would punish it).
    s.pos[0, 0] = (2.0, -3.0, 3.0)
    res = w.step_positions(place(w, {0: (2.0, -3.0, 4.0)}))
    assert term(res, "travel")[0] == pytest.approx(
        0.5 * (d((2, -3, 3), (2, 0, 5)) - d((2, -3, 4), (2, 0, 5))), abs=1e-6
    )
    assert term(res, "travel")[0] > 0
    # Only the big box waits (the small supply is used up): it is the target, though the
    # small hub is nearer.
    s.small_status[0], s.small_next[0] = BOX_DELIVERED, s.small_status.shape[1]
    s.small_present[0], s.small_wait[0] = False, -1
    res = w.step_positions(place(w, {0: (2.0, -2.0, 4.0)}))
    assert term(res, "travel")[0] == pytest.approx(
        0.5 * (d((2, -3, 4), (0, 0, 5)) - d((2, -2, 4), (0, 0, 5))), abs=1e-6
    )
    # No box waits: back to the nearer hub.
    s.big_status[0], s.big_next[0] = BOX_DELIVERED, s.big_status.shape[1]
    s.big_present[0], s.big_wait[0] = False, -1
    res = w.step_positions(place(w, {0: (2.0, -1.0, 4.0)}))
    assert term(res, "travel")[0] == pytest.approx(
        0.5 * (d((2, -2, 4), (2, 0, 0)) - d((2, -1, 4), (2, 0, 0))), abs=1e-6
    )


def test_an_unknown_travel_target_is_a_config_error() -> None:
    from uavlds.config import ConfigError, config_from_dict

    with pytest.raises(ConfigError, match="rewards.travel_target: must be one of hub, box"):
        config_from_dict({"rewards": {"travel_target": "pad"}})


def _step_one(world: World, actions: dict[int, int]) -> tuple:
    a = np.zeros((1, world.n_agents), np.int64)
    for i, act in actions.items():
        a[0, i] = act
    before = world.state.pos[0].copy()
    return world.step(a), before


def test_move_into_a_building_is_blocked_and_costs_10(world: World) -> None:
    s = world.state
    s.pos[0, 0] = (4.1, 5.0, 1.0)  # west of the building at x 4.5..5.5, facing it
    s.vel[0, 0] = (1.0, 0.0, 0.0)
    res, before = _step_one(world, {0: 1})
    np.testing.assert_array_equal(s.pos[0, 0], before[0])
    np.testing.assert_array_equal(s.vel[0, 0], 0.0)
    assert term(res, "collision")[0] == -10.0 and term(res, "collision")[1:].sum() == 0.0
    assert event(res, "building_collision") == 1 and event(res, "uav_collision") == 0


def test_uavs_flying_into_each_other_are_both_blocked_and_counted_apart(world: World) -> None:
    s = world.state
    s.pos[0, 0] = (0.0, 3.0, 4.0)
    s.pos[0, 1] = (0.7, 3.0, 4.0)
    res, before = _step_one(world, {0: 1, 1: 2})
    np.testing.assert_array_equal(s.pos[0, :2], before[:2])
    assert term(res, "collision")[0] == -10.0 and term(res, "collision")[1] == -10.0
    assert event(res, "uav_collision") == 2 and event(res, "building_collision") == 0


def test_ground_wall_and_ceiling_block_moves(world: World) -> None:
    s = world.state
    s.pos[0, 0] = (0.0, 3.0, 0.3)
    s.pos[0, 1] = (6.2, 3.0, 4.0)
    s.pos[0, 2] = (-2.0, 3.0, 9.7)
    res, before = _step_one(world, {0: 6, 1: 1, 2: 5})
    np.testing.assert_array_equal(s.pos[0, :3], before[:3])
    assert event(res, "boundary_collision") == 3 and (term(res, "collision")[:3] == -10.0).all()


def test_free_move_follows_the_lagged_velocity(world: World) -> None:
    cfg, s = world.config, world.state
    s.pos[0, 0] = (0.0, 3.0, 4.0)
    res, before = _step_one(world, {0: 3})
    alpha = 1.0 - np.exp(-cfg.dt_s / cfg.lag_tau_s)
    assert s.vel[0, 0, 1] == pytest.approx(alpha * cfg.speed_u_per_s)
    assert s.pos[0, 0, 1] == pytest.approx(3.0 + alpha * cfg.speed_u_per_s * cfg.dt_s)
    assert term(res, "collision")[0] == 0.0


def test_a_holder_cannot_descend_below_min_hold_alt(world: World) -> None:
    s = world.state
    hold(world, 0, CARGO_SMALL, 0)
    s.pos[0, 0] = (-1.0, 3.0, 1.1)
    for _ in range(3):
        _step_one(world, {0: 6})
    assert s.pos[0, 0, 2] == world.config.min_hold_alt_u
    assert s.cargo[0, 0] == CARGO_SMALL


def test_step_positions_counts_entering_contact_once(world: World) -> None:
    inside = (5.0, 5.0, 1.0)
    res = world.step_positions(place(world, {0: inside}))
    assert event(res, "building_collision") == 1 and term(res, "collision")[0] == -10.0
    res = world.step_positions(place(world, {0: inside}))  # still in contact: not a new collision
    assert event(res, "building_collision") == 0
    np.testing.assert_array_equal(world.state.pos[0, 0], inside)  # true positions are not undone


def test_episode_terminates_when_every_box_is_delivered() -> None:
    w = World(WorldConfig(rules="uavlds-v1", max_small=1, max_big=0), n_envs=1, seed=0)
    s = w.state
    s.pos[0] = FAR
    hold(w, 0, CARGO_SMALL, 0)
    pad = s.small_dest[0, 0]
    res = w.step_positions(place(w, {0: (pad[0], pad[1], 1.0)}))
    assert res.terminated[0] and not res.truncated[0]


def test_episode_truncates_at_the_step_limit() -> None:
    w = World(WorldConfig(episode_steps=3), n_envs=2, seed=0)
    zeros = np.zeros((2, w.n_agents), np.int64)
    flags = [w.step(zeros).truncated.tolist() for _ in range(3)]
    assert flags == [[False, False], [False, False], [True, True]]


def test_reset_draws_a_valid_world() -> None:
    cfg = V1
    w = World(cfg, n_envs=64, seed=1)
    s = w.state
    cells = lambda xy: set(map(tuple, np.round(xy).astype(int).tolist()))  # noqa: E731
    for e in range(64):
        centres = (s.buildings[e, :, :2] + s.buildings[e, :, 3:5]) / 2
        occupied = cells(centres) | cells(s.hubs[e, :, :2])
        assert len(occupied) == cfg.n_buildings + 2  # distinct cells
        assert not (cells(s.small_dest[e, :, :2]) | cells(s.big_dest[e, :, :2])) & occupied
    tops = s.buildings[..., 5]
    assert (tops >= cfg.building_height_min_u).all() and (tops <= cfg.building_height_max_u).all()
    assert (np.abs(s.pos[..., :2]) <= cfg.spawn_xy_u).all()
    assert (s.pos[..., 2] >= cfg.spawn_z_min_u).all() and (s.pos[..., 2] <= cfg.spawn_z_max_u).all()
    gaps = np.linalg.norm(s.pos[:, :, None] - s.pos[:, None], axis=-1) + np.eye(cfg.n_uavs) * 99
    assert gaps.min() >= 2 * cfg.uav_radius_u
    np.testing.assert_array_equal(s.big_box, s.hubs[:, 0] + [0, 0, cfg.box_spawn_height_u])
    np.testing.assert_array_equal(s.spawn, s.pos)


def test_same_seed_same_trajectory_bit_for_bit() -> None:
    def run(seed: int) -> list[np.ndarray]:
        w = World(WorldConfig(episode_steps=50), n_envs=8, seed=seed)
        actions = np.random.default_rng(7).integers(0, 7, (120, 8, w.n_agents))
        out = []
        for a in actions:
            res = w.step(a)
            out += [w.observe(), res.rewards]
            done = res.terminated | res.truncated
            if done.any():
                w.reset(mask=done)
        return out

    a, b, c = run(3), run(3), run(4)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not all(np.array_equal(x, y) for x, y in zip(a, c))


def test_reset_rows_with_seeds_does_not_depend_on_the_batch() -> None:
    one = World(n_envs=1, seed=0)
    many = World(n_envs=5, seed=99)
    one.reset_rows(np.array([0]), np.array([1234]))
    many.reset_rows(np.array([3]), np.array([1234]))
    np.testing.assert_array_equal(one.state.pos[0], many.state.pos[3])
    np.testing.assert_array_equal(one.state.buildings[0], many.state.buildings[3])


def test_snapshot_round_trips_through_the_wire(world: World) -> None:
    from uavlds.wire import WorldSnapshot

    hold(world, 2, CARGO_SMALL, 0)
    snap = WorldSnapshot.decode(
        world.snapshot(time_s=1.5, episode=3, vehicle_ids=[10, 11, 12, 13, 14]).encode()
    )
    assert snap.hubs == ((0.0, 0.0, 0.0), (2.0, 0.0, 0.0)) and snap.episode == 3
    assert snap.big_box == (0.0, 0.0, 5.0) and snap.small_box == (2.0, 0.0, 5.0)
    assert snap.payloads[12].cargo == CARGO_SMALL and snap.payloads[12].dest_enu_u == (-4.0, 2.0, 0.0)
    assert snap.payloads[10].dest_enu_u is None and len(snap.buildings) == 3
    assert snap.spawn[14] == tuple(world.spawn[0, 4])


def test_invariants_under_random_flight() -> None:
    """Whatever the actions: nobody inside a wall, a building or a peer; consistent cargo state."""
    cfg = WorldConfig(episode_steps=150, n_buildings=12)
    w = World(cfg, n_envs=64, seed=5)
    s, r = w.state, cfg.uav_radius_u
    rng = np.random.default_rng(0)
    for _ in range(300):
        held_before = s.cargo != CARGO_NONE
        res = w.step(rng.integers(0, 7, (64, cfg.n_uavs)))
        lim = cfg.half_extent_u - r
        assert (np.abs(s.pos[..., :2]) <= lim).all()
        assert (s.pos[..., 2] >= r).all() and (s.pos[..., 2] <= cfg.ceiling_u - r).all()
        lo, hi = s.buildings[:, None, :, :3], s.buildings[:, None, :, 3:]
        gap = np.maximum(np.maximum(lo - s.pos[:, :, None], 0), s.pos[:, :, None] - hi)
        assert (np.linalg.norm(gap, axis=-1) >= r - 1e-12).all()
        d = np.linalg.norm(s.pos[:, :, None] - s.pos[:, None], axis=-1) + np.eye(cfg.n_uavs) * 99
        assert (d >= 2 * r - 1e-12).all()
        holding = (s.cargo != CARGO_NONE) & held_before  # an attach low down is clamped at the next move
        assert (s.pos[..., 2][holding] >= cfg.min_hold_alt_u).all()
        e, i = np.nonzero(s.partner >= 0)
        assert (s.partner[e, s.partner[e, i]] == i).all() and (s.cargo[e, i] == CARGO_BIG).all()
        np.testing.assert_allclose(res.rewards, res.terms.sum(-1), atol=1e-4)
        done = res.terminated | res.truncated
        if done.any():
            w.reset(mask=done)


@pytest.mark.parametrize("rules", ["reference", "uavlds-v1"])
def test_rules_on_true_positions_match_the_kinematic_step(rules: str) -> None:
    """The world server's path (rules on given positions) pays what the kinematic env pays."""
    from uavlds.heuristic import HeuristicPolicy

    cfg = WorldConfig(rules=rules)
    a, b = World(cfg, n_envs=4, seed=9), World(cfg, n_envs=4, seed=9)
    planner = HeuristicPolicy(a)
    compared = 0
    for _ in range(300):
        res_a = a.step(planner.act(None))
        res_b = b.step_positions(a.state.pos, a.state.vel)
        clean = res_a.events[:, EVENTS.index("building_collision") :].sum(-1) == 0
        np.testing.assert_array_equal(res_a.rewards[clean], res_b.rewards[clean])
        np.testing.assert_array_equal(a.state.cargo[clean], b.state.cargo[clean])
        compared += int(clean.sum())
        if not clean.all():  # a blocked move is a contact only on one path: realign and go on
            b.state.__dict__.update({k: v.copy() for k, v in a.state.__dict__.items()})
    assert compared > 1000
    np.testing.assert_array_equal(a.observe(), b.observe())


def test_a_pickled_world_rebuilds_its_kernel_parameters_and_steps_on_alike() -> None:
    """Checkpoints pickle their worlds; the kernel parameters are derived from the config on
    load (not pickled), so a checkpoint outlives a parameter added to a later version."""
    import pickle

    a = World(WorldConfig(), n_envs=2, seed=4)
    assert "params" not in a.__getstate__() and "_p" not in a.__getstate__()
    b = pickle.loads(pickle.dumps(a))
    assert b.params == a.params and b._p.tobytes() == a._p.tobytes()
    moves = np.random.default_rng(0).integers(0, 7, (20, 2, 5))
    for m in moves:
        ra, rb = a.step(m), b.step(m)
        np.testing.assert_array_equal(ra.rewards, rb.rewards)
    np.testing.assert_array_equal(a.state.pos, b.state.pos)
