"""Fixtures for the flightlink tests: policy bundles exported from an untrained actor.

Until a trained bundle ships, the tests fly the IMAHAC fusion actor with its initial weights,
exported by the project's own exporter (``policy_export.export.export_bundle``): the point is
the runtime around the model, not the model's skill.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from uavlds.config import WorldConfig, config_to_dict
from uavlds.layout import ObservationLayout

WORLD3 = WorldConfig(n_uavs=3)
"""The world of the integration tests: three vehicles."""


def export_untrained(out: Path, world: WorldConfig, seed: int = 0) -> Path:
    """Export an untrained fusion actor for ``world`` as a bundle at ``out``."""
    import torch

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
    export_bundle(actor, meta, out, parity_obs=parity)
    return out


@pytest.fixture(scope="session")
def bundle3(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A three-agent bundle (read-only: copy it before changing it)."""
    return export_untrained(tmp_path_factory.mktemp("bundles") / "untrained3", WORLD3)


@pytest.fixture
def bundle3_copy(tmp_path: Path, bundle3: Path) -> Path:
    """A fresh copy of the three-agent bundle, free to tamper with."""
    return Path(shutil.copytree(bundle3, tmp_path / "bundle"))
