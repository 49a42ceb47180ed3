"""Helpers of the policy_export tests: the learners' real (untrained) IMAHAC fusion actor.

``uavlds.learn.actors.FusionActor`` has the export contract of
``uavlds.learn.checkpoint.load_actor``: ``forward(obs (B, N, D)) -> (B, N, 7)`` and
``agent(i)`` a module ``(B, D) -> (B, 7)``.
"""

from __future__ import annotations

import numpy as np
import torch

from uavlds.config import WorldConfig, config_to_dict
from uavlds.layout import N_ACTIONS, ObservationLayout
from uavlds.learn.actors import FusionActor

SMALL = WorldConfig(n_uavs=2)
"""A two-UAV world keeps the number of exports (one per agent) small."""


def make_actor(n_agents: int, seed: int = 0) -> FusionActor:
    """An untrained fusion actor with non-trivial input statistics (as after some training)."""
    torch.manual_seed(seed)
    actor = FusionActor(n_agents, ObservationLayout(n_agents).size, N_ACTIONS)
    with torch.no_grad():
        actor.norm.running_mean.uniform_(-1, 1)
        actor.norm.running_var.uniform_(0.5, 4)
    return actor.eval()


def make_meta(cfg: WorldConfig, algo: str = "imahac") -> dict:
    return {
        "algo": algo,
        "seed": 0,
        "steps": 0,
        "config": config_to_dict(cfg),
        "code_revision": "test",
        "layout_hash": ObservationLayout(cfg.n_uavs).hash,
    }


def random_obs(n_agents: int, n: int = 2000, seed: int = 0) -> dict[str, np.ndarray]:
    """Uniform observations in [-8, 8] (beyond the map's extent), as a parity set."""
    rng = np.random.default_rng(seed)
    d = ObservationLayout(n_agents).size
    return {"random": rng.uniform(-8, 8, size=(n, d)).astype(np.float32)}
