"""Helpers of the policy_export tests: real (untrained) learner checkpoints, parity sets.

Actors come from checkpoints written by ``uavlds.learn.checkpoint`` and loaded with
``load_actor``, the path ``uavlds export`` takes: ``actor(obs (B, N, D)) -> (B, N, 7)`` and
``actor.agent(i)`` a module ``(B, D) -> (B, 7)``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from uavlds.config import WorldConfig
from uavlds.layout import ObservationLayout
from uavlds.learn.checkpoint import load_actor, write_untrained_checkpoint

SMALL = WorldConfig(n_uavs=2)
"""A two-UAV world keeps the number of exports (one per agent) small."""


def untrained(
    tmp_dir: Path, world: WorldConfig = SMALL, seed: int = 0, algo: str = "imahac", **algo_overrides
) -> tuple[nn.Module, dict]:
    """(actor, meta) of a freshly initialised checkpoint, with non-trivial input statistics.

    An untrained actor normalises with mean 0, variance 1; the statistics are drawn at random
    (as after some training) so that the exported normalisation is exercised too.
    """
    name = "-".join([algo, str(world.n_uavs), str(seed), *algo_overrides])
    path = write_untrained_checkpoint(tmp_dir / name, algo, world, seed, algo_overrides)
    actor, meta = load_actor(path)
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, buf in actor.named_buffers():
            if name.endswith("running_mean"):
                buf.copy_(torch.rand(buf.shape, generator=gen) * 2 - 1)
            elif name.endswith("running_var"):
                buf.copy_(torch.rand(buf.shape, generator=gen) * 3.5 + 0.5)
    return actor, meta


def random_obs(n_agents: int, n: int = 2000, seed: int = 0) -> dict[str, np.ndarray]:
    """Uniform observations in [-8, 8] (beyond the map's extent), as a parity set."""
    rng = np.random.default_rng(seed)
    d = ObservationLayout(n_agents).size
    return {"random": rng.uniform(-8, 8, size=(n, d)).astype(np.float32)}
