"""Stacked MLP critics of the baselines, and the joint inputs of centralised critics.

One :class:`StackedMLP` holds several independent networks (one per agent, or two per agent
for twin critics) evaluated with batched matmuls, like the actors of
:mod:`uavlds.learn.common.nets`. Activations are agent-major, ``(N, B, features)``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
from torch import nn

from uavlds.learn.common.nets import StackedBatchNorm, StackedLinear, fp32_linear, leaky_relu, to_device
from uavlds.learn.common.replay import Batch, ReplayBuffer

StepResult = tuple[dict[str, float], np.ndarray | None]
"""What every off-policy learner's ``update_step(batch)`` returns: the step's logs, and each
transition's squared TD error averaged over agents (B,) where the learner feeds a prioritised
replay (MAAC, IMAHAC), else ``None``."""


class StackedMLP(nn.Module):
    """``n`` independent nets BN(in) -> FC -> LeakyReLU -> FC -> LeakyReLU -> FC(out):
    ``(n, B, in_dim) -> (n, B, out_dim)`` (float32 output).

    The input batch norm (affine-free, batch statistics in training mode) is the one MAAC
    puts in front of every network, so that baselines and MAAC see inputs scaled alike.
    """

    def __init__(self, n: int, in_dim: int, hidden: int, out_dim: int) -> None:
        super().__init__()
        self.norm = StackedBatchNorm(n, in_dim)
        self.fc1 = StackedLinear(n, in_dim, hidden)
        self.fc2 = StackedLinear(n, hidden, hidden)
        self.fc3 = StackedLinear(n, hidden, out_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = leaky_relu(self.fc1(self.norm(x)))
        h = leaky_relu(self.fc2(h))
        return fp32_linear(self.fc3, h)


def joint_obs(obs: torch.Tensor) -> torch.Tensor:
    """Every agent's observation side by side, once per agent: (N, B, D) -> (N, B, N*D)."""
    n, b, d = obs.shape
    return obs.transpose(0, 1).reshape(b, n * d).expand(n, b, n * d)


def joint_actions(own: torch.Tensor, others: torch.Tensor) -> torch.Tensor:
    """The joint action critic i is asked about: agent i's ``own[i]``, every other agent j's
    ``others[j]``. own, others (N, B, A) -> (N, B, N*A); slot j of row i is agent j's action.

    With ``own is others`` this is the joint action of the batch; MADDPG's policy step puts
    the differentiable sample of π_i in slot i of critic i and the replayed actions elsewhere.
    """
    n, b, a = own.shape
    eye = torch.eye(n, dtype=own.dtype, device=own.device).view(n, 1, n, 1)
    joint = eye * own.unsqueeze(2) + (1.0 - eye) * others.transpose(0, 1).unsqueeze(0)
    return joint.reshape(n, b, n * a)


def batch_tensors(batch: Batch, device: torch.device | None = None) -> tuple[torch.Tensor, ...]:
    """A replay batch as agent-major tensors on ``device`` (CPU by default; one host-to-device
    copy for the floats, :func:`uavlds.learn.common.nets.to_device`): obs, next_obs (N, B, D),
    act (N, B) int64, rew (N, B), done (B,)."""
    obs, next_obs, act, rew, done = to_device(
        [batch.obs, batch.next_obs, batch.act, batch.rew, batch.done], device or torch.device("cpu")
    )
    return (
        obs.transpose(0, 1).contiguous(),
        next_obs.transpose(0, 1).contiguous(),
        act.T.contiguous(),
        rew.T.contiguous(),
        done,
    )


def update_rounds(
    step: Callable[[Batch], StepResult],
    buffer: ReplayBuffer,
    batch_size: int,
    num_updates: int,
    rng: np.random.Generator,
    norm_rewards: bool,
) -> dict[str, float]:
    """``num_updates`` gradient steps, each on a fresh uniform batch; the last step's logs.

    Returns ``{}`` (no update) while the buffer holds fewer than ``batch_size`` transitions.
    """
    if len(buffer) < batch_size:
        return {}
    logs: dict[str, float] = {}
    for _ in range(num_updates):
        logs, _ = step(buffer.sample(batch_size, rng, norm_rewards))
    return logs
