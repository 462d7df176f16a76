"""Backward refinement of intermediate bounds, bounds handed down to child boxes, and bounding a
batch over several processes."""

import numpy as np
import pytest
from helpers import random_box, random_net, uniform
from hypothesis import given, settings
from hypothesis import strategies as st

from nnverify import verify
from nnverify.bounds.crown import crown_bounds
from nnverify.bounds.linear import linear_bounds
from nnverify.bounds.prior import Prior
from nnverify.model.network import Dense, Network, ReLU, forward_layers
from nnverify.search.frontier import Frontier
from nnverify.search.parallel import ParallelBound
from nnverify.spec import Box, Greater, Property


def cancelling():
    # x in [-1, 1]; h = relu(x); a = b = h - 0.4 in [-0.4, 0.6]; z = relu(a) - relu(b) + 0.5 (= 0.5).
    # relu(a) >= a (the adaptive lower line: 0.6 > 0.4) and relu(b) <= 0.6 (b + 0.4).
    # Backward: z >= a - 0.6 b - 0.24 + 0.5 = 0.4 h + 0.1 >= 0.1, so the last ReLU is stable.
    # Forward: z >= L(a) - 0.6 (U(b) + 0.4) + 0.5 with L(a) = 0 - 0.4 and U(b) = (x + 1) / 2 - 0.4,
    # i.e. 0.1 - 0.3 (x + 1) >= -0.5: the lower and upper lines of h never cancel. The interval bound,
    # which the forward method also takes, is 0.5 - 0.6 = -0.1: unstable either way.
    return (Dense([[1.0]], [0.0]), ReLU(), Dense([[1.0], [1.0]], [-0.4, -0.4]), ReLU(),
            Dense([[1.0, -1.0]], [0.5]), ReLU(), Dense([[1.0]], [0.0]))


def test_refinement_recovers_a_cancellation_by_hand():
    layers = cancelling()
    lo, hi = np.array([[-1.0]]), np.array([[1.0]])
    lin = linear_bounds(layers, lo, hi, keep=True)
    cro = crown_bounds(layers, lo, hi, keep=True)
    assert lin.pre[5][0][0, 0] == pytest.approx(-0.1, abs=1e-9)
    assert cro.pre[5][0][0, 0] == pytest.approx(0.1, abs=1e-9) and cro.pre[5][0][0, 0] <= 0.1
    assert cro.pre[5][1][0, 0] >= 0.5


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10**6), depth=st.integers(2, 5), width=st.integers(2, 24),
       box_width=st.sampled_from([1e-6, 0.05, 0.5, 2.0]))
def test_refined_and_handed_down_bounds_contain_sampled_points(seed, depth, width, box_width):
    rng = np.random.default_rng(seed)
    d = int(rng.integers(1, 5))
    net = random_net(rng, [d] + [width] * depth + [int(rng.integers(1, 4))], scale=2.0)
    layers = net.layers
    lo, hi = random_box(rng, d, box_width)
    # bound the parent, hand its bounds down (float32, outward) to one half of it
    parent = crown_bounds(layers, lo[None], hi[None], keep=True)
    prior = Prior(layers, d)
    known = prior.unpack(prior.pack(parent.pre))
    cut = int(rng.integers(d))
    c_lo, c_hi = lo.copy(), hi.copy()
    c_lo[cut] = 0.5 * (lo[cut] + hi[cut])
    x = np.vstack([uniform(rng, c_lo, c_hi, 3000), c_lo, c_hi])
    acts = forward_layers(layers, x, keep=True)
    with_prior = crown_bounds(layers, c_lo[None], c_hi[None], keep=True, prior=known)
    without = crown_bounds(layers, c_lo[None], c_hi[None], keep=True)
    for got in (with_prior, without):
        assert np.all(acts[-1] >= got.lower) and np.all(acts[-1] <= got.upper)
        for k, (p_lo, p_hi) in enumerate(got.pre):
            assert np.all(acts[k] >= p_lo) and np.all(acts[k] <= p_hi), k
    # the handed-down bounds are used: every layer's bounds lie inside them. (They need not be inside
    # the bounds found without them: tighter bounds can flip an adaptive lower line for the worse.)
    for k, got in enumerate(with_prior.pre):
        if known[k] is not None:
            assert np.all(got[0] >= known[k][0]) and np.all(got[1] <= known[k][1])


