"""The per-box work of a round (nnverify.search.kernel): the same in parts as in one piece, so a search
gives the same answer on any number of processes."""

import numpy as np

from nnverify import Box, Property, VerifyOptions, verify
from nnverify.bounds import get_method
from nnverify.bounds.prior import Prior
from nnverify.search.compiled import CompiledProperty
from nnverify.search.kernel import Kernel, Worked
from nnverify.search.parallel import ParallelBound
from nnverify.search.split import SPLITS
from nnverify.spec import Greater
from nnverify.spec.property import Polytope
from tests.helpers import random_net


def _setup(rng, n=400):
    net = random_net(rng, [3, 24, 24, 3])
    # two unsafe alternatives: y_0 >= y_1 and y_0 >= y_2, or y_2 >= y_1
    unsafe = (Polytope([[-1.0, 1.0, 0.0], [-1.0, 0.0, 1.0]], [0.0, 0.0]), Polytope([[0.0, 1.0, -1.0]], [0.0]))
    prop = Property("two", (Box([-1, -1, -1], [1, 1, 1]),), unsafe)
    compiled = CompiledProperty.of(net, prop)
    prior = Prior(compiled.layers, 3)
    kernel = Kernel(get_method("crown"), compiled, net, prop.unsafe, SPLITS["smear"], np.full(3, 2.0), prior, True, 6)
    lower = rng.uniform(-1, 0.8, size=(n, 3))
    upper = lower + rng.uniform(0, 0.2, size=(n, 3))
    upper[:10, 1] = lower[:10, 1]  # sides of width 0
    depth = rng.integers(0, 7, size=n)  # some at max_depth: leaves
    return compiled, kernel, lower, upper, depth


def _same(a, b):
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b, equal_nan=True)
    if isinstance(a, tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if a is None or b is None:
        return a is b
    # each part keeps the corners of its own first few halves: what counts is Worked.corners(), below
    return all(_same(getattr(a, f), getattr(b, f)) for f in vars(a) if f != "corners")


def test_a_batch_worked_in_parts_is_the_batch_worked_whole(rng):
    compiled, kernel, lower, upper, depth = _setup(rng)
    whole = kernel(compiled.layers, lower, upper, depth=depth)
    cuts = [0, 1, 150, 151, 400]  # a part of one box, and parts with no unknown box
    parts = Worked.concat(kernel(compiled.layers, lower[a:b], upper[a:b], depth=depth[a:b]) for a, b in zip(cuts, cuts[1:]))
    assert _same(parts, whole)
    assert all(_same(x, y) for x, y in zip(parts.children(), whole.children()))
    assert np.array_equal(parts.corners(), whole.corners())
    # and the fork pool's parts are the same again; the network's float outputs at the centres (which
    # only steer) may differ in the last bits where BLAS takes another path for fewer rows
    pooled = ParallelBound(kernel, 3)(compiled.layers, lower, upper, depth=depth)
    assert all(_same(getattr(pooled, f), getattr(whole, f)) for f in vars(whole) if f != "outputs")
    assert np.allclose(pooled.outputs, whole.outputs, rtol=1e-13, atol=1e-15)
    unknown = ~(whole.safe | whole.violated)
    assert whole.leaf.sum() > 0 and (~whole.leaf).sum() > 0 and whole.safe.any() and unknown.sum() == whole.hit.size
    # the lower halves lie below the upper ones, along the side each box is cut
    lo, hi = whole.low, whole.high
    assert np.all(lo.upper <= hi.upper) and np.all(lo.lower <= hi.lower) and np.all(lo.depth == hi.depth)


def test_one_process_and_two_give_the_same_violation_rate(rng):
    net = random_net(rng, [3, 24, 24, 3])
    prop = Property.of("g", (Box([-1, -1, -1], [1, 1, 1]),), Greater(0, 1), 3)
    one, two = (verify(net, prop, VerifyOptions(timeout=None, max_boxes=20_000, precision=0, jobs=j)) for j in (1, 2))
    assert one.boxes > 10_000 and 0 < one.violation_rate.lower < one.violation_rate.upper < 1
    # the same search, unless a centre's float output differs in its last bit between the part sizes
    # and steers a cut elsewhere (docs/soundness.md, "Several cores"): then both brackets still hold the
    # true rate (so they overlap) and close about as far
    if (one.violation_rate, one.volumes, one.boxes) != (two.violation_rate, two.volumes, two.boxes):
        a, b = one.violation_rate, two.violation_rate
        assert a.lower <= b.upper and b.lower <= a.upper and 0.8 < a.gap / b.gap < 1.25
