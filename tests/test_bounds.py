"""Bounds of both methods: hand-computed networks, sampled points, rounding, and tightness."""

from fractions import Fraction

import numpy as np
import pytest
from helpers import exact_forward, random_box, random_net, uniform
from hypothesis import given, settings
from hypothesis import strategies as st

from nnverify import compute_bounds
from nnverify.bounds import margin_layers
from nnverify.model.network import Dense, Network, ReLU, compose

METHODS = ["interval", "linear", "crown", "alpha"]


def tiny():
    # y = relu(x0 + x1) - relu(x0 - x1) ; hand-computed below
    return Network((Dense([[1.0, 1.0], [1.0, -1.0]], [0.0, 0.0]), ReLU(), Dense([[1.0, -1.0]], [0.0])))


def test_interval_hand_computed():
    lo, hi = compute_bounds(tiny(), np.array([0.0, 0.0]), np.array([1.0, 1.0]), method="interval")
    # h0 = x0 + x1 in [0, 2], h1 = x0 - x1 in [-1, 1] -> relu [0, 1]; y = h0 - h1 in [-1, 2]
    assert lo[0] == pytest.approx(-1.0, abs=1e-12) and hi[0] == pytest.approx(2.0, abs=1e-12)
    assert lo[0] <= -1.0 and hi[0] >= 2.0


def test_linear_hand_computed_is_tighter():
    lo, hi = compute_bounds(tiny(), np.array([0.0, 0.0]), np.array([1.0, 1.0]), method="linear")
    # true range: y = 2 min(x0, x1) + ... ; y(0,0) = 0, y(1,1) = 2, y(1,0) = 0, y(0,1) = 1: range [0, 2]
    assert lo[0] <= 0.0 and hi[0] >= 2.0
    assert lo[0] > -1.0 + 1e-6  # strictly better than the interval's -1


def test_crown_hand_computed_is_exact_here():
    # y = relu(x0 + x1) - relu(x0 - x1) on [0, 1]^2 has range [0, 2]. Backward: h0 = x0 + x1 >= 0 is
    # stable (exact), h1 in [-1, 1] has the upper line (h1 + 1) / 2 and the lower line 0 or h1; for the
    # lower bound of y the negative coefficient of relu(h1) takes the upper line:
    # y >= x0 + x1 - (x0 - x1 + 1) / 2 = x0 / 2 + 3 x1 / 2 - 1/2 >= -1/2.
    lo, hi = compute_bounds(tiny(), np.array([0.0, 0.0]), np.array([1.0, 1.0]), method="crown")
    llo, lhi = compute_bounds(tiny(), np.array([0.0, 0.0]), np.array([1.0, 1.0]), method="linear")
    assert lo[0] <= 0.0 and hi[0] >= 2.0
    assert lo[0] == pytest.approx(max(-0.5, llo[0]), abs=1e-9)
    assert hi[0] <= lhi[0] and hi[0] == pytest.approx(2.0, abs=1e-9)


def test_crown_is_tighter_than_linear_on_deeper_nets():
    rng = np.random.default_rng(7)
    wins = 0
    for _ in range(10):
        net = random_net(rng, [4, 20, 20, 20, 3])
        c = rng.normal(size=(50, 4))
        lo_l, hi_l = compute_bounds(net, c - 0.2, c + 0.2, method="linear")
        lo_c, hi_c = compute_bounds(net, c - 0.2, c + 0.2, method="crown")
        assert np.all(lo_c >= lo_l - 1e-9) and np.all(hi_c <= hi_l + 1e-9)
        wins += np.mean((hi_c - lo_c) < 0.99 * (hi_l - lo_l))
    assert wins / 10 > 0.5  # most output bounds are strictly tighter


def test_tanh_and_sigmoid_get_linear_bounds_with_crown():
    # y = f(x) - f(x) = 0: the interval image of f cannot see the cancellation, two parallel lines of
    # slope min f' nearly can: width ~ 2 a^3 against 2 tanh(a) for x in [-a, a]
    from nnverify.model.network import Sigmoid, Tanh

    for layer in (Tanh(), Sigmoid()):
        net = Network((Dense([[1.0], [1.0]], [0.0, 0.0]), layer, Dense([[1.0, -1.0]], [0.0])))
        lo_i, hi_i = compute_bounds(net, np.array([-0.1]), np.array([0.1]), method="interval")
        lo_c, hi_c = compute_bounds(net, np.array([-0.1]), np.array([0.1]), method="crown")
        assert lo_c[0] <= 0.0 <= hi_c[0]
        assert hi_c[0] - lo_c[0] < 0.05 * (hi_i[0] - lo_i[0]), type(layer).__name__


def test_single_affine_layer_is_exact_range():
    net = Network((Dense([[2.0, -3.0]], [1.0]),))
    for method in METHODS:
        lo, hi = compute_bounds(net, np.array([-1.0, 0.0]), np.array([1.0, 2.0]), method=method)
        assert lo[0] <= -7.0 and hi[0] >= 3.0
        assert lo[0] == pytest.approx(-7.0) and hi[0] == pytest.approx(3.0)


