"""The observation builder: every slice at known positions, and one kernel on every path."""

from __future__ import annotations

import numpy as np
import pytest

from uavlds import observation
from uavlds.layout import CARGO_BIG, CARGO_NONE, CARGO_SMALL, ObservationLayout
from uavlds.observation import build_observation

L = ObservationLayout(3)
S = L.slices


def scene(**over):
    """Three UAVs; agent 0 at (1, 2, 3) holding a small box, agent 1 a big box, agent 2 free."""
    args = dict(
        pos=np.array([[1.0, 2.0, 3.0], [4.0, 6.0, 3.0], [1.0, 2.0, 5.0]]),
        vel=np.array([[0.1, -0.2, 0.3], [0.0, 0.0, 0.0], [0.0, 0.0, -1.0]]),
        cargo=np.array([CARGO_SMALL, CARGO_BIG, CARGO_NONE]),
        ray_frac=np.ones((3, 9)),
        hubs=np.array([[1.0, 2.0, 0.0], [-2.0, 6.0, 0.0]]),
        big_box=np.array([1.0, 2.0, 5.0]),
        big_box_present=np.array(True),
        small_box=np.array([-2.0, 6.0, 5.0]),
        small_box_present=np.array(True),
        dest=np.array([[4.0, -2.0, 0.0], [1.0, 2.0, 0.0], [9.0, 9.0, 9.0]]),
        box_visible_range_u=15.0,
    )
    args.update(over)
    return args


def test_every_slice_at_known_positions() -> None:
    rays = np.ones((3, 9))
    rays[0, 2] = 0.4
    o = build_observation(**scene(ray_frac=rays))
    assert o.shape == (3, L.size) and o.dtype == np.float32
    a = o[0]
    ray = a[S["ray"]].reshape(9, 3)
    np.testing.assert_allclose(ray[2], [0.4, 0.0, 1.0], rtol=1e-6)  # hit: fraction, one-hot building
    np.testing.assert_array_equal(ray[0], [1.0, 1.0, 0.0])  # nothing
    np.testing.assert_array_equal(a[S["ins_pos"]], [1, 2, 3])
    np.testing.assert_allclose(a[S["ins_vel"]], [0.1, -0.2, 0.3], rtol=1e-6)
    np.testing.assert_array_equal(a[S["ins_cargo"]], [0, 1, 0])
    peers = a[S["peers"]].reshape(2, 7)
    np.testing.assert_array_equal(peers[0], [4, 6, 3, 5, 0, 0, 1])  # agent 1: 3-4-5 triangle, big
    np.testing.assert_array_equal(peers[1], [1, 2, 5, 2, 1, 0, 0])  # agent 2: 2 above, free
    np.testing.assert_array_equal(a[S["hub_pos"]], [1, 2, 0, -2, 6, 0])
    np.testing.assert_allclose(a[S["hub_dist"]], [3.0, np.sqrt(9 + 16 + 9)], rtol=1e-6)
    np.testing.assert_array_equal(a[S["box_pos"]], [1, 2, 5, -2, 6, 5])
    np.testing.assert_allclose(a[S["box_dist"]], [2.0, np.sqrt(9 + 16 + 4)], rtol=1e-6)
    np.testing.assert_allclose(a[S["dest"]], [4, -2, 0, np.sqrt(9 + 16 + 9)], rtol=1e-6)
    # Agent 2 holds nothing: its destination slot is zeros whatever ``dest`` says.
    np.testing.assert_array_equal(o[2, S["dest"]], 0.0)
    np.testing.assert_array_equal(o[2, S["peers"]].reshape(2, 7)[0], [1, 2, 3, 2, 0, 1, 0])


def test_boxes_out_of_range_or_absent_read_as_zeros() -> None:
    o = build_observation(**scene(box_visible_range_u=2.5, small_box_present=np.array(False)))
    np.testing.assert_array_equal(o[0, S["box_pos"]], [1, 2, 5, 0, 0, 0])  # big at 2.0 seen
    np.testing.assert_array_equal(o[1, S["box_pos"]], 0.0)  # big at 5.0 > 2.5, small absent
    np.testing.assert_array_equal(o[1, S["box_dist"]], 0.0)


def test_absent_peer_reads_as_zeros() -> None:
    o = build_observation(**scene(peer_present=np.array([True, False, True])))
    np.testing.assert_array_equal(o[0, S["peers"]].reshape(2, 7)[0], 0.0)
    assert o[0, S["peers"]].reshape(2, 7)[1, 3] == 2.0
    assert o[1, S["ins_pos"]][0] == 4.0  # its own observation is unaffected


def test_batched_leading_dims_and_out_buffer() -> None:
    one = build_observation(**scene())
    args = {
        k: (np.broadcast_to(v, (2, 4, *np.shape(v))) if k != "box_visible_range_u" else v)
        for k, v in scene().items()
    }
    out = np.zeros((2, 4, 3, L.size), np.float32)
    res = build_observation(**args, out=out)
    assert res is out
    np.testing.assert_array_equal(out[1, 3], one)


def test_pure_python_kernel_equals_the_compiled_one() -> None:
    rng = np.random.default_rng(0)
    b, n = 6, 5
    layout = ObservationLayout(n)
    arrays = (
        np.arange(b),
        rng.normal(size=(b, n, 3)) * 4,
        rng.normal(size=(b, n, 3)),
        rng.integers(0, 3, (b, n)),
        rng.random((b, n, 9)),
        rng.normal(size=(b, 2, 3)),
        rng.normal(size=(b, 3)) * 10,
        rng.random(b) < 0.5,
        rng.normal(size=(b, 3)) * 10,
        rng.random(b) < 0.5,
        rng.normal(size=(b, n, 3)),
        rng.random((b, n)) < 0.8,
    )
    fast = np.zeros((b, n, layout.size), np.float32)
    slow = np.zeros_like(fast)
    observation.observation_rows(*arrays, 15.0, fast)
    observation._observation_rows(*arrays, 15.0, slow)
    np.testing.assert_array_equal(fast, slow)


@pytest.mark.parametrize("n", [2, 5, 8])
def test_size_follows_the_layout(n: int) -> None:
    rng = np.random.default_rng(n)
    o = build_observation(
        rng.normal(size=(n, 3)),
        np.zeros((n, 3)),
        np.zeros(n, int),
        np.ones((n, 9)),
        np.zeros((2, 3)),
        np.zeros(3),
        np.array(False),
        np.zeros(3),
        np.array(False),
        np.zeros((n, 3)),
        15.0,
    )
    assert o.shape == (n, ObservationLayout(n).size) == (n, 36 + 7 * (n - 1) + 20)


def test_shared_modules_import_without_numba_gymnasium_or_torch() -> None:
    """flightlink imports these and must start fast: numba only on a kernel's first call."""
    import subprocess
    import sys

    code = (
        "import sys, uavlds.config, uavlds.layout, uavlds.observation, uavlds.geometry, uavlds.wire\n"
        "heavy = [m for m in ('numba', 'gymnasium', 'pettingzoo', 'torch') if m in sys.modules]\n"
        "assert not heavy, heavy\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
