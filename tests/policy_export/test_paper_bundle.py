"""The paper-world bundle (bundles/paper-maac): current with this code's layout, and delivering.

When the layout changes these tests fail: re-export it from a retrained checkpoint
(docs/export.md, "The paper-world bundle").
"""

from __future__ import annotations

from pathlib import Path

from policy_export.bundle import load_bundle
from uavlds.config import config_from_dict
from uavlds.evaluation import evaluate
from uavlds.layout import ObservationLayout

BUNDLE = Path(__file__).resolve().parents[2] / "bundles" / "paper-maac"
STALE = "bundles/paper-maac is stale: retrain and re-export it (docs/export.md, 'The paper-world bundle')"


def test_layout_is_current_and_world_is_the_papers() -> None:
    m = load_bundle(BUNDLE).manifest  # also verifies every file's sha256 and the opset
    assert m["layout"] == ObservationLayout(5).to_dict(), STALE
    world = config_from_dict(m["world"])
    assert (world.n_uavs, world.n_buildings, world.max_small, world.max_big) == (5, 3, 10, 10)
    assert world.episode_steps == 1000
    assert m["action_selection"] == "sample"


def test_delivers_in_the_paper_world() -> None:
    """Seeded draws on results/README.md's 10 evaluation worlds: 11.7 when exported."""
    m = load_bundle(BUNDLE).manifest
    policy = load_bundle(BUNDLE, sample_seed=1_000_000)
    result = evaluate(policy, config_from_dict(m["world"]), 10, seed=1_000_000)
    assert result.summary()["score"]["mean"] > 6.0  # the heuristic: 25, a random policy: 0
