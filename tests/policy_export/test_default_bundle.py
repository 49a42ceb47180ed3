"""The shipped bundle (bundles/default): current with this code's observation layout, and flying.

When the layout changes these tests fail: retrain and re-export it (docs/export.md,
"The shipped bundle").
"""

from __future__ import annotations

import numpy as np

from policy_export.bundle import load_bundle
from policy_export.cli import DEFAULT_BUNDLE
from uavlds.config import config_from_dict
from uavlds.env import VectorEnv
from uavlds.layout import ObservationLayout

REGENERATE = "bundles/default is stale: retrain and re-export it (docs/export.md, 'The shipped bundle')"


def test_layout_hash_is_current() -> None:
    bundle = load_bundle(DEFAULT_BUNDLE)  # also verifies every file's sha256 and the opset
    assert bundle.n_agents == 5
    assert bundle.manifest["layout"]["hash"] == ObservationLayout(5).hash, REGENERATE
    assert bundle.manifest["layout"] == ObservationLayout(5).to_dict(), REGENERATE


def test_records_how_it_was_trained() -> None:
    m = load_bundle(DEFAULT_BUNDLE).manifest
    assert m["algorithm"] in ("imahac", "maac")
    assert "bundles/default.train.yaml" in m["training"]["note"]
    assert m["training"]["run_config"]["world"] == m["world"]
    assert (DEFAULT_BUNDLE.parent / "default.train.yaml").is_file()
    assert m["training_steps"] > 0
    config_from_dict(m["world"])  # a valid world of this code


def test_acts_in_its_world() -> None:
    bundle = load_bundle(DEFAULT_BUNDLE)
    env = VectorEnv(4, config=config_from_dict(bundle.manifest["world"]), seed=3)
    obs = env.reset()
    seen = []
    for _ in range(50):
        actions = bundle.act(obs)
        assert actions.shape == (4, 5) and actions.dtype == np.int64
        assert ((actions >= 0) & (actions < 7)).all()
        seen.append(actions)
        obs, *_ = env.step(actions)
    assert len(np.unique(np.concatenate(seen))) > 1  # not a constant policy


def test_kept_variants_load_and_passed_the_gate() -> None:
    m = load_bundle(DEFAULT_BUNDLE).manifest
    env = VectorEnv(2, config=config_from_dict(m["world"]), seed=4)
    obs = env.reset()
    ref = load_bundle(DEFAULT_BUNDLE).act(obs)
    for variant, summary in m["variants"].items():
        if summary["kept"]:
            assert load_bundle(DEFAULT_BUNDLE, variant=variant).act(obs).shape == ref.shape
            assert summary["min_greedy_agreement"] >= 0.999


def test_delivers_in_its_world() -> None:
    """The shipped policy is trained to deliver: over 10 seeded episodes of its world it ships
    boxes (seeded draws, so the number is fixed for this bundle)."""
    from uavlds.evaluation import evaluate

    m = load_bundle(DEFAULT_BUNDLE).manifest
    result = evaluate(load_bundle(DEFAULT_BUNDLE, sample_seed=0), config_from_dict(m["world"]), 10, seed=0)
    assert result.summary()["score"]["mean"] > 2.0  # 4.3 when shipped; the heuristic 6
