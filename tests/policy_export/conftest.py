"""Fixtures: bundles exported from a real untrained IMAHAC checkpoint (see pe_helpers)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from pe_helpers import untrained
from torch import nn

from policy_export.export import export_bundle


@pytest.fixture(scope="session")
def small_model(tmp_path_factory: pytest.TempPathFactory) -> tuple[nn.Module, dict]:
    """(actor, meta) of an untrained two-UAV IMAHAC checkpoint."""
    return untrained(tmp_path_factory.mktemp("checkpoints"))


@pytest.fixture(scope="session")
def small_actor(small_model) -> nn.Module:
    return small_model[0]


@pytest.fixture(scope="session")
def small_meta(small_model) -> dict:
    return small_model[1]


@pytest.fixture(scope="session")
def small_bundle_master(tmp_path_factory: pytest.TempPathFactory, small_actor, small_meta) -> Path:
    """A two-agent bundle (rollout parity set, every variant tried); copy it before changing it."""
    out = tmp_path_factory.mktemp("bundles") / "small"
    export_bundle(small_actor, small_meta, out, variants=("fp16", "int8"))
    return out


@pytest.fixture
def small_bundle(tmp_path: Path, small_bundle_master: Path) -> Path:
    """A fresh copy of the two-agent bundle, free to tamper with."""
    return Path(shutil.copytree(small_bundle_master, tmp_path / "bundle"))
