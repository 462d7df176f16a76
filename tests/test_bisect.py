"""Bisection of a batch of boxes: hand-computed halves, the leaves, and children that tile their parents."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from nnverify.search.split import bisect


def test_halves_of_two_boxes_by_hand():
    lower = np.array([[0.0, 0.0], [-1.0, 2.0]])
    upper = np.array([[1.0, 4.0], [1.0, 3.0]])
    h = bisect(lower, upper, np.array([0, 5]), np.array([1, 0]), max_depth=64)
    assert not h.leaf.any()
    # lower halves of both boxes first, then their upper halves
    assert np.array_equal(h.lower, [[0.0, 0.0], [-1.0, 2.0], [0.0, 2.0], [0.0, 2.0]])
    assert np.array_equal(h.upper, [[1.0, 2.0], [0.0, 3.0], [1.0, 4.0], [1.0, 3.0]])
    assert np.array_equal(h.depth, [1, 6, 1, 6])


def test_leaves_at_max_depth_and_on_sides_that_cannot_be_halved():
    a = 0.5
    b = np.nextafter(a, 1.0)  # no float strictly between a and b
    lower = np.array([[0.0, 0.0], [0.0, 0.0], [a, 0.0], [0.3, 0.0]])
    upper = np.array([[1.0, 1.0], [1.0, 1.0], [b, 1.0], [0.3, 1.0]])
    h = bisect(lower, upper, np.array([3, 2, 0, 0]), np.array([0, 0, 0, 0]), max_depth=3)
    assert h.leaf.tolist() == [True, False, True, True]  # depth 3; cut; adjacent floats; zero width
    assert np.array_equal(h.lower, [[0.0, 0.0], [0.5, 0.0]]) and np.array_equal(h.upper, [[0.5, 1.0], [1.0, 1.0]])
    assert h.depth.tolist() == [3, 3]


def test_nothing_to_cut_gives_no_children():
    lower, upper = np.zeros((2, 3)), np.ones((2, 3))
    h = bisect(lower, upper, np.array([1, 1]), np.array([0, 2]), max_depth=1)
    assert h.leaf.all() and h.lower.shape == (0, 3) and h.upper.shape == (0, 3) and h.depth.shape == (0,)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10**6), n=st.integers(1, 12), d=st.integers(1, 5),
       scale=st.sampled_from([1e-300, 1e-9, 1.0, 1e300]))
def test_children_tile_their_parents(seed, n, d, scale):
    rng = np.random.default_rng(seed)
    lower = rng.uniform(-1, 1, (n, d)) * scale
    upper = lower + rng.uniform(0, 1, (n, d)) * scale * (rng.random((n, d)) > 0.2)
    dims = rng.integers(0, d, n)
    h = bisect(lower, upper, rng.integers(0, 4, n), dims, max_depth=3)
    k = int((~h.leaf).sum())
    assert h.lower.shape == (2 * k, d)
    lo, hi, dim = lower[~h.leaf], upper[~h.leaf], dims[~h.leaf]
    left = (h.lower[:k], h.upper[:k])
    right = (h.lower[k:], h.upper[k:])
    rows = np.arange(k)
    # inside the parent, meeting at one cut strictly inside the chosen side, equal on every other side
    assert np.array_equal(left[0], lo) and np.array_equal(right[1], hi)
    cut = left[1][rows, dim]
    assert np.array_equal(cut, right[0][rows, dim]) and np.all(lo[rows, dim] < cut) and np.all(cut < hi[rows, dim])
    other = np.ones((k, d), dtype=bool)
    other[rows, dim] = False
    assert np.array_equal(left[1][other], hi[other]) and np.array_equal(right[0][other], lo[other])
