"""MASAC: soft value, critic, actor and temperature losses on hand-made numbers."""

import math

import numpy as np
import pytest
import torch
from baseline_helpers import assert_beats_random, learn

from uavlds.learn.masac import MASAC, MASACConfig, actor_loss, alpha_loss, critic_loss, soft_value


def test_soft_value_is_the_expectation_of_q_minus_alpha_log_pi():
    probs = torch.tensor([[[0.25, 0.75]]])
    q = torch.tensor([[[4.0, 8.0]]])
    log_probs = probs.log()
    alpha = torch.tensor([0.5])
    expected = 0.25 * (4.0 - 0.5 * math.log(0.25)) + 0.75 * (8.0 - 0.5 * math.log(0.75))
    assert soft_value(probs, log_probs, q, alpha).item() == pytest.approx(expected)


def test_critic_loss_sums_both_critics_per_agent():
    y = torch.tensor([[1.0, 1.0]])
    q1 = torch.tensor([[2.0, 1.0]])  # MSE 0.5
    q2 = torch.tensor([[1.0, -1.0]])  # MSE 2
    assert critic_loss(torch.stack([q1, q2]), y).item() == pytest.approx(2.5)
    assert critic_loss(q1[None], y).item() == pytest.approx(0.5)


@pytest.mark.parametrize("critics", [1, 2])
def test_critic_k_of_agent_i_is_row_k_n_plus_i_of_the_stacked_critic(critics):
    """The layout checkpoints of twin-critic runs hold; a change to one row moves one value."""
    n, b = 3, 5
    algo = MASAC(MASACConfig(critic_hidden=16, pol_hidden=16, critics=critics), n, 10, 7, seed=0)
    obs = torch.randn(n, b, 10)
    others = torch.nn.functional.one_hot(torch.randint(0, 7, (n, b)), 7).float()
    with torch.no_grad():
        before = algo.critic_values(algo.critic, obs, others)
        k, i = critics - 1, 1
        algo.critic.fc3.bias[k * n + i] += 1.0
        changed = (algo.critic_values(algo.critic, obs, others) - before).abs().amax((-2, -1))
    assert before.shape == (critics, n, b, 7)
    assert torch.allclose(changed[k, i], torch.tensor(1.0)) and changed.sum() == pytest.approx(1.0)


def test_actor_loss_moves_probability_to_the_better_action():
    logits = torch.zeros(1, 1, 3, requires_grad=True)
    log_probs = torch.log_softmax(logits, -1)
    min_q = torch.tensor([[[0.0, 5.0, 0.0]]])
    loss = actor_loss(log_probs.exp(), log_probs, min_q, torch.tensor([0.1]))
    # uniform policy: Σ π (α log π - Q) = 0.1 log(1/3) - 5/3
    assert loss.item() == pytest.approx(0.1 * math.log(1 / 3) - 5 / 3)
    loss.backward()
    assert logits.grad[0, 0, 1] < 0 and (logits.grad[0, 0, [0, 2]] > 0).all()  # descend: raise action 1


@pytest.mark.parametrize("entropy_above_target", [True, False])
def test_alpha_falls_when_entropy_is_above_target_and_rises_below(entropy_above_target):
    probs = torch.tensor([[[0.5, 0.5]]]) if entropy_above_target else torch.tensor([[[0.99, 0.01]]])
    log_alpha = torch.zeros(1, requires_grad=True)
    target = 0.3 * math.log(2)
    alpha_loss(probs, probs.log(), log_alpha, target).backward()
    entropy = -(probs * probs.log()).sum().item()
    # d loss / d log α = α (H - H̄): gradient descent lowers α iff H > H̄
    assert log_alpha.grad.item() == pytest.approx(entropy - target)
    assert (log_alpha.grad.item() > 0) == entropy_above_target


@pytest.mark.parametrize("critics", [1, 2])
def test_update_moves_critics_actor_and_alpha_and_round_trips(critics):
    from test_ddpg import make_batch

    cfg = MASACConfig(batch_size=64, critic_hidden=16, pol_hidden=16, critics=critics)
    algo = MASAC(cfg, 3, 10, 7, seed=0)
    before = [p.detach().clone() for p in (*algo.actor.parameters(), *algo.critic.parameters())]
    alpha0 = algo.log_alpha.detach().clone()
    logs, _ = algo.update_step(make_batch())
    after = [*algo.actor.parameters(), *algo.critic.parameters()]
    assert all(not torch.equal(b, a) for b, a in zip(before, after))
    assert not torch.equal(alpha0, algo.log_alpha.detach())
    assert all(np.isfinite(v) for v in logs.values())
    other = MASAC(cfg, 3, 10, 7, seed=9)
    other.load_state_dict(algo.state_dict())
    assert torch.equal(other.log_alpha, algo.log_alpha)
    obs = np.random.default_rng(1).normal(size=(4, 3, 10)).astype(np.float32)
    assert np.array_equal(other.act(obs, explore=True), algo.act(obs, explore=True))


@pytest.mark.slow
def test_masac_beats_random_on_the_tiny_world(tmp_path):
    assert_beats_random(*learn("masac", tmp_path))


def test_alpha_lr_zero_keeps_alpha_and_bad_settings_are_refused():
    from test_ddpg import make_batch

    from uavlds.config import ConfigError

    algo = MASAC(MASACConfig(batch_size=64, critic_hidden=16, pol_hidden=16, alpha_lr=0.0), 3, 10, 7, seed=0)
    algo.update_step(make_batch())
    assert torch.allclose(algo.log_alpha.exp(), torch.full((3,), 0.1))
    for bad in ({"critics": 3}, {"critics": 0}, {"alpha_lr": -1e-3}):
        with pytest.raises(ConfigError, match=next(iter(bad))):
            MASACConfig(**bad).validate()
