"""The sum-tree against a brute-force prefix sum (property-based)."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from uavlds.learn.common.sumtree import SumTree


@settings(max_examples=60, deadline=None)
@given(
    capacity=st.integers(1, 70),
    ops=st.lists(st.tuples(st.integers(0, 69), st.floats(0.0, 100.0)), min_size=1, max_size=60),
    targets=st.lists(st.floats(0.0, 1.0, exclude_max=True), min_size=1, max_size=20),
)
def test_sumtree_matches_brute_force(capacity, ops, targets):
    tree = SumTree(capacity)
    ref = np.zeros(capacity)
    idx = np.array([i % capacity for i, _ in ops])
    vals = np.array([v for _, v in ops])
    # apply in two batches to exercise batched updates, repeated indices included
    half = len(ops) // 2
    for a, b in ((0, half), (half, len(ops))):
        tree.update(idx[a:b], vals[a:b])
        for i, v in zip(idx[a:b], vals[a:b]):
            ref[i] = v
    np.testing.assert_allclose(tree.leaves, ref)
    assert np.isclose(tree.total, ref.sum())
    if ref.sum() == 0:
        return
    u = np.array(targets) * tree.total
    got = tree.find(u)
    cum = np.cumsum(ref)
    # leaf i covers [cum[i] - v_i, cum[i]); the tree's and numpy's sums round differently, so
    # a target within round-off of a boundary may land on either side of it
    tol = 1e-9 * tree.total
    lo, hi = cum[got] - ref[got], cum[got]
    assert ((lo - tol <= u) & (u <= hi + tol)).all()
    assert (ref[got] > 0).all()
