"""IMAHAC's additions to MAAC (paper §4): the critic's dissimilarity layer and head term.

IMAHAC is MAAC plus four switches of :class:`uavlds.learn.maac.MAACConfig`; the other three
pieces live next to what they change: the sensor-fusion actor in :mod:`uavlds.learn.actors`,
Pre-LN in the critic head (:mod:`uavlds.learn.maac`), TT-PER in
:mod:`uavlds.learn.common.replay`. :data:`IMAHAC_SWITCHES` turns all four on.

Which embedding the dissimilarity uses: the *state* embeddings SE (paper eq. 2 names SE_i and
SE_n). The query agent's own side must not contain its action, or the counterfactual baseline
``b = Σ_a π(a|o_i) Q_i(o, (a, a_-i))`` would need one critic pass per action instead of one;
using SE for the other agents as well keeps the layer a function of what the agents observe,
which is what the paper motivates it with ("agents with distinct observation patterns").

The head-dissimilarity regulariser (paper l.143, "the cosine distance between the outputs of
different attention heads as a regularization term"): :func:`head_cosine_mean` of the
attention heads' outputs, weighted by ``MAACConfig.head_dissim_reg`` in the critic loss, so
that minimising the loss spreads the heads apart.
"""

from __future__ import annotations

import torch
from torch import nn

from uavlds.learn.common.nets import StackedLinear, leaky_relu

IMAHAC_SWITCHES = {"fusion_actor": True, "dissimilarity": True, "pre_ln": True, "tt_per": True}
"""The MAACConfig fields that make MAAC into IMAHAC; each one off gives MAAC's piece back."""


class _Gram(torch.autograd.Function):
    """x (B, N, H) -> x xᵀ (B, N, N), with a backward for small N.

    torch's backward of the bmm is two batched products with an inner dimension of N = 5,
    which its GEMM runs ~6x slower than ``grad_x = (g + gᵀ) x`` as N multiply-adds over
    (B, N, H) (measured: 2.6 against 0.9 ms forward + backward for B = 1024, H = 128).
    """

    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:
        ctx.save_for_backward(x)
        return torch.bmm(x, x.transpose(1, 2))

    @staticmethod
    def backward(ctx, g: torch.Tensor) -> torch.Tensor:
        (x,) = ctx.saved_tensors
        s = g + g.transpose(1, 2)
        grad = s[:, :, :1] * x[:, :1]
        for j in range(1, x.shape[1]):
            grad.addcmul_(s[:, :, j : j + 1], x[:, j : j + 1])
        return grad


