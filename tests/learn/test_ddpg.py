"""DDPG: Gumbel-softmax straight-through, the losses on hand-made numbers, the update, learning."""

import numpy as np
import pytest
import torch
from baseline_helpers import assert_beats_random, learn

from uavlds.learn.common.gumbel import gumbel_noise, gumbel_softmax
from uavlds.learn.common.replay import Batch
from uavlds.learn.ddpg import DDPG, DDPGConfig, actor_loss, critic_loss, td_target

N, D, A = 3, 10, 7


def make_batch(b=64, seed=0) -> Batch:
    rng = np.random.default_rng(seed)
    return Batch(
        obs=rng.normal(size=(b, N, D)).astype(np.float32),
        act=rng.integers(0, A, (b, N)),
        rew=rng.normal(size=(b, N)).astype(np.float32),
        next_obs=rng.normal(size=(b, N, D)).astype(np.float32),
        done=(rng.random(b) < 0.2).astype(np.float32),
        index=np.arange(b),
    )


def test_gumbel_softmax_is_one_hot_forward_and_relaxed_backward():
    logits = torch.randn(5, A, requires_grad=True)
    w = torch.randn(A)
    y = gumbel_softmax(logits, 0.5, torch.Generator().manual_seed(3))
    assert torch.equal(y.detach().sum(-1), torch.ones(5)) and set(y.detach().unique().tolist()) <= {0.0, 1.0}
    (y * w).sum().backward()
    # the same noise, relaxed: softmax((logits + g) / T); its gradient is the estimator's
    g = gumbel_noise(logits.shape, torch.Generator().manual_seed(3))
    logits2 = logits.detach().clone().requires_grad_(True)
    soft = torch.softmax((logits2 + g) / 0.5, -1)
    (soft * w).sum().backward()
    torch.testing.assert_close(logits.grad, logits2.grad)
    assert torch.equal(y.detach().argmax(-1), soft.detach().argmax(-1))
    assert logits.grad.abs().sum() > 0


def test_gumbel_softmax_samples_the_softmax():
    logits = torch.tensor([[2.0, 0.0, -1.0]]).expand(20_000, 3)
    y = gumbel_softmax(logits, 1.0, torch.Generator().manual_seed(0))
    freq = y.mean(0)
    torch.testing.assert_close(freq, torch.softmax(logits[0], -1), atol=0.01, rtol=0)


def test_losses_on_hand_made_numbers():
    rew = torch.tensor([[1.0, -2.0]])
    next_q = torch.tensor([[10.0, 4.0]])
    done = torch.tensor([0.0, 1.0])
    # y = r + γ (1 - d) Q': bootstrapped where not done, the reward alone where done
    torch.testing.assert_close(td_target(rew, next_q, done, 0.9), torch.tensor([[10.0, -2.0]]))
    q = torch.tensor([[1.0, 3.0], [0.0, 0.0]])
    y = torch.tensor([[2.0, 1.0], [1.0, -1.0]])
    # agent 0: ((1-2)² + (3-1)²)/2 = 2.5; agent 1: (1 + 1)/2 = 1; summed over agents
    assert critic_loss(q, y).item() == pytest.approx(3.5)

    q_pi = torch.tensor([[1.0, 3.0], [2.0, 2.0]], requires_grad=True)
    logits = torch.full((2, 2, A), 2.0, requires_grad=True)
    loss = actor_loss(q_pi, logits, reg=0.1)
    # -mean Q per agent (-2, -2) plus 0.1 · mean(logits²) = 0.4 per agent
    assert loss.item() == pytest.approx(-4.0 + 0.8)
    loss.backward()
    # the actor ascends Q: d loss / d Q = -1/B; the regulariser pulls logits towards 0
    torch.testing.assert_close(q_pi.grad, torch.full((2, 2), -0.5))
    assert (logits.grad > 0).all()


def test_independent_critic_sees_only_its_own_agent():
    algo = DDPG(DDPGConfig(batch_size=16, critic_hidden=16, pol_hidden=16), N, D, A, seed=0)
    algo.critic.eval()
    obs, act = torch.randn(N, 8, D), torch.nn.functional.one_hot(torch.randint(0, A, (N, 8)), A).float()
    q = algo.q(algo.critic, obs, act, act)
    obs2 = obs.clone()
    obs2[1] += 5.0  # agent 1's observation only
    q2 = algo.q(algo.critic, obs2, act, act)
    assert torch.equal(q[0], q2[0]) and torch.equal(q[2], q2[2]) and not torch.equal(q[1], q2[1])


def test_update_moves_every_network_and_the_state_round_trips():
    cfg = DDPGConfig(batch_size=64, num_updates=2, critic_hidden=16, pol_hidden=16)
    algo = DDPG(cfg, N, D, A, seed=0)
    before = {
        k: [p.detach().clone() for p in getattr(algo, k).parameters()]
        for k in ("actor", "critic", "target_actor", "target_critic")
    }
    logs, _ = algo.update_step(make_batch())
    for k, params in before.items():
        assert any(not torch.equal(p, q) for p, q in zip(params, getattr(algo, k).parameters())), k
    assert all(np.isfinite(v) for v in logs.values())
    other = DDPG(cfg, N, D, A, seed=5)
    other.load_state_dict(algo.state_dict())
    obs = np.random.default_rng(1).normal(size=(4, N, D)).astype(np.float32)
    assert np.array_equal(other.act(obs, explore=True), algo.act(obs, explore=True))


@pytest.mark.slow
def test_ddpg_beats_random_on_the_tiny_world(tmp_path):
    assert_beats_random(*learn("ddpg", tmp_path))