def test_prior_rounds_outward_to_float32():
    layers = (Dense(np.ones((3, 2)), np.zeros(3)), ReLU(), Dense(np.ones((1, 3)), np.zeros(1)))
    prior = Prior(layers, 2)
    assert prior.width == 6
    lo = np.array([[0.1, -1e-50, 1e300]])
    hi = np.array([[0.3, 1e-50, 3e300]])
    pre = [None, (lo, hi), None]
    (got_lo, got_hi) = prior.unpack(prior.pack(pre))[1]
    assert np.all(got_lo <= lo) and np.all(got_hi >= hi)
    assert got_lo[0, 0] > 0.1 - 1e-7 and got_hi[0, 0] < 0.3 + 1e-7  # one float32 step at most
    root = prior.unpack(prior.root(2))
    assert np.all(np.isneginf(root[1][0])) and np.all(np.isposinf(root[1][1])) and root[0] is None


def test_frontier_keeps_each_box_with_its_extra_row():
    f = Frontier(1, cap=100, extra=2)
    lo = np.arange(5.0)[:, None]
    f.push(lo, lo + 1, np.array([0, 1, 0, 1, 0]), np.hstack([lo, -lo]))
    got_lo, got_hi, depth, extra = f.pop(10)
    assert got_lo.shape == (5, 1) and len(f) == 0
    assert np.array_equal(extra[:, 0], got_lo[:, 0]) and np.array_equal(extra[:, 1], -got_lo[:, 0])
    assert list(depth) == [0, 0, 0, 1, 1]  # shallowest first


def test_parallel_bounds_equal_the_serial_ones(rng):
    net = random_net(rng, [3, 20, 20, 20, 2])
    c = rng.normal(size=(300, 3))
    lo, hi = c - 0.3, c + 0.3
    serial = crown_bounds(net.layers, lo, hi, keep=True)
    parallel = ParallelBound(crown_bounds, 3)(net.layers, lo, hi, keep=True)
    # the same arithmetic on the same rows: bit for bit
    assert np.array_equal(parallel.lower, serial.lower) and np.array_equal(parallel.upper, serial.upper)
    assert len(parallel.pre) == len(serial.pre)
    for (a, b), (p, q) in zip(serial.pre, parallel.pre):
        assert np.array_equal(p, a) and np.array_equal(q, b)
    assert np.array_equal(parallel.coef, serial.coef)


def test_one_and_two_processes_agree_on_a_search(rng):
    net = random_net(rng, [2, 16, 16, 2])
    prop = Property.of("p", (Box([-1, -1], [1, 1]),), Greater(0, 1), 2)
    one = verify(net, prop, jobs=1, precision=1e-3, timeout=30, batch_size=512)
    two = verify(net, prop, jobs=2, precision=1e-3, timeout=30, batch_size=512)
    assert one.status is two.status
    # both brackets hold the same true rate, so they overlap
    assert one.violation_rate.lower <= two.violation_rate.upper and two.violation_rate.lower <= one.violation_rate.upper
    if two.counterexample is not None:
        y = net(two.counterexample.input)
        assert y[0] <= y[1]


def test_jobs_must_be_positive():
    from nnverify.errors import OptionsError

    net = Network((Dense([[1.0], [2.0]], [0.0, 0.0]),))
    with pytest.raises(OptionsError, match="jobs"):
        verify(net, Property.of("p", (Box([0.0], [1.0]),), Greater(1, 0), 2), jobs=0)