def dissimilarity_weights(se: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """relu(-cos(SE_i, SE_j)) for every ordered pair of agents (paper eq. 2, negatives to zero).

    Args:
        se: (N, B, H) state embeddings.
    Returns:
        (B, N, N) weights; entry [b, i, j] weighs agent j's embedding for agent i
        (the diagonal is relu(-1) = 0: an agent never weighs itself).
    """
    dots = _Gram.apply(se.float().transpose(0, 1))  # (B, N, N) in float32
    norms = dots.diagonal(dim1=1, dim2=2).clamp(min=eps * eps).sqrt()  # ||SE_i||: the diagonal
    cos = dots / torch.clamp(norms.unsqueeze(2) * norms.unsqueeze(1), min=eps)
    return torch.relu(-cos)


def head_cosine_mean(heads: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """Mean cosine between the outputs of every pair of attention heads h < h' (a scalar in
    [-1, 1], float32; 1 - it is the mean cosine distance, paper l.143).

    Args:
        heads: (N, B, heads, d_k) the heads' attention values of each agent and sample.
    """
    x = heads.float()
    u = x / x.norm(dim=-1, keepdim=True).clamp(min=eps)
    # Σ_{h != k} u_h·u_k = |Σ_h u_h|² - Σ_h |u_h|², with no (heads x heads) products
    pair_sum = u.sum(2).square().sum(-1) - u.square().sum((2, 3))  # (N, B), each pair twice
    h = heads.shape[2]
    return pair_sum.mean() / (h * (h - 1))


class DissimilarityLayer(nn.Module):
    """DV_i = LeakyReLU(FC_i(concat_{j != i} w_ij · SE_j)), ``(N, B, H) -> (N, B, out_dim)``.

    The paper gives no width for the FC; ``out_dim`` defaults to one attention head (32), which
    keeps IMAHAC's update within 1.3x of MAAC's (docs/learning.md).
    """

    def __init__(self, n_agents: int, hidden: int, out_dim: int) -> None:
        super().__init__()
        # FC_i's input is the concatenation over the other agents j != i; ``slot[i, j]`` is j's
        # block in it (the diagonal points anywhere: its weight w_ii is always 0).
        slot = [[j if j < i else max(j - 1, 0) for j in range(n_agents)] for i in range(n_agents)]
        self.register_buffer("slot", torch.tensor(slot, dtype=torch.long), persistent=False)
        self.fc = StackedLinear(n_agents, (n_agents - 1) * hidden, out_dim)
        self.active_pairs = torch.zeros((), dtype=torch.long)
        """Ordered pairs i != j with w_ij > 0 in the last forward, of ``total_pairs``."""
        self.total_pairs = 0

    def active_fraction(self) -> float:
        """Share of the ordered pairs of agents (i != j) over the last forward's samples whose
        weight w_ij is non-zero (0 before any forward)."""
        return int(self.active_pairs) / self.total_pairs if self.total_pairs else 0.0

    @torch.no_grad()
    def active_samples(self, x: torch.Tensor) -> torch.Tensor:
        """Indices (R,) of the samples of ``x`` (N, B, H) where some pair's cosine may be < 0.

        Conservative: a pair counts when its dot product is below 1e-4·|x_i||x_j|, so no
        sample with a non-zero weight in eq. 2's float32 cosines is missed (a sample let in by
        the margin only gets its weights, exactly 0, computed). The dots come from one batched
        product in x's own dtype: a product of two bfloat16 numbers is exact in the float32
        accumulator, whose rounding (about H·2^-24 of Σ|x_ik·x_jk|) is far below the margin,
        and rounding a dot to bfloat16 keeps its sign. 0.5 ms for 5 x 1024 x 128 in bfloat16,
        against 0.8 ms for float32 products pair by pair (2 threads).
        """
        with torch.autocast(x.device.type, enabled=False):
            xb = x.transpose(0, 1)  # (B, N, H)
            dots = torch.bmm(xb, xb.transpose(1, 2)).float()  # (B, N, N)
        norms = dots.diagonal(dim1=1, dim2=2).clamp(min=0).sqrt()
        maybe_negative = dots < 1e-4 * norms.unsqueeze(2) * norms.unsqueeze(1)
        return maybe_negative.flatten(1).any(1).nonzero().squeeze(1)

    def forward(self, se: torch.Tensor, cos_of: torch.Tensor | None = None) -> torch.Tensor:
        """FC_i(concat_j w_ij SE_j) computed as sum_j w_ij (SE_j @ W_ij): one bmm, no gathers.

        ``cos_of`` (N, B, H'): what the weights' cosines compare, ``se`` itself when None.

        Only the samples with some w_ij > 0 go through the FC. In a sample whose weights are all
        0 (after the encoders' LeakyReLU the embeddings almost never point apart: 0-0.1 % of
        the samples of trained critics have a non-zero weight) DV_i is LeakyReLU(bias) and no
        gradient reaches SE or W, so leaving it out changes no value and no gradient. FC's
        weight still gets a (zero) gradient, so Adam's weight decay acts on it as before.
        """
        n, b, h = se.shape
        out_dim = self.fc.weight.shape[-1]
        src = se if cos_of is None else cos_of
        rows = self.active_samples(src)
        self.total_pairs = b * n * (n - 1)
        if len(rows) == 0:
            self.active_pairs = torch.zeros(
                (), dtype=torch.long
            )  # every weight is 0; the 0·ΣW gives W its zero gradient
            dv = self.fc.bias + 0.0 * self.fc.weight.sum()
            return leaky_relu(dv.to(se.dtype)).expand(n, b, out_dim)
        w = dissimilarity_weights(src[:, rows])  # (R, N_i, N_j)
        self.active_pairs = torch.count_nonzero(w.detach())  # w_ii = 0: only pairs i != j count
        blocks = self.fc.weight.view(n, n - 1, h, out_dim)
        w_ij = blocks[torch.arange(n, device=se.device).unsqueeze(1), self.slot]  # (N_i, N_j, H, O)
        w_by_j = w_ij.permute(1, 2, 0, 3).reshape(n, h, n * out_dim).to(se.dtype)
        p = torch.bmm(se[:, rows], w_by_j).view(n, len(rows), n, out_dim)  # SE_j @ W_ij: (N_j, R, N_i, O)
        dv_rows = (p * w.permute(2, 0, 1).unsqueeze(-1).to(p.dtype)).sum(0)  # (R, N_i, O)
        dv = dv_rows.new_zeros(b, n, out_dim).index_copy(0, rows, dv_rows)
        return leaky_relu(dv.transpose(0, 1) + self.fc.bias.to(dv.dtype), inplace=True)
