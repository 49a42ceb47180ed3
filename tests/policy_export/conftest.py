"""Fixtures: a stand-in fusion actor with the learners' export contract, and bundles made from it.

The stand-in has the shape of the paper's sensor-fusion actor (one encoder per sensor group,
FC1, FC2, 7 logits) and the interface of ``uavlds.learn.checkpoint.load_actor``'s actor:
``forward(obs (B, N, D)) -> (B, N, 7)`` and ``agent(i)`` a module ``(B, D) -> (B, 7)``.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from policy_export.export import export_bundle
from uavlds.config import WorldConfig, config_to_dict
from uavlds.layout import N_ACTIONS, ObservationLayout


class StandInAgentActor(nn.Module):
    def __init__(self, layout: ObservationLayout, hidden: int = 64) -> None:
        super().__init__()
        self.sensors = [(s.start, s.stop) for s in layout.sensor_slices.values()]
        self.encoders = nn.ModuleList(nn.Linear(b - a, 32) for a, b in self.sensors)
        self.fc1 = nn.Linear(32 * len(self.sensors), hidden)
        self.fc2 = nn.Linear(hidden, N_ACTIONS)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        h = torch.cat([torch.relu(e(obs[:, a:b])) for e, (a, b) in zip(self.encoders, self.sensors)], -1)
        return self.fc2(torch.relu(self.fc1(h)))


class StandInActor(nn.Module):
    def __init__(self, n_agents: int, seed: int = 0) -> None:
        super().__init__()
        torch.manual_seed(seed)
        layout = ObservationLayout(n_agents)
        self.agents = nn.ModuleList(StandInAgentActor(layout) for _ in range(n_agents))

    def agent(self, i: int) -> nn.Module:
        return self.agents[i]

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.stack([a(obs[:, i]) for i, a in enumerate(self.agents)], dim=1)


def stand_in_meta(cfg: WorldConfig) -> dict:
    return {
        "algo": "standin",
        "seed": 0,
        "steps": 0,
        "config": config_to_dict(cfg),
        "code_revision": "test",
        "layout_hash": ObservationLayout(cfg.n_uavs).hash,
    }


def random_parity_obs(n_agents: int, n: int = 2000, seed: int = 0) -> dict[str, np.ndarray]:
    """Random observations in [-8, 8] (the range of positions in the default world)."""
    rng = np.random.default_rng(seed)
    d = ObservationLayout(n_agents).size
    return {"random": rng.uniform(-8, 8, size=(n, d)).astype(np.float32)}


SMALL = WorldConfig(n_uavs=2)
"""A two-UAV world keeps the number of exports (one per agent) small."""


@pytest.fixture(scope="session")
def small_actor() -> StandInActor:
    return StandInActor(SMALL.n_uavs)


@pytest.fixture(scope="session")
def small_bundle_master(tmp_path_factory: pytest.TempPathFactory, small_actor: StandInActor) -> Path:
    """A two-agent bundle with every variant tried; read-only, copy it before changing it."""
    out = tmp_path_factory.mktemp("bundles") / "small"
    export_bundle(
        small_actor,
        stand_in_meta(SMALL),
        out,
        variants=("fp16", "int8"),
        parity_obs=random_parity_obs(SMALL.n_uavs),
    )
    return out


@pytest.fixture
def small_bundle(tmp_path: Path, small_bundle_master: Path) -> Path:
    """A fresh copy of the two-agent bundle, free to tamper with."""
    return Path(shutil.copytree(small_bundle_master, tmp_path / "bundle"))
