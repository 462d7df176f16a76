"""Adversarial review of CROWN's LeakyReLU lines: extreme bounds checked exactly, and CROWN bounds
of random LeakyReLU networks (2-4 hidden layers, refinement on) against exact rational outputs."""

import itertools
from fractions import Fraction

import numpy as np
import pytest

from nnverify.bounds.crown import crown_bounds
from nnverify.bounds.relax import leaky_lines
from nnverify.model import exact
from nnverify.model.network import Dense, LeakyReLU

MAXF = np.finfo(float).max
SUB = 5e-324
ALPHAS = [0.0, SUB, 1e-300, 1e-17, 0.01, 1 / 3, 0.5, 1 - 2.0**-53, 1.0]
ENDS = [SUB, 3 * SUB, 2.0**-1022, 1e-300, 1e-17, 1e-8, 0.1, 1.0, 3.0, 1e8, 1e154, 1e300, 1e308, MAXF, np.inf]


def _check(alpha, lo, hi):
    lo, hi = np.atleast_2d(np.asarray(lo, float)), np.atleast_2d(np.asarray(hi, float))
    with np.errstate(all="ignore"):
        ls, li, us, ui = leaky_lines(LeakyReLU(alpha), lo, hi)
    a = Fraction(alpha)
    for i in np.ndindex(lo.shape):
        for arr in (ls, li, us, ui):
            assert not np.isnan(arr[i]), (alpha, lo[i], hi[i])
        assert np.isfinite(ls[i]) and np.isfinite(us[i]) and li[i] == 0
        assert ui[i] != -np.inf
        pts = [v for v in (lo[i], 0.0, hi[i]) if np.isfinite(v) and lo[i] <= v <= hi[i]]
        for z in map(Fraction, pts):
            f = max(z, a * z) if a <= 1 else min(z, a * z)
            assert Fraction(ls[i]) * z <= f, ("lower", alpha, lo[i], hi[i], z)
            if np.isfinite(ui[i]):
                assert Fraction(us[i]) * z + Fraction(ui[i]) >= f, ("upper", alpha, lo[i], hi[i], z)
        # infinite ends: the slopes must still be right in the limit
        if hi[i] == np.inf and np.isfinite(ui[i]):
            assert us[i] >= 1
        if lo[i] == -np.inf:
            assert ls[i] == (1.0 if hi[i] > -lo[i] else alpha) or ls[i] in (alpha, 1.0)


@pytest.mark.parametrize("alpha", ALPHAS)
def test_extreme_ends(alpha):
    for l, u in itertools.product(ENDS, ENDS):
        _check(alpha, -l, u)  # unstable
        if l <= u and np.isfinite(u):
            _check(alpha, l, u)  # active
            _check(alpha, -u, -l)  # inactive
    _check(alpha, 0.0, 0.0)
    _check(alpha, -0.0, 1.0)
    _check(alpha, -1.0, -0.0)


def _net(rng, sizes, alpha, scale):
    layers = []
    for k, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(Dense(rng.normal(size=(b, a)) * scale / np.sqrt(a), rng.normal(size=b) * scale * 0.3))
        if k < len(sizes) - 2:
            layers.append(LeakyReLU(alpha))
    return layers


@pytest.mark.parametrize("alpha", [0.0, 1e-300, 0.01, 1.0, 3.0])
@pytest.mark.parametrize("depth", [2, 4])
@pytest.mark.parametrize("scale", [1e-150, 1.0, 1e30])
def test_crown_contains_exact(alpha, depth, scale):
    rng = np.random.default_rng(hash((alpha, depth, scale)) % 2**32)
    d = 3
    for _trial in range(2):
        layers = _net(rng, [d] + [10] * depth + [2], alpha, scale)
        c = rng.normal(size=(4, d))
        r = np.abs(rng.normal(size=(4, 1))) * rng.choice([1e-6, 0.1, 1.0, 5.0])
        lower, upper = c - r, c + r
        with np.errstate(all="ignore"):
            b = crown_bounds(layers, lower, upper)
        assert not np.any(np.isnan(b.lower)) and not np.any(np.isnan(b.upper))
        for n in range(4):
            pts = [lower[n] + (upper[n] - lower[n]) * rng.random(d) for _ in range(25)]
            pts += [np.where(np.array(s), upper[n], lower[n]) for s in itertools.product([0, 1], repeat=d)]
            for x in pts:
                x = np.clip(x, lower[n], upper[n])
                y = exact.forward(layers, x)
                for j, v in enumerate(y):
                    assert Fraction(b.lower[n, j]) <= v <= Fraction(b.upper[n, j]), (n, j, x)


def _frac_le(a, v, b):
    return (a == -np.inf or Fraction(a) <= v) and (b == np.inf or Fraction(b) >= v)


@pytest.mark.parametrize("alpha", [0.0, 0.01, 1.0, 2.0])
@pytest.mark.parametrize("scale", [1e60, 1e77, 1e100])
def test_crown_overflow_never_gives_a_wrong_finite_bound(alpha, scale):
    rng = np.random.default_rng(int(scale) % 2**32 + int(alpha * 100))
    d = 2
    for _trial in range(2):
        layers = _net(rng, [d, 6, 6, 6, 2], alpha, scale)
        c = rng.normal(size=(3, d))
        lower, upper = c - 1.0, c + 1.0
        with np.errstate(all="ignore"):
            b = crown_bounds(layers, lower, upper)
        assert not np.any(np.isnan(b.lower)) and not np.any(np.isnan(b.upper))
        for n in range(3):
            for s in itertools.product([0, 1], repeat=d):
                x = np.where(np.array(s), upper[n], lower[n])
                for t in (0.0, 0.3):
                    xx = x + t * (c[n] - x)
                    y = exact.forward(layers, xx)
                    for j, v in enumerate(y):
                        assert _frac_le(b.lower[n, j], v, b.upper[n, j]), (n, j, xx, b.lower[n, j], b.upper[n, j])
