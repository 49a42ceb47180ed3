"""Gumbel-softmax with the straight-through estimator, for deterministic-gradient learners
(DDPG, MADDPG) on discrete actions.

Forward: the one-hot of ``argmax(logits + g)`` with g ~ Gumbel(0, 1), an exact sample of
``softmax(logits)``. Backward: the gradient of the relaxed sample
``y = softmax((logits + g) / temperature)`` (Jang et al. 2017, Maddison et al. 2017), which
is what the MADDPG reference code does for discrete actions. The value the critic sees is a
true one-hot action, the gradient a biased but low-variance estimate of it.
"""

from __future__ import annotations

import torch


def gumbel_noise(shape: torch.Size, generator: torch.Generator | None) -> torch.Tensor:
    """Standard Gumbel(0, 1) samples, ``-log(-log(u))`` with u ~ U(0, 1) kept off 0."""
    device = generator.device if generator is not None else None
    u = torch.rand(shape, generator=generator, device=device).clamp_(min=1e-20)
    return -torch.log(-torch.log(u).clamp_(max=-1e-20))


def straight_through(soft: torch.Tensor) -> torch.Tensor:
    """One-hot of ``argmax(soft)`` in the forward pass, the gradient of ``soft`` backwards."""
    hard = torch.nn.functional.one_hot(soft.argmax(-1), soft.shape[-1]).to(soft.dtype)
    return hard - soft.detach() + soft


def gumbel_softmax(
    logits: torch.Tensor, temperature: float = 1.0, generator: torch.Generator | None = None
) -> torch.Tensor:
    """A straight-through Gumbel-softmax sample of (..., A) logits: one-hot values, relaxed gradient."""
    y = torch.softmax((logits.float() + gumbel_noise(logits.shape, generator)) / temperature, dim=-1)
    return straight_through(y)
