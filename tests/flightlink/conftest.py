"""Fixtures for the flightlink tests: policy bundles exported from an untrained actor.

Until a trained bundle ships, the tests fly the IMAHAC fusion actor with its initial weights,
exported by the project's own exporter (``policy_export.export.export_bundle``): the point is
the runtime around the model, not the model's skill.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from uavlds.config import WorldConfig, config_to_dict
from uavlds.layout import ObservationLayout

NEEDS_TORCH = "exporting a bundle needs torch (uavlds[export], Python 3.11)"
"""Why the bundle fixtures skip on the torch-free legs (``make test-torch-free``)."""
WORLD3 = WorldConfig(n_uavs=3)
"""The world of the fleet tests: three vehicles."""
WORLD2 = WorldConfig(n_uavs=2)
"""The world of the steered tests: two vehicles (each agent's export costs seconds)."""


def export_untrained(out: Path, world: WorldConfig, seed: int = 0, **export: Any) -> Path:
    """Export an untrained fusion actor for ``world`` as a bundle at ``out`` (``export``: more
    arguments of ``export_bundle``)."""
    torch = pytest.importorskip("torch", reason=NEEDS_TORCH)
    from policy_export.export import export_bundle
    from uavlds.learn.actors import FusionActor

    torch.manual_seed(seed)
    layout = ObservationLayout(world.n_uavs)
    actor = FusionActor(world.n_uavs, layout.size, 7).eval()
    meta = {
        "algo": "untrained",
        "seed": seed,
        "steps": 0,
        "world": config_to_dict(world),
        "config": config_to_dict(world),  # older key of the same metadata
        "code_revision": "test",
        "layout_hash": layout.hash,
    }
    rng = np.random.default_rng(seed)
    parity = {"random": rng.uniform(-8, 8, size=(500, layout.size)).astype(np.float32)}
    export_bundle(actor, meta, out, parity_obs=parity, **export)
    return out


@pytest.fixture(scope="session")
def bundle3(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A three-agent bundle (read-only: copy it before changing it)."""
    return export_untrained(tmp_path_factory.mktemp("bundles") / "untrained3", WORLD3)


@pytest.fixture(scope="session")
def bundle3_sampling(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The three-agent bundle exported with action_selection 'sample'."""
    return export_untrained(
        tmp_path_factory.mktemp("bundles") / "sampling3", WORLD3, action_selection="sample"
    )


@pytest.fixture
def bundle3_copy(tmp_path: Path, bundle3: Path) -> Path:
    """A fresh copy of the three-agent bundle, free to tamper with."""
    return Path(shutil.copytree(bundle3, tmp_path / "bundle"))


def steering_actor(n_agents: int):
    """A test actor steered by the world snapshot: agent i takes action round(hub x).

    Agent 0 reads the big hub's x, every other agent the small hub's x (so two vehicles can be
    sent towards each other). Logits ``-(x - j)^2`` pick action j = round(x) for x in 0..6;
    x above 7.5 makes every logit NaN (``0 * log(7.5 - x)``), to trigger the NaN rule.
    """
    import torch
    from torch import nn

    hub = ObservationLayout(n_agents).slices["hub_pos"].start

    class Steer(nn.Module):
        def __init__(self, feature: int) -> None:
            super().__init__()
            self.feature = feature
            self.register_buffer("actions", torch.arange(7, dtype=torch.float32))

        def forward(self, obs: torch.Tensor) -> torch.Tensor:
            x = obs[:, self.feature : self.feature + 1]
            return -((x - self.actions) ** 2) + 0.0 * torch.log(7.5 - x)

    class Fleet(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.agents = nn.ModuleList(Steer(hub if i == 0 else hub + 3) for i in range(n_agents))

        def agent(self, i: int) -> nn.Module:
            return self.agents[i]

        def forward(self, obs: torch.Tensor) -> torch.Tensor:
            return torch.stack([a(obs[:, i]) for i, a in enumerate(self.agents)], dim=1)

    return Fleet().eval()


@pytest.fixture(scope="session")
def steer2(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A two-agent steering bundle (see :func:`steering_actor`)."""
    pytest.importorskip("torch", reason=NEEDS_TORCH)
    from policy_export.export import export_bundle

    layout = ObservationLayout(WORLD2.n_uavs)
    meta = {
        "algo": "steering-test",
        "seed": 0,
        "steps": 0,
        "world": config_to_dict(WORLD2),
        "config": config_to_dict(WORLD2),
        "code_revision": "test",
        "layout_hash": layout.hash,
    }
    rng = np.random.default_rng(0)
    obs = rng.uniform(-6, 6, size=(300, layout.size)).astype(np.float32)
    out = tmp_path_factory.mktemp("bundles") / "steer2"
    export_bundle(steering_actor(WORLD2.n_uavs), meta, out, parity_obs={"random": obs})
    return out


@pytest.fixture(scope="session")
def compiled_kernels(bundle3: Path) -> None:
    """Run the observation builder once, so a numba compile does not stall the first decision
    (the ``flightlink`` CLI runs these kernels uncompiled; here they run in the test process)."""
    import numpy as np

    from flightlink.observe import Observer
    from flightlink.policy import Policy
    from uavlds.wire import WorldSnapshot

    policy = Policy(bundle3, 0)
    snap = WorldSnapshot(0.0, 0, 0, ((0, 0, 0), (1, 1, 0)), None, None, ((2, 2, 0, 3, 3, 1),))
    Observer(policy.world, 3, 0, 1.5).observe(np.zeros(3), np.zeros(3), snap, {}, 0.0, 1.0, None)
