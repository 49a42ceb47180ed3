"""Per-agent networks evaluated for all agents at once.

Every agent has its own weights, but the weights are stacked along a leading agent axis and
applied with one batched matmul (``torch.baddbmm``), so N agents cost one kernel call, not N.
Activations are agent-major: ``(N, B, features)``.

Each stacked module can hand out agent ``i``'s slice as a plain torch module (``agent(i)``),
built from standard layers only (Linear, LeakyReLU, arithmetic), for ONNX export.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager

import torch
import torch.nn.functional as F
from torch import nn


class StackedLinear(nn.Module):
    """N independent ``nn.Linear(in_dim, out_dim)`` layers: ``(N, B, in) -> (N, B, out)``.

    Initialised like ``nn.Linear`` (uniform in ±1/sqrt(in_dim) for weight and bias).
    """

    def __init__(self, n: int, in_dim: int, out_dim: int, bias: bool = True) -> None:
        super().__init__()
        bound = 1.0 / math.sqrt(in_dim)
        self.weight = nn.Parameter(torch.empty(n, in_dim, out_dim).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(n, 1, out_dim).uniform_(-bound, bound)) if bias else None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.bias is None:
            return torch.bmm(x, self.weight)
        return torch.baddbmm(self.bias, x, self.weight)

    def agent(self, i: int) -> nn.Linear:
        """Agent ``i``'s layer as an ``nn.Linear`` (a copy)."""
        n, in_dim, out_dim = self.weight.shape
        lin = nn.Linear(in_dim, out_dim, bias=self.bias is not None)
        with torch.no_grad():
            lin.weight.copy_(self.weight[i].T)
            if self.bias is not None:
                lin.bias.copy_(self.bias[i, 0])
        return lin


class StackedBatchNorm(nn.Module):
    """N independent ``nn.BatchNorm1d(dim, affine=False)``: ``(N, B, dim) -> (N, B, dim)``.

    Same semantics as torch's: in training mode it normalises with the batch's mean and biased
    variance and moves the running estimates (unbiased variance) by ``momentum``; in eval mode
    it uses the running estimates. MAAC normalises every network input this way.
    """

    def __init__(self, n: int, dim: int, momentum: float = 0.1, eps: float = 1e-5) -> None:
        super().__init__()
        self.momentum, self.eps = momentum, eps
        self.register_buffer("running_mean", torch.zeros(n, 1, dim))
        self.register_buffer("running_var", torch.ones(n, 1, dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training:
            return (x - self.running_mean) * torch.rsqrt(self.running_var + self.eps)
        # mean and biased variance over the batch axis; torch.var_mean over a middle axis
        # is ~30x slower on CPU than these two reductions.
        mean = x.mean(1, keepdim=True)
        var = (x - mean).square().mean(1, keepdim=True)
        with torch.no_grad():
            b = x.shape[1]
            unbiased = var * (b / max(b - 1, 1))
            self.running_mean.lerp_(mean, self.momentum)
            self.running_var.lerp_(unbiased, self.momentum)
        return (x - mean) * torch.rsqrt(var + self.eps)

    def agent(self, i: int) -> nn.Module:
        """Agent ``i``'s normalisation with the running estimates (eval semantics)."""
        return Normalize(self.running_mean[i, 0], self.running_var[i, 0], self.eps)


class Normalize(nn.Module):
    """``(x - mean) / sqrt(var + eps)`` with fixed statistics: the eval form of a batch norm."""

    def __init__(self, mean: torch.Tensor, var: torch.Tensor, eps: float) -> None:
        super().__init__()
        self.register_buffer("mean", mean.detach().clone())
        self.register_buffer("inv_std", torch.rsqrt(var.detach() + eps))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) * self.inv_std


class StackedLayerNorm(nn.Module):
    """N independent ``nn.LayerNorm(dim)`` (with their own gain and bias)."""

    def __init__(self, n: int, dim: int, eps: float = 1e-5) -> None:
        super().__init__()
        self.eps = eps
        self.weight = nn.Parameter(torch.ones(n, 1, dim))
        self.bias = nn.Parameter(torch.zeros(n, 1, dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = F.layer_norm(x.float(), x.shape[-1:], eps=self.eps)
        return torch.addcmul(self.bias, x, self.weight)


def leaky_relu(x: torch.Tensor) -> torch.Tensor:
    """The nonlinearity of every MAAC network (slope 0.01, torch's default)."""
    return F.leaky_relu(x, 0.01)


def fp32_linear(layer: StackedLinear, x: torch.Tensor) -> torch.Tensor:
    """Apply ``layer`` in float32 even inside a bfloat16 autocast region.

    Used for output layers (Q values, logits): their FLOPs are negligible, and a bfloat16
    result (8-bit mantissa) would round a Q value of 50 to the nearest 0.25.
    """
    with torch.autocast("cpu", enabled=False):
        return layer(x.float())


def per_agent_clip_grad_norm_(params: list[nn.Parameter], max_norm: float) -> torch.Tensor:
    """Clip the gradient norm of each agent's slice of stacked parameters separately.

    Equivalent to calling ``clip_grad_norm_(agent_i_params, max_norm)`` for every agent, as
    MAAC does with one optimizer per policy. Returns the (N,) norms before clipping.
    """
    grads = [p.grad for p in params if p.grad is not None]
    sq = torch.stack([g.flatten(1).pow(2).sum(1) for g in grads]).sum(0)  # (N,)
    norms = sq.sqrt()
    coef = (max_norm / (norms + 1e-6)).clamp(max=1.0)
    for g in grads:
        g.mul_(coef.view(-1, *([1] * (g.dim() - 1))))
    return norms


def soft_update_(target: nn.Module, source: nn.Module, tau: float) -> None:
    """Polyak averaging of parameters (not buffers, as the reference): t <- (1 - tau) t + tau s."""
    with torch.no_grad():
        t_params = list(target.parameters())
        torch._foreach_lerp_(t_params, list(source.parameters()), tau)


@contextmanager
def one_thread() -> Iterator[None]:
    """Run the block on one torch thread.

    For per-step inference on a handful of rows: there a second thread saves nothing, and on
    a loaded machine every parallel region waits for a descheduled thread (measured: a
    (2, 4, 192) x (192, 128) bmm went from 8 µs to 0.4 ms at random).
    """
    prev = torch.get_num_threads()
    if prev == 1:
        yield
        return
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(prev)
