"""Decentralised actors: agent i's logits from its own observation only.

Both take and return agent-major tensors in ``forward_stacked`` (``(N, B, D) -> (N, B, 7)``)
and batch-major ones in ``forward`` (``(B, N, D) -> (B, N, 7)``, the export signature).
``agent(i)`` returns agent i's actor alone as a module of standard layers, ``(B, D) -> (B, 7)``.
"""

from __future__ import annotations

import torch
from torch import nn

from uavlds.layout import ObservationLayout
from uavlds.learn.common.nets import StackedBatchNorm, StackedLinear, fp32_linear, leaky_relu


class StackedActor(nn.Module):
    """Batch-major wrapper shared by the actors below."""

    def forward_stacked(self, obs: torch.Tensor) -> torch.Tensor:  # pragma: no cover - abstract
        raise NotImplementedError

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """(B, N, D) float32 -> (B, N, 7) logits."""
        return self.forward_stacked(obs.transpose(0, 1)).transpose(0, 1)


class MLPActor(StackedActor):
    """MAAC's discrete policy (utils/policies.py): BatchNorm1d(affine=False) on the input,
    FC -> LeakyReLU -> FC -> LeakyReLU -> FC to the action logits."""

    def __init__(self, n_agents: int, obs_dim: int, n_actions: int, hidden: int = 128) -> None:
        super().__init__()
        self.norm = StackedBatchNorm(n_agents, obs_dim)
        self.fc1 = StackedLinear(n_agents, obs_dim, hidden)
        self.fc2 = StackedLinear(n_agents, hidden, hidden)
        self.fc3 = StackedLinear(n_agents, hidden, n_actions)

    def forward_stacked(self, obs: torch.Tensor) -> torch.Tensor:
        h = leaky_relu(self.fc1(self.norm(obs)), inplace=True)
        h = leaky_relu(self.fc2(h), inplace=True)
        return fp32_linear(self.fc3, h)

    def agent(self, i: int) -> nn.Module:
        return nn.Sequential(
            self.norm.agent(i),
            self.fc1.agent(i),
            nn.LeakyReLU(0.01),
            self.fc2.agent(i),
            nn.LeakyReLU(0.01),
            self.fc3.agent(i),
        ).eval()


class FusionActor(StackedActor):
    """IMAHAC's sensor-fusion actor (paper §4.2, eq. 1).

    The (batch-normalised, as in MAAC) observation is split into the paper's three sensor
    groups (ray-cast 27, INS 9, RADAR 48 for 5 UAVs), each group has its own encoder
    (FC -> LeakyReLU, ``sensor_hidden`` wide), the codes are concatenated, then
    FC1 -> LeakyReLU -> FC2 gives the 7 logits. With ``skip`` FC1 also sees the normalised
    observation next to the codes (our addition, off by default: the per-sensor encoders alone
    cannot combine sensors before FC1, e.g. the cargo in INS with the boxes and hubs in
    RADAR).
    """

    def __init__(
        self,
        n_agents: int,
        obs_dim: int,
        n_actions: int,
        hidden: int = 128,
        sensor_hidden: int = 64,
        skip: bool = False,
    ) -> None:
        super().__init__()
        layout = ObservationLayout(n_agents)
        if layout.size != obs_dim:
            raise ValueError(f"obs_dim {obs_dim} is not the layout's {layout.size} for {n_agents} UAVs")
        self.sensors = tuple((s.start, s.stop) for s in layout.sensor_slices.values())
        self.norm = StackedBatchNorm(n_agents, obs_dim)
        self.encoders = nn.ModuleList(
            StackedLinear(n_agents, stop - start, sensor_hidden) for start, stop in self.sensors
        )
        self.skip = skip
        fc1_in = sensor_hidden * len(self.sensors) + (obs_dim if skip else 0)
        self.fc1 = StackedLinear(n_agents, fc1_in, hidden)
        self.fc2 = StackedLinear(n_agents, hidden, n_actions)

    def forward_stacked(self, obs: torch.Tensor) -> torch.Tensor:
        x = self.norm(obs)
        codes = [
            leaky_relu(enc(x[..., a:b]), inplace=True) for enc, (a, b) in zip(self.encoders, self.sensors)
        ]
        if self.skip:
            codes.append(x.to(codes[0].dtype))
        h = leaky_relu(self.fc1(torch.cat(codes, dim=-1)), inplace=True)
        return fp32_linear(self.fc2, h)

    def agent(self, i: int) -> nn.Module:
        return _FusionAgent(
            self.norm.agent(i),
            [enc.agent(i) for enc in self.encoders],
            self.sensors,
            self.fc1.agent(i),
            self.fc2.agent(i),
            self.skip,
        ).eval()


class _FusionAgent(nn.Module):
    """One agent's fusion actor, ``(B, D) -> (B, 7)``, standard layers only (for ONNX)."""

    def __init__(self, norm, encoders, sensors, fc1, fc2, skip: bool) -> None:
        super().__init__()
        self.norm, self.encoders, self.sensors = norm, nn.ModuleList(encoders), sensors
        self.fc1, self.fc2, self.act, self.skip = fc1, fc2, nn.LeakyReLU(0.01), skip

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x = self.norm(obs)
        codes = [self.act(enc(x[..., a:b])) for enc, (a, b) in zip(self.encoders, self.sensors)]
        if self.skip:
            codes.append(x)
        return self.fc2(self.act(self.fc1(torch.cat(codes, dim=-1))))
