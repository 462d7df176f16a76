"""CROWN's LeakyReLU lines (nnverify.bounds.relax.leaky_lines): valid for the real function at the
ends and inside, bounds that contain exact outputs, tighter than the interval image they replace."""

import numpy as np
import pytest
from helpers import uniform

from nnverify import verify
from nnverify.bounds import get_method
from nnverify.bounds.relax import leaky_lines
from nnverify.model import exact
from nnverify.model.network import Dense, LeakyReLU, Network
from nnverify.spec import Box, Greater, Property


@pytest.mark.parametrize("alpha", [0.0, 0.01, 0.2, 1.0, 0.3333333333333333])
def test_the_lines_enclose_the_function_exactly(rng, alpha):
    from fractions import Fraction

    layer = LeakyReLU(alpha)
    lo = rng.normal(size=(200, 1)) * 10.0 ** rng.integers(-6, 6, size=(200, 1))
    hi = lo + np.abs(rng.normal(size=(200, 1))) * 10.0 ** rng.integers(-6, 6, size=(200, 1))
    ls, li, us, ui = leaky_lines(layer, lo, hi)
    a = Fraction(alpha)
    for i in range(200):
        for t in (0.0, 0.25, 0.5, 0.999, 1.0):
            z = Fraction(float(lo[i, 0])) + Fraction(t) * (Fraction(float(hi[i, 0])) - Fraction(float(lo[i, 0])))
            f = max(z, a * z)
            assert Fraction(float(ls[i, 0])) * z + Fraction(float(li[i, 0])) <= f
            assert Fraction(float(us[i, 0])) * z + Fraction(float(ui[i, 0])) >= f


@pytest.mark.parametrize("alpha", [0.01, 0.1, 2.0])
def test_crown_bounds_contain_exact_outputs_and_beat_the_interval_image(rng, alpha):
    d = 3
    layers = []
    sizes = [d, 12, 12, 2]
    for k, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(Dense(rng.normal(size=(b, a)) / np.sqrt(a), rng.normal(size=b) * 0.3))
        if k < len(sizes) - 2:
            layers.append(LeakyReLU(alpha))
    net = Network(tuple(layers))
    crown, interval = get_method("crown"), get_method("interval")
    widths = []
    for _ in range(20):
        c, r = rng.normal(size=d), rng.random(d) * 0.5
        b = crown(net.layers, (c - r)[None], (c + r)[None])
        ib = interval(net.layers, (c - r)[None], (c + r)[None])
        for x in uniform(rng, c - r, c + r, 5):
            y = exact.forward(net.layers, x)
            assert all(b.lower[0, j] <= float(y[j]) <= b.upper[0, j] for j in range(2))
        widths.append(((b.upper - b.lower) / (ib.upper - ib.lower)).mean())
    if alpha <= 1:
        assert np.mean(widths) < 0.9  # the lines do better than the interval image
    else:
        assert np.all(np.array(widths) <= 1 + 1e-12)


def test_partial_volumes_now_prove_parts_of_leaky_boxes(rng):
    first = (Dense(rng.normal(size=(8, 2)), rng.normal(size=8) * 0.3), LeakyReLU(0.05))
    W = rng.normal(size=(2, 8)) / 3
    x = uniform(rng, -np.ones(2), np.ones(2), 200_000)
    h = Network(first + (Dense(np.eye(8), np.zeros(8)),))(x)
    offset = np.median(h @ (W[0] - W[1]))  # the boundary y0 = y1 through the middle of the box
    net = Network(first + (Dense(W, np.array([-offset, 0.0])),))
    prop = Property.of("p", Box(-np.ones(2), np.ones(2)), Greater(0, 1), 2)
    share = prop.violates(net(x)).mean()
    r = verify(net, prop, timeout=None, max_boxes=500, precision=0.0, jobs=1)
    assert r.violation_rate.lower - 0.005 <= share <= r.violation_rate.upper + 0.005
    assert r.volumes.get("partial_safe", 0) + r.volumes.get("partial_violated", 0) > 0
