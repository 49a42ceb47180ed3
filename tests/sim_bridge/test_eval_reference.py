"""The kinematic side of ``sim-bridge eval``: each world's mean over several draws of the moves."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from policy_export.bundle import load_bundle
from sim_bridge.eval.command import bundle_world, kinematic_reference, retained_line
from uavlds.evaluation import EvalResult, evaluate

ROOT = Path(__file__).resolve().parents[2]
BUNDLE = ROOT / "bundles" / "default"  # a sampled bundle (manifest action_selection: sample)


def test_the_kinematic_side_is_the_mean_of_its_draws(tmp_path: Path) -> None:
    short = tmp_path / "short.yaml"
    short.write_text("episode_steps: 60\n")
    world = bundle_world(BUNDLE, short, None)
    mean, draws = kinematic_reference(BUNDLE, world, episodes=3, seed=7, draws=3)
    assert len(draws) == 3 and mean.n_episodes == 3
    returns = np.stack([d.episodes["return_sum"] for d in draws])
    assert not np.allclose(returns[0], returns[1])  # the draws differ: the moves are sampled
    np.testing.assert_allclose(mean.episodes["return_sum"], returns.mean(0))
    # draw k is `uavlds eval` of the bundle with sample seed k, on the same worlds
    again = evaluate(load_bundle(BUNDLE, sample_seed=1), world, 3, 7)
    np.testing.assert_array_equal(again.episodes["return_sum"], returns[1])


def test_the_retained_line_compares_the_flown_episodes_with_the_draws_mean() -> None:
    def result(scores: list[float]) -> EvalResult:
        return EvalResult.from_records("x", [{"score": s} for s in scores])

    kinematic = result([10.0, 6.0, 8.0])
    first = result([12.0, 4.0, 20.0])
    line = retained_line(result([9.0, 6.0]), kinematic, [first, result([8.0, 8.0, 0.0])])
    # two episodes flown: 7.5 against the draws' mean 8.0 and the first draw's 8.0 on those two
    assert line.startswith("Score retained: 94% (7.50 flown against the kinematic 8.00, the mean of 2 draws")
    assert "first draw alone (8.00): 94%" in line
