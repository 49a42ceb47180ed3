"""Replay: TT-PER sampling frequencies and priority updates, reward statistics, ordering."""

import numpy as np
import pytest
from scipy import stats

from uavlds.learn.common.replay import PrioritySpec, ReplayBuffer, tt_per_priority


def _push(buf, n, rng, start=0):
    buf.push(
        rng.normal(size=(n, 2, 3)).astype(np.float32),
        rng.integers(0, 7, (n, 2)),
        (rng.normal(size=(n, 2)) * 3 + 1).astype(np.float32),
        rng.normal(size=(n, 2, 3)).astype(np.float32),
        np.zeros(n, bool),
        np.zeros(n, bool),
    )


def test_tt_per_priority_formula():
    p = tt_per_priority(np.array([4.0, 0.0]), np.array([1.0, 3.0]), k=0.95, eps=1e-4)
    np.testing.assert_allclose(p, [4 * (1 - np.exp(-0.95)) + 1e-4, 1e-4])


def test_tt_per_sampling_frequencies_match_p_of_i():
    rng = np.random.default_rng(0)
    spec = PrioritySpec(time_unit_steps=4)  # T = 1, 1, 1, 1, 2, 2, ... for the 12 slots
    buf = ReplayBuffer(12, 2, 3, spec)
    _push(buf, 12, rng)
    td_sq = np.linspace(0.0, 5.0, 12)
    buf.update_priorities(np.arange(12), td_sq)
    p = tt_per_priority(td_sq, buf.time_t.astype(np.float64), spec.k, spec.eps) ** spec.sigma
    expected = p / p.sum()
    counts = np.bincount(buf.tree.sample(200_000, rng), minlength=12)
    # chi-square goodness of fit: fails (p < 1e-4) only if the sampler is off
    assert stats.chisquare(counts, expected * counts.sum()).pvalue > 1e-4
    np.testing.assert_allclose(counts / counts.sum(), expected, atol=0.005)


def test_priorities_change_only_for_the_sampled_items():
    rng = np.random.default_rng(1)
    buf = ReplayBuffer(64, 2, 3, PrioritySpec())
    _push(buf, 64, rng)
    buf.update_priorities(np.arange(64), rng.random(64))
    before = buf.tree.leaves.copy()
    batch = buf.sample(16, rng)
    buf.update_priorities(batch.index, np.full(16, 9.0))
    changed = np.flatnonzero(buf.tree.leaves != before)
    assert set(changed) <= set(batch.index.tolist())
    assert set(changed) == set(batch.index.tolist())


def test_new_slots_get_the_largest_priority_and_time_grows():
    rng = np.random.default_rng(2)
    buf = ReplayBuffer(10, 2, 3, PrioritySpec(time_unit_steps=3))
    _push(buf, 4, rng)
    buf.update_priorities(np.arange(4), np.array([100.0, 0, 0, 0]))
    _push(buf, 2, rng)
    buf.sample(1, rng)  # the tree takes in new slots lazily, before it is sampled
    np.testing.assert_allclose(buf.tree.leaves[4:6], buf.max_priority**0.6)
    np.testing.assert_array_equal(buf.time_t[:6], [1, 1, 1, 1, 2, 2])


def test_new_slots_can_take_the_largest_priority_still_stored():
    rng = np.random.default_rng(5)
    buf = ReplayBuffer(10, 2, 3, PrioritySpec(new_priority="max_stored"))
    _push(buf, 4, rng)
    buf.update_priorities(np.arange(4), np.array([100.0, 0, 0, 0]))
    buf.update_priorities(np.array([0]), np.array([4.0]))  # the spike is refreshed away
    _push(buf, 2, rng)
    buf.sample(1, rng)
    stored_max = tt_per_priority(np.array([4.0]), np.array([1.0]), 0.95, 1e-4)[0] ** 0.6
    np.testing.assert_allclose(buf.tree.leaves[4:6], stored_max)
    assert buf.max_priority > 50  # the default rule would still have used the old spike


