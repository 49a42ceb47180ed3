"""Fixtures of the end-to-end tests: the scripted ferry bundle (see ``e2e_helpers``)."""

from __future__ import annotations

from pathlib import Path

import pytest
from e2e_helpers import export_greedy


@pytest.fixture(scope="session")
def ferry_bundle(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A two-agent bundle for ``EASY_WORLD`` that delivers (read-only)."""
    return export_greedy(tmp_path_factory.mktemp("bundles") / "ferry2")
