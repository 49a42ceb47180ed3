"""MAPPO: GAE by hand, the clipped surrogate, behaviour log-probabilities, the rollout cadence."""

import numpy as np
import pytest
import torch
from baseline_helpers import assert_beats_random, learn

from uavlds.config import ConfigError
from uavlds.learn.common.replay import ReplayBuffer
from uavlds.learn.mappo import MAPPO, MAPPOConfig, clipped_surrogate, gae

N, D, A = 2, 8, 7


def _gae(done, end):
    t = lambda x: torch.tensor(x).view(3, 1, 1)  # noqa: E731 - (T, E, N) = (3, 1, 1)
    adv, ret = gae(
        t([1.0, 2.0, 3.0]),
        t([0.5, 0.4, 0.3]),
        t([0.4, 9.0, 0.2]),
        torch.tensor(done).view(3, 1),
        torch.tensor(end).view(3, 1),
        gamma=0.9,
        lam=0.8,
    )
    return adv.flatten().tolist(), ret.flatten().tolist()


def test_gae_by_hand_with_a_termination():
    adv, ret = _gae([0.0, 1.0, 0.0], [0.0, 1.0, 0.0])
    # δ2 = 3 + .9·.2 - .3 = 2.88; δ1 = 2 - .4 = 1.6 (terminal: no bootstrap, no carry);
    # δ0 = 1 + .9·.4 - .5 = .86, A0 = .86 + .9·.8·1.6 = 2.012
    assert adv == pytest.approx([2.012, 1.6, 2.88])
    assert ret == pytest.approx([2.512, 2.0, 3.18])


def test_gae_by_hand_with_a_truncation():
    adv, _ = _gae([0.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    # truncated at t=1: bootstrapped with V(final obs) = 9, but A2 does not flow back
    assert adv == pytest.approx([0.86 + 0.72 * 9.7, 9.7, 2.88])


def test_clipped_surrogate_by_hand():
    ratio = torch.tensor([1.5, 0.5, 1.1])
    adv = torch.tensor([1.0, -1.0, 2.0])
    # max(-A r, -A clip(r)): -1.2 (capped gain), 0.8 (penalty kept), -2.2 (inside the clip)
    assert clipped_surrogate(ratio, adv, 0.2).item() == pytest.approx((-1.2 + 0.8 - 2.2) / 3)


def _fill(algo, buffer, steps, e=2, seed=0):
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(e, N, D)).astype(np.float32)
    for _ in range(steps):
        act = algo.act(obs, explore=True)
        nxt = rng.normal(size=(e, N, D)).astype(np.float32)
        buffer.push(
            obs, act, rng.normal(size=(e, N)).astype(np.float32), nxt, rng.random(e) < 0.05, np.zeros(e, bool)
        )
        obs = nxt


def test_first_minibatch_ratio_is_one_and_update_waits_for_a_full_rollout():
    cfg = MAPPOConfig(rollout_steps=40, batch_size=10_000, update_epochs=1, critic_hidden=16, pol_hidden=16)
    algo = MAPPO(cfg, N, D, A, seed=0)
    buffer = algo.make_buffer(100, N, D)
    _fill(algo, buffer, 10)  # 20 env steps of 2 worlds: not a rollout yet
    assert algo.update(buffer) == {}
    _fill(algo, buffer, 10, seed=1)
    logs = algo.update(buffer)
    # one epoch, one minibatch: the recomputed log-probabilities are the behaviour policy's
    assert logs["approx_kl"] == pytest.approx(0.0, abs=1e-7) and logs["clipfrac"] == 0.0
    assert algo.consumed == 40 and algo.update(buffer) == {}
    # the inputs' normalisation took the rollout's statistics (momentum 1 on the first update)
    assert not torch.equal(algo.actor.norm.running_mean, torch.zeros_like(algo.actor.norm.running_mean))


def test_update_changes_the_policy_and_state_round_trips():
    cfg = MAPPOConfig(rollout_steps=40, batch_size=16, update_epochs=3, critic_hidden=16, pol_hidden=16)
    algo = MAPPO(cfg, N, D, A, seed=0)
    buffer = algo.make_buffer(100, N, D)
    _fill(algo, buffer, 20)
    before = [p.detach().clone() for p in (*algo.actor.parameters(), *algo.value.parameters())]
    logs = algo.update(buffer)
    assert logs["approx_kl"] > 0 and np.isfinite(logs["v_loss"])
    after = [*algo.actor.parameters(), *algo.value.parameters()]
    assert all(not torch.equal(b, a) for b, a in zip(before, after))
    other = MAPPO(cfg, N, D, A, seed=3)
    other.load_state_dict(algo.state_dict())
    assert other.consumed == algo.consumed and other.n_envs == 2
    obs = np.random.default_rng(1).normal(size=(2, N, D)).astype(np.float32)
    assert np.array_equal(other.act(obs, explore=True), algo.act(obs, explore=True))


def test_a_buffer_smaller_than_the_rollout_is_refused():
    algo = MAPPO(MAPPOConfig(rollout_steps=500), N, D, A, seed=0)
    with pytest.raises(ConfigError, match="buffer_size"):
        algo.make_buffer(100, N, D)
    assert isinstance(algo.make_buffer(500, N, D), ReplayBuffer)


@pytest.mark.slow
def test_mappo_beats_random_on_the_tiny_world(tmp_path):
    # MAPPO updates are cheap, so it gets 30k steps (about as long as the others' 10k)
    assert_beats_random(*learn("mappo", tmp_path, steps=30_000))
