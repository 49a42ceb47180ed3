"""Fixtures: bundles exported from the learners' real (untrained) fusion actor (see pe_helpers)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from pe_helpers import SMALL, make_actor, make_meta

from policy_export.export import export_bundle
from uavlds.learn.actors import FusionActor


@pytest.fixture(scope="session")
def small_actor() -> FusionActor:
    return make_actor(SMALL.n_uavs)


@pytest.fixture(scope="session")
def small_bundle_master(tmp_path_factory: pytest.TempPathFactory, small_actor: FusionActor) -> Path:
    """A two-agent bundle (rollout parity set, every variant tried); copy it before changing it."""
    out = tmp_path_factory.mktemp("bundles") / "small"
    export_bundle(small_actor, make_meta(SMALL), out, variants=("fp16", "int8"))
    return out


@pytest.fixture
def small_bundle(tmp_path: Path, small_bundle_master: Path) -> Path:
    """A fresh copy of the two-agent bundle, free to tamper with."""
    return Path(shutil.copytree(small_bundle_master, tmp_path / "bundle"))