def _verify_in_pool_worker(_):
    net = Network((Dense([[1.0, 0.0], [0.0, 1.0]], [0.0, 0.0]),))
    prop = Property.of("p", (Box([0.0, -1.0], [1.0, 1.0]),), Greater(0, 1), 2)
    return verify(net, prop, precision=1e-3, timeout=10, batch_size=512).violation_rate.lower


def test_verify_runs_inside_a_multiprocessing_pool_worker():
    # pool workers are daemonic and may not start processes: the search stays in the worker
    import multiprocessing

    with multiprocessing.get_context("fork").Pool(1) as pool:
        (lower,) = pool.map(_verify_in_pool_worker, [0])
    assert lower == pytest.approx(0.25, abs=2e-3)  # y0 <= y1 where x0 <= x1: a quarter of the box


def test_frontier_orders_by_key_and_returns_the_real_depth():
    """With partial volumes a box is keyed deeper than it is (its unproved part is small): it comes
    out after shallower keys, with its own depth."""
    f = Frontier(1, cap=100)
    lo = np.arange(4.0)[:, None]
    f.push(lo, lo + 1, np.array([1, 1, 1, 1]), key=np.array([5, 1, 3, 1]))
    got_lo, _, depth, _ = f.pop(3)
    assert sorted(got_lo[:, 0].tolist()) == [1.0, 2.0, 3.0] and list(depth) == [1, 1, 1]
    assert f.pop(3)[0][:, 0].tolist() == [0.0]


def test_a_full_frontier_keeps_its_last_boxes_compact_and_gives_them_back_whole():
    """Beyond ``cap`` the boxes with the largest keys wait without the leading columns of their rows
    (a parent's bounds) and come back with ``fill`` there, in key order across both tiers."""
    fill = np.array([-np.inf, np.inf], np.float32)
    f = Frontier(1, cap=3, extra=3, spill=3, fill=fill)
    lo = np.arange(6.0)[:, None]
    rows = np.hstack([lo, -lo, 10 + lo]).astype(np.float32)  # two prior columns, then a part
    f.push(lo, lo + 1, np.zeros(6, dtype=int), rows, key=np.array([5, 4, 3, 2, 1, 0]))
    assert len(f) == 6 and f.full.size == 3 and f.compact.size == 3 and f.limit == 6
    assert all(c[3].flags.owndata for c in f.compact.all())  # not views that keep the whole rows alive
    assert sorted(f.arrays(tail=1)[2][:, 0].tolist()) == [10, 11, 12, 13, 14, 15]
    got_lo, _, _, ex = f.pop(6)
    assert got_lo[:, 0].tolist() == [5, 4, 3, 2, 1, 0]  # smallest key first, through both tiers
    assert np.array_equal(ex[:3], rows[[5, 4, 3]])  # kept whole
    assert np.array_equal(ex[3:, :2], np.tile(fill, (3, 1))) and ex[3:, 2].tolist() == [12, 11, 10]


def test_evict_takes_the_boxes_with_the_largest_keys():
    f = Frontier(1, cap=100)
    lo = np.arange(4.0)[:, None]
    f.push(lo, lo + 1, np.zeros(4, dtype=int), key=np.array([2, 7, 0, 5]))
    assert f.evict(2)[0][:, 0].tolist() == [1.0, 3.0] and len(f) == 2


def test_a_frontier_past_its_limit_goes_depth_first_only_while_it_is():
    """(A decision's order, as before the compact tier: the choice is made again for each chunk.)"""
    f = Frontier(1, cap=2)
    for k in (0, 5, 4):
        f.push(np.array([[float(k)]]), np.array([[k + 1.0]]), np.zeros(1, dtype=int), key=np.array([k]))
    assert f.pop(2)[0][:, 0].tolist() == [5.0, 0.0]