def test_priority_from_the_absolute_td_error():
    buf = ReplayBuffer(4, 2, 3, PrioritySpec(td="abs", time_unit_steps=1e9))
    _push(buf, 4, np.random.default_rng(6))
    buf.update_priorities(np.arange(4), np.array([9.0, 4.0, 1.0, 0.0]))  # δ² in, |δ| used
    p = np.array([3.0, 2.0, 1.0, 0.0]) * (1 - np.exp(-0.95)) + 1e-4
    np.testing.assert_allclose(buf.tree.leaves, p**0.6)


def test_priority_floor_lifts_small_errors_only():
    buf = ReplayBuffer(4, 2, 3, PrioritySpec(td="abs", floor=1.0, time_unit_steps=1e9))
    _push(buf, 4, np.random.default_rng(7))
    buf.update_priorities(np.arange(4), np.array([9.0, 4.0, 0.25, 0.0]))  # |δ| 3, 2, 0.5, 0
    p = np.array([3.0, 2.0, 1.0, 1.0]) * (1 - np.exp(-0.95)) + 1e-4
    np.testing.assert_allclose(buf.tree.leaves, p**0.6)


def test_reward_statistics_follow_the_ring():
    rng = np.random.default_rng(3)
    buf = ReplayBuffer(50, 2, 3)
    for _ in range(7):
        _push(buf, 13, rng)
    mean, std = buf.reward_stats()
    np.testing.assert_allclose(mean, buf.rew.mean(0), rtol=1e-6)
    np.testing.assert_allclose(std, buf.rew.std(0), rtol=1e-5)
    batch = buf.sample(8, rng)
    np.testing.assert_allclose(
        batch.rew, (buf.rew[batch.index] - buf.rew.mean(0)) / buf.rew.std(0), rtol=1e-4, atol=1e-5
    )


def test_last_returns_time_ordered_steps():
    buf = ReplayBuffer(10, 1, 1)
    for t in range(7):  # 2 envs per step; reward = step number
        buf.push(
            np.zeros((2, 1, 1)),
            np.zeros((2, 1)),
            np.full((2, 1), t),
            np.zeros((2, 1, 1)),
            np.zeros(2, bool),
            np.zeros(2, bool),
        )
    last = buf.last(3, 2)
    np.testing.assert_array_equal(last["rew"][:, :, 0], [[4, 4], [5, 5], [6, 6]])
    with pytest.raises(ValueError):
        buf.last(6, 2)


@pytest.mark.parametrize("beta", [0.4, 1.0])
def test_importance_weights_are_n_p_to_the_minus_beta_over_the_batch_max(beta):
    rng = np.random.default_rng(3)
    buf = ReplayBuffer(32, 2, 3, PrioritySpec(importance_sampling=True, is_beta=beta))
    _push(buf, 32, rng)
    buf.update_priorities(np.arange(32), rng.random(32) * 4)
    batch = buf.sample(64, rng)
    prob = buf.tree.leaves[batch.index] / buf.tree.leaves.sum()
    w = (32 * prob) ** -beta
    np.testing.assert_allclose(batch.weight, w / w.max(), rtol=1e-6)
    if beta == 1.0:  # full correction: weight x probability is the same for every slot
        np.testing.assert_allclose(batch.weight * prob, (batch.weight * prob)[0], rtol=1e-6)


def test_float16_storage_samples_the_stored_rows_as_float32():
    rng = np.random.default_rng(4)
    buf = ReplayBuffer(40, 2, 3, obs_dtype="float16")
    _push(buf, 40, rng)
    batch = buf.sample(16, rng)
    for got, stored in ((batch.obs, buf.obs), (batch.next_obs, buf.next_obs)):
        assert stored.dtype == np.float16 and got.dtype == np.float32
        np.testing.assert_array_equal(got, stored[batch.index].astype(np.float32))