def test_batch_shapes():
    rng = np.random.default_rng(0)
    net = random_net(rng, [3, 5, 2])
    lo = rng.normal(size=(7, 3))
    for method in METHODS:
        out_lo, out_hi = compute_bounds(net, lo, lo + 0.1, method=method)
        assert out_lo.shape == (7, 2) and out_hi.shape == (7, 2)
        one_lo, one_hi = compute_bounds(net, lo[3], lo[3] + 0.1, method=method)
        assert one_lo.shape == (2,)
        assert np.allclose(one_lo, out_lo[3]) and np.allclose(one_hi, out_hi[3])


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10**6), depth=st.integers(1, 4), width=st.integers(1, 8),
       act=st.sampled_from(["relu", "tanh", "sigmoid", "leaky", ("relu", "tanh"), ("sigmoid", "leaky")]),
       box_width=st.sampled_from([1e-6, 0.01, 0.5, 3.0]))
def test_sampled_points_inside_bounds(seed, depth, width, act, box_width):
    rng = np.random.default_rng(seed)
    d = int(rng.integers(1, 6))
    sizes = [d] + [width] * depth + [int(rng.integers(1, 4))]
    net = random_net(rng, sizes, act)
    lo, hi = random_box(rng, d, box_width)
    x = np.vstack([uniform(rng, lo, hi, 10_000), lo, hi])
    y = net(x)
    results = {}
    for method in METHODS:
        out_lo, out_hi = compute_bounds(net, lo, hi, method=method)
        assert np.all(y >= out_lo) and np.all(y <= out_hi), method
        results[method] = (out_lo, out_hi)
    # each method is never looser than the one before it (up to the rounding slack)
    for loose, tight in (("interval", "linear"), ("linear", "crown")):
        (ilo, ihi), (llo, lhi) = results[loose], results[tight]
        tol = 1e-9 * (1 + np.abs(ilo) + np.abs(ihi))
        assert np.all(llo >= ilo - tol) and np.all(lhi <= ihi + tol), (loose, tight)


def test_many_boxes_at_once_contain_samples(rng):
    net = random_net(rng, [4, 16, 16, 3])
    c = rng.normal(size=(200, 4))
    r = rng.random((200, 4)) * 0.3
    for method in METHODS:
        lo, hi = compute_bounds(net, c - r, c + r, method=method)
        for i in range(0, 200, 20):
            y = net(uniform(rng, c[i] - r[i], c[i] + r[i], 2000))
            assert np.all(y >= lo[i]) and np.all(y <= hi[i])


def test_rounding_cancellation_is_covered():
    """Plain float64 loses the 1 in 1e16 + 1 - 1e16; a sound bound must still contain it."""
    net = Network((Dense([[1.0, 1.0, -1.0]], [0.0]),))
    x = np.array([1e16, 1.0, 1e16])
    naive = (x @ net.layers[0].W.T)[0]
    assert naive != 1.0  # the crafted case really fools plain arithmetic
    true = exact_forward(net.layers, x)[0]
    assert true == 1
    for method in METHODS:
        lo, hi = compute_bounds(net, x, x, method=method)
        assert lo[0] <= 1.0 <= hi[0]


def test_rounding_of_deep_point_box_contains_exact_value(rng):
    """Point boxes have no width to hide behind: the exact rational output must lie inside."""
    for seed in range(5):
        r = np.random.default_rng(seed)
        net = random_net(r, [3, 6, 6, 2], "relu", scale=3.0)
        x = r.normal(size=3) * 1e3
        exact = exact_forward(net.layers, x)
        for method in METHODS:
            lo, hi = compute_bounds(net, x, x, method=method)
            for j, v in enumerate(exact):
                assert Fraction(float(lo[j])) <= v <= Fraction(float(hi[j]))


def test_fused_layers_keep_exact_semantics():
    """3 * fl(1/3) is not 1: fusing must account for the rounding of the product."""
    third = 1.0 / 3.0
    a, b = Dense([[3.0]], [0.0]), Dense([[third]], [0.0])
    fused = compose(a, b)
    assert fused.W[0, 0] == 1.0  # float64 rounds the product to exactly 1
    x = np.array([2.0**60])
    exact = Fraction(2**60) * 3 * Fraction(third)
    assert exact != Fraction(2**60)
    net = Network((fused,))
    for method in METHODS:
        lo, hi = compute_bounds(net, x, x, method=method)
        assert Fraction(float(lo[0])) <= exact <= Fraction(float(hi[0]))


def test_margin_is_folded_into_the_last_layer():
    """Bounding y0 - y1 directly is tighter than subtracting the two intervals."""
    net = Network((Dense([[1.0], [1.0]], [0.0, 0.0]),))  # y0 = y1 = x
    layers = margin_layers(net, np.array([[1.0, -1.0]]), np.array([0.0]))
    from nnverify.bounds.interval import interval_bounds

    lo, hi = interval_bounds(layers, np.array([[0.0]]), np.array([[1.0]]))
    assert abs(lo[0, 0]) < 1e-12 and abs(hi[0, 0]) < 1e-12  # y0 - y1 == 0 exactly
    ylo, yhi = compute_bounds(net, np.array([0.0]), np.array([1.0]), method="interval")
    assert (ylo[0] - yhi[1]) < -0.99  # the interval difference would say [-1, 1]


def test_unknown_method_is_an_error():
    from nnverify.errors import OptionsError

    with pytest.raises(OptionsError, match="unknown bound method"):
        compute_bounds(tiny(), np.zeros(2), np.ones(2), method="magic")