def test_crowns_forward_pass_takes_intervals_for_the_last_two_layers_only_when_both_output_bounds_come_back():
    """With ``upper_needed`` the backward pass replaces both output bounds, so the forward pass stops
    before the last activation and affine layer, which take the interval rule: every bound entering a
    layer before them is still ``linear``'s, the outputs' forward bounds the interval image of the
    last two layers. Without it the forward upper bounds are the answer, and they stay ``linear``'s."""
    from nnverify.bounds.crown import _forward
    from nnverify.bounds.interval import interval_bounds

    rng = np.random.default_rng(5)
    layers = random_net(rng, [3, 8, 8, 8, 2]).layers
    lo, hi = random_box(rng, 3, 0.5)
    lo, hi = lo[None], hi[None]
    full = linear_bounds(layers, lo, hi, keep=True)
    got, cut = _forward(layers, lo, hi, None, True)
    assert cut == len(layers) - 2 and len(got.pre) == len(layers) and got.pre[-1] is None
    for (a_lo, a_hi), (b_lo, b_hi) in zip(got.pre[:-1], full.pre[:-1]):
        assert np.array_equal(a_lo, b_lo) and np.array_equal(a_hi, b_hi)
    tail = interval_bounds(layers[-2:], *full.pre[-2], keep=True)
    both = crown_bounds(layers, lo, hi, keep=True)
    assert np.array_equal(both.pre[-1][0], tail.pre[-1][0]) and np.array_equal(both.pre[-1][1], tail.pre[-1][1])
    lower_only, cut = _forward(layers, lo, hi, None, False)
    assert cut == len(layers)
    assert np.array_equal(lower_only.lower, full.lower) and np.array_equal(lower_only.upper, full.upper)
    out = forward_layers(layers, uniform(rng, lo[0], hi[0], 2000))[-1]
    assert np.all(out >= both.lower) and np.all(out <= both.upper)


def test_the_lazy_forward_pass_stops_before_the_first_refined_relu_only_when_every_later_one_is_refined():
    """``lazy``: ``linear`` runs up to the affine layer before the first refined ReLU (the third
    activation), and past it each layer's bounds are the interval image of the refined ones; every
    bound, entering each layer and of the outputs, holds at sampled points. A tanh past that point
    (not refined: its bounds would be the interval image of interval images) keeps the full pass, as
    does a chain with no refined ReLU (two hidden layers)."""
    from nnverify.bounds.crown import _forward, _lazy_cut

    rng = np.random.default_rng(7)
    layers = random_net(rng, [3, 8, 8, 8, 8, 2]).layers  # Dense ReLU x4, Dense: the third ReLU is layers[5]
    assert _lazy_cut(layers) == 4
    assert _lazy_cut(random_net(rng, [3, 8, 8, 8, 8, 2], ("relu", "tanh")).layers) is None
    assert _lazy_cut(random_net(rng, [3, 8, 8, 2]).layers) is None
    from nnverify.model.layers import LeakyReLU

    steep = list(layers)
    steep[7] = LeakyReLU(2.0)  # refined, but relaxed by its interval image's constant lines: full pass
    assert _lazy_cut(steep) is None
    steep[7] = LeakyReLU(0.5)
    assert _lazy_cut(steep) == 4
    for _ in range(20):
        lo, hi = random_box(rng, 3, 0.5)
        lo, hi = lo[None], hi[None]
        full = linear_bounds(layers, lo, hi, keep=True)
        got, cut = _forward(layers, lo, hi, None, True, lazy=True)
        assert cut == 4 and all(p is None for p in got.pre[cut + 1:])
        for k in range(cut + 1):
            assert np.array_equal(got.pre[k][0], full.pre[k][0]) and np.array_equal(got.pre[k][1], full.pre[k][1])
        out = forward_layers(layers, uniform(rng, lo[0], hi[0], 2000), keep=True)
        for upper_needed in (True, False):
            b = crown_bounds(layers, lo, hi, keep=True, upper_needed=upper_needed, lazy=True)
            assert np.all(out[-1] >= b.lower) and np.all(out[-1] <= b.upper)
            for k, (p_lo, p_hi) in enumerate(b.pre):
                assert np.all(out[k] >= p_lo) and np.all(out[k] <= p_hi), k


