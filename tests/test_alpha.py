"""Optimised ReLU lower slopes (nnverify.bounds.alpha): a hand-computed case, the optimiser's
gradient against finite differences, bounds that contain exact outputs, tightness on deep networks,
and the same verdicts as crown through the search."""

from fractions import Fraction

import numpy as np
import pytest
from helpers import exact_forward, random_net, uniform

from nnverify import Status, VerifyOptions, compute_bounds, verify
from nnverify.bounds import alpha
from nnverify.bounds.crown import CROWN, crown_bounds
from nnverify.bounds.linear import linear_bounds
from nnverify.model.network import Dense, Network, ReLU
from nnverify.spec.property import Box, Greater, Property


def relu_minus(sign=1.0):
    """``y = sign * (relu(x) - 0.4 x)``, the ``x`` carried by a unit that stays active on [-1, 2]."""
    return Network((Dense([[1.0], [1.0]], [0.0, 3.0]), ReLU(), Dense([[sign, -0.4 * sign]], [1.2 * sign])))


def test_the_best_slope_of_one_unit_is_found():
    """relu(x) - 0.4 x on [-1, 2] has minimum 0 (at x = 0). crown's adaptive lower line is z (u > -l):
    y >= 0.6 x >= -0.6, and the interval image gives -0.8; the slope 0.4 gives 0. Through a negative
    weight the same line bounds the negated network from above."""
    lo, hi = np.array([-1.0]), np.array([2.0])
    c_lo, _ = compute_bounds(relu_minus(), lo, hi, method="crown")
    a_lo, a_hi = compute_bounds(relu_minus(), lo, hi, method="alpha")
    assert c_lo[0] == pytest.approx(-0.6)
    assert -0.05 <= a_lo[0] <= 0.0 and a_hi[0] >= 1.2  # 0 up to where the few steps settle
    n_lo, n_hi = compute_bounds(relu_minus(-1.0), lo, hi, method="alpha")
    assert 0.0 <= n_hi[0] <= 0.05 and n_lo[0] <= -1.2


def _data(net, lo, hi):
    """crown's per-layer data for the boxes, as crown_bounds builds it (no refinement)."""
    fwd = linear_bounds(net.layers, lo, hi, keep=True)
    pre = [*fwd.pre, (fwd.lower, fwd.upper)]
    return [CROWN[type(layer)].data(layer, pre[k], pre[k + 1]) for k, layer in enumerate(net.layers)]


@pytest.mark.parametrize("s", [1.0, 1e20, 1e100])
def test_the_slope_is_found_at_any_scale(s):
    """The same network with its weights and box scaled by ``s``: alpha tightens it just as much (the
    search runs in float32 only where its numbers are small, so a large gradient does not overflow
    Adam's squares and stop the steps)."""
    net = relu_minus()
    scaled = Network((Dense([[1.0], [1.0]], [0.0, 3.0 * s]), ReLU(), Dense([[1.0, -0.4]], [1.2 * s])))
    assert np.array_equal(scaled(np.array([[2.0 * s]])), s * net(np.array([[2.0]])))  # exact scaling
    a_lo, _ = compute_bounds(scaled, np.array([-s]), np.array([2.0 * s]), method="alpha")
    c_lo, _ = compute_bounds(scaled, np.array([-s]), np.array([2.0 * s]), method="crown")
    assert c_lo[0] / s == pytest.approx(-0.6) and -0.05 <= a_lo[0] / s <= 0.0


def test_the_gradient_is_the_derivative_of_the_bound(rng):
    net = random_net(rng, [3, 8, 8, 2])
    c = rng.normal(size=(4, 3))
    lo, hi = c - 0.8, c + 0.8
    data = _data(net, lo, hi)
    lam = np.broadcast_to(np.vstack([np.eye(2), -np.eye(2)]), (4, 4, 2)).copy()
    relus = [k for k, layer in enumerate(net.layers) if type(layer) is ReLU and data[k][6].any()]
    assert relus
    slopes = {k: rng.random((4, 4, data[k][0].shape[1])) for k in relus}
    val, grad = alpha._value_and_gradient(net.layers, data, lam, slopes, lo, hi)
    h = 1e-6
    for k in relus:
        for unit in np.flatnonzero(data[k][6][0])[:3]:
            bumped = {j: s.copy() for j, s in slopes.items()}
            bumped[k][0, :, unit] += h
            moved, _ = alpha._value_and_gradient(net.layers, data, lam, bumped, lo, hi, gradient=False)
            assert np.allclose((moved[0] - val[0]) / h, grad[k][0, :, unit], atol=1e-4)


@pytest.mark.parametrize("act", ["relu", ("relu", "tanh"), ("leaky", "relu"), ("relu", "sigmoid")])
def test_bounds_contain_sampled_and_exact_outputs(rng, act):
    for _ in range(4):
        net = random_net(rng, [4, 12, 12, 12, 3], act)
        c = rng.normal(size=4)
        for w in (1e-7, 0.1, 1.0):
            lo, hi = compute_bounds(net, c - w, c + w, method="alpha")
            y = net(np.vstack([uniform(rng, c - w, c + w, 4000), c - w, c + w]))
            assert np.all(y >= lo) and np.all(y <= hi)
    for seed in range(3):  # point boxes of large values: the exact rational output inside
        r = np.random.default_rng(seed)
        net = random_net(r, [3, 6, 6, 6, 2], "relu", scale=3.0)
        x = r.normal(size=3) * 1e3
        lo, hi = compute_bounds(net, x, x, method="alpha")
        for j, v in enumerate(exact_forward(net.layers, x)):
            assert Fraction(float(lo[j])) <= v <= Fraction(float(hi[j]))


def test_tighter_than_crown_on_deep_networks(rng):
    widths = {"crown": [], "alpha": []}
    for _ in range(6):
        net = random_net(rng, [5, 24, 24, 24, 24, 3])
        c = rng.normal(size=(40, 5))
        for m in widths:
            lo, hi = compute_bounds(net, c - 0.3, c + 0.3, method=m)
            widths[m].append(hi - lo)
    crown, alpha_ = np.concatenate(widths["crown"]), np.concatenate(widths["alpha"])
    assert np.mean(alpha_) < 0.95 * np.mean(crown)  # measured 0.87 (the output rows' slopes only)
    assert np.mean(alpha_ <= crown * (1 + 1e-9) + 1e-12) > 0.95  # and hardly ever looser


def test_without_unstable_units_it_is_crown_bit_for_bit(rng):
    net = random_net(rng, [3, 6, 6, 2])
    c = rng.normal(size=(5, 3))
    lo, hi = c - 1e-9, c + 1e-9  # far too narrow for a unit to change sign (almost surely)
    a = alpha.alpha_bounds(net.layers, lo, hi)
    b = crown_bounds(net.layers, lo, hi)
    assert np.array_equal(a.lower, b.lower) and np.array_equal(a.upper, b.upper)


def test_the_search_gives_crown_verdicts(rng):
    for seed in range(6):
        r = np.random.default_rng(seed)
        net = random_net(r, [3, 10, 10, 10, 3])
        c = r.normal(size=3)
        prop = Property.of(f"p{seed}", Box(c - 0.5, c + 0.5), Greater(0, 1), 3)
        got = {m: verify(net, prop, VerifyOptions(method=m, decide=True, jobs=1, timeout=30)) for m in ("crown", "alpha")}
        assert got["crown"].status == got["alpha"].status != Status.UNKNOWN
        assert got["alpha"].boxes <= got["crown"].boxes
