"""IMAHAC's additions to MAAC (paper §4): the dissimilarity layer of the critic.

IMAHAC is MAAC plus four switches of :class:`uavlds.learn.maac.MAACConfig`; the other three
pieces live next to what they change: the sensor-fusion actor in :mod:`uavlds.learn.actors`,
Pre-LN in the critic head (:mod:`uavlds.learn.maac`), TT-PER in
:mod:`uavlds.learn.common.replay`. :data:`IMAHAC_SWITCHES` turns all four on.

Which embedding the dissimilarity uses: the *state* embeddings SE (paper eq. 2 names SE_i and
SE_n). The query agent's own side must not contain its action, or the counterfactual baseline
``b = Σ_a π(a|o_i) Q_i(o, (a, a_-i))`` would need one critic pass per action instead of one;
using SE for the other agents as well keeps the layer a function of what the agents observe,
which is what the paper motivates it with ("agents with distinct observation patterns").
"""

from __future__ import annotations

import torch
from torch import nn

from uavlds.learn.common.nets import StackedLinear, leaky_relu

IMAHAC_SWITCHES = {"fusion_actor": True, "dissimilarity": True, "pre_ln": True, "tt_per": True}
"""The MAACConfig fields that make MAAC into IMAHAC; each one off gives MAAC's piece back."""


def dissimilarity_weights(se: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """relu(-cos(SE_i, SE_j)) for every ordered pair of agents (paper eq. 2, negatives to zero).

    Args:
        se: (N, B, H) state embeddings.
    Returns:
        (B, N, N) weights; entry [b, i, j] weighs agent j's embedding for agent i
        (the diagonal is relu(-1) = 0: an agent never weighs itself).
    """
    se = se.float()
    dots = torch.einsum("ibh,jbh->bij", se, se)
    norms = se.norm(dim=-1).transpose(0, 1)  # (B, N)
    cos = dots / torch.clamp(norms.unsqueeze(2) * norms.unsqueeze(1), min=eps)
    return torch.relu(-cos)


class DissimilarityLayer(nn.Module):
    """DV_i = LeakyReLU(FC_i(concat_{j != i} w_ij · SE_j)), ``(N, B, H) -> (N, B, out_dim)``.

    The paper gives no width for the FC; ``out_dim`` defaults to one attention head (32), which
    keeps IMAHAC's update within 1.3x of MAAC's (docs/learning.md).
    """

    def __init__(self, n_agents: int, hidden: int, out_dim: int) -> None:
        super().__init__()
        others = [[j for j in range(n_agents) if j != i] for i in range(n_agents)]
        self.register_buffer("others", torch.tensor(others, dtype=torch.long), persistent=False)
        self.fc = StackedLinear(n_agents, (n_agents - 1) * hidden, out_dim)

    def forward(self, se: torch.Tensor) -> torch.Tensor:
        n, b, h = se.shape
        w = dissimilarity_weights(se)  # (B, N, N)
        rows = torch.arange(n, device=se.device).unsqueeze(1)
        w_others = w[:, rows, self.others].permute(1, 0, 2)  # (N, B, N-1): w[b, i, others[i, k]]
        se_others = se[self.others]  # (N, N-1, B, H)
        weighted = (w_others.transpose(1, 2).unsqueeze(-1).to(se.dtype) * se_others).permute(0, 2, 1, 3)
        return leaky_relu(self.fc(weighted.reshape(n, b, (n - 1) * h)))