def test_searches_use_the_lazy_variant_and_compute_bounds_the_full_one():
    from nnverify.bounds import METHODS, SEARCH, get_method

    assert get_method("crown", search=True) is SEARCH["crown"] and get_method("crown") is METHODS["crown"]
    assert get_method("alpha", search=True) is SEARCH["alpha"]
    assert get_method("linear", search=True) is METHODS["linear"]
    rng = np.random.default_rng(3)
    net = random_net(rng, [3, 8, 8, 8, 8, 2])
    lo, hi = random_box(rng, 3, 0.5)
    lo, hi = lo[None], hi[None]
    lazy = SEARCH["crown"](net.layers, lo, hi, keep=True)
    cut = crown_bounds(net.layers, lo, hi, keep=True, lazy=True)
    assert np.array_equal(lazy.lower, cut.lower) and np.array_equal(lazy.upper, cut.upper)
    full = METHODS["crown"](net.layers, lo, hi, keep=True)  # the full pass: other bounds past the cut
    assert not all(np.array_equal(a[1], b[1]) for a, b in zip(lazy.pre, full.pre))


def test_refinement_does_its_first_dense_step_by_hand_as_the_backward_pass_does_it():
    """_refine starts each unstable unit's rows at ``+-W[u]`` (the Dense step below the ReLU on the
    rows ``+-e_u``, exact) instead of running that step: its bounds are the generic backward pass's
    from the unit rows, to the bit, with a units mask and LeakyReLU too."""
    from nnverify.bounds.crown import CROWN, _backward, _refine
    from nnverify.bounds.linear import linear_bounds
    from nnverify.model.layers import LeakyReLU

    rng = np.random.default_rng(11)
    for trial in range(12):
        act = "leaky" if trial % 2 else "relu"
        layers = list(random_net(rng, [3, 6, 6, 6, 2], act).layers)
        if trial % 3 == 0:  # a units mask on the refined layer: passed units are not refined
            kind = LeakyReLU if act == "leaky" else ReLU
            mask = rng.random(6) < 0.5
            layers[5] = kind(units=mask) if kind is ReLU else kind(layers[5].alpha, units=mask)
        lo, hi = random_box(rng, 3, 1.0)
        lo, hi = np.stack([lo, lo + 0.1]), np.stack([hi, hi + 0.2])
        fwd = linear_bounds(layers, lo, hi, keep=True)
        data = [CROWN[type(layer)].data(layer, fwd.pre[k], fwd.pre[k + 1] if k + 1 < len(layers) else (fwd.lower, fwd.upper))
                for k, layer in enumerate(layers[:5])]
        got_lo, got_hi = _refine(layers, data, 5, fwd.pre[5], lo, hi)
        z_lo, z_hi = fwd.pre[5]
        want_lo, want_hi = z_lo.copy(), z_hi.copy()
        unstable = (z_lo < 0) & (z_hi > 0)
        if layers[5].units is not None:
            unstable &= layers[5].units
        for b, u in zip(*np.nonzero(unstable)):
            start = np.zeros((1, 2, 6))
            start[0, 0, u], start[0, 1, u] = 1.0, -1.0
            sub = [tuple(a[[b]] for a in dk) for dk in data]
            val, _, _ = _backward(layers[:5], sub, start, lo[[b]], hi[[b]])
            want_lo[b, u] = max(want_lo[b, u], val[0, 0])
            want_hi[b, u] = min(want_hi[b, u], -val[0, 1])
        assert np.array_equal(got_lo, want_lo) and np.array_equal(got_hi, want_hi)
        assert unstable.any() or trial  # the first net has units to refine
