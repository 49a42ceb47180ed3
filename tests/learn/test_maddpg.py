"""MADDPG: the centralised critic's joint input and where the actors' gradients go."""

import numpy as np
import pytest
import torch
from baseline_helpers import assert_beats_random, learn

from uavlds.learn.common.critics import joint_actions, joint_obs
from uavlds.learn.ddpg import actor_loss
from uavlds.learn.maddpg import MADDPG, MADDPGConfig

N, D, A = 3, 6, 7


def test_joint_actions_put_own_in_slot_i_and_the_others_elsewhere():
    own = torch.arange(N * 2 * A, dtype=torch.float32).view(N, 2, A)
    others = -own - 1.0
    joint = joint_actions(own, others).view(N, 2, N, A)
    for i in range(N):
        for j in range(N):
            torch.testing.assert_close(joint[i, :, j], own[i] if i == j else others[j])
    obs = torch.randn(N, 2, D)
    jo = joint_obs(obs)
    assert jo.shape == (N, 2, N * D)
    for i in range(N):
        torch.testing.assert_close(jo[i].view(2, N, D), obs.transpose(0, 1))


def test_critic_is_centralised_and_actor_i_learns_only_through_critic_i():
    algo = MADDPG(MADDPGConfig(batch_size=8, critic_hidden=16, pol_hidden=16), N, D, A, seed=0)
    algo.critic.eval()
    algo.actor.eval()
    obs = torch.randn(N, 8, D)
    buf = torch.nn.functional.one_hot(torch.randint(0, A, (N, 8)), A).float()
    obs2 = obs.clone()
    obs2[2] += 3.0  # another agent's observation moves critic 0
    assert not torch.equal(algo.q(algo.critic, obs, buf, buf)[0], algo.q(algo.critic, obs2, buf, buf)[0])

    logits = algo.actor.forward_stacked(obs)
    soft = torch.softmax(logits, -1)  # a differentiable stand-in for the Gumbel sample
    q_pi = algo.q(algo.critic, obs, soft, buf)
    actor_loss(q_pi[:1], logits[:1], reg=0.0).backward()  # critic 0's term only
    for p in algo.actor.parameters():
        assert p.grad[0].abs().sum() > 0 and p.grad[1:].abs().sum() == 0


def test_update_runs_with_finite_losses():
    from test_ddpg import make_batch

    algo = MADDPG(MADDPGConfig(batch_size=64, critic_hidden=16, pol_hidden=16), 3, 10, 7, seed=0)
    logs, _ = algo.update_step(make_batch())
    assert all(np.isfinite(v) for v in logs.values()) and algo.updates == 1


@pytest.mark.slow
def test_maddpg_beats_random_on_the_tiny_world(tmp_path):
    assert_beats_random(*learn("maddpg", tmp_path))
