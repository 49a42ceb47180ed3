"""MADDPG (Lowe et al. 2017) for discrete actions: DDPG with centralised critics.

Critic i sees every agent's observation and action, Q_i(o_1..o_N, a_1..a_N), so the other
agents stop being a moving part of the environment during training; each actor still acts
on its own observation (CTDE). Actor i's gradient flows through critic i with its own action
replaced by the straight-through Gumbel-softmax sample of π_i and the others' actions taken
from the replay, as in the reference (openai/maddpg, maddpg/trainer/maddpg.py). Everything
else (losses, targets, Gumbel-softmax, hyper-parameters) is :mod:`uavlds.learn.ddpg`'s.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from uavlds.learn.common.critics import joint_actions, joint_obs
from uavlds.learn.ddpg import DDPG, DDPGConfig


@dataclass(frozen=True)
class MADDPGConfig(DDPGConfig):
    """MADDPG's hyper-parameters: DDPG's (Table 2: learning rates 0.01)."""


class MADDPG(DDPG):
    """DDPG whose critics are centralised (the only difference: :meth:`critic_input`)."""

    centralised = True

    def critic_input(self, obs: torch.Tensor, own: torch.Tensor, others: torch.Tensor) -> torch.Tensor:
        """Critic i's input [o_1..o_N, a_1..a_N] with agent i's action from ``own`` and
        agent j's from ``others``: obs (N, B, D), own/others (N, B, A) -> (N, B, N(D + A))."""
        return torch.cat([joint_obs(obs), joint_actions(own, others)], dim=-1)
