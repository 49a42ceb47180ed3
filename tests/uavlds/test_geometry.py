"""The ray-cast sensor against buildings."""

import numpy as np
import pytest

from uavlds import geometry
from uavlds.geometry import cast_rays

BUILDING = np.array([[1.0, -0.5, 0.0, 2.0, 0.5, 2.0]])


@pytest.mark.parametrize(
    ("pos", "expected"),
    [
        ((0.0, 0.0, 1.0), {0: 0.4}),  # forward ray hits the west face at 1.0 u of 2.5
        ((1.5, 0.0, 3.0), {8: 0.4}),  # downward ray hits the roof 1 u below
        ((1.5, 0.0, 5.0), {}),  # roof 3 u below: out of range
        ((1.5, 0.0, 1.0), dict.fromkeys(range(9), 0.0)),  # inside
        ((2.3, -1.0, 1.0), {3: np.sqrt(0.5) / 2.5}),  # the north-west ray meets the south face
    ],
)
def test_hit_fractions(pos, expected) -> None:
    rays = cast_rays(np.array([pos]), BUILDING, 2.5)[0]
    for k in range(9):
        if k in expected:
            assert rays[k] == pytest.approx(expected[k])
        else:
            assert rays[k] == 1.0, k


def test_batched_and_python_path_agree() -> None:
    rng = np.random.default_rng(0)
    pos = rng.uniform(-3, 3, (4, 5, 3))
    blds = np.tile(BUILDING, (4, 1, 1))
    out = cast_rays(pos, blds, 2.5)
    slow = np.empty((4, 5, 9))
    geometry._ray_rows(np.arange(4), pos, blds, geometry.RAY_DIRECTIONS_F64, 2.5, slow)
    np.testing.assert_array_equal(out, slow)
    assert out.shape == (4, 5, 9) and ((out >= 0) & (out <= 1)).all() and (out < 1).any()


def test_no_buildings_and_plain_lists() -> None:
    np.testing.assert_array_equal(cast_rays([[0.0, 0.0, 1.0]], [], 2.5), np.ones((1, 9)))
    rays = cast_rays([[0.0, 0.0, 1.0]], [tuple(BUILDING[0])], 2.5)
    assert rays[0, 0] == pytest.approx(0.4)


def test_one_uav_without_batch_dims() -> None:
    rays = cast_rays(np.array([0.0, 0.0, 1.0]), BUILDING, 2.5)
    assert rays.shape == (9,) and rays[0] == pytest.approx(0.4)
