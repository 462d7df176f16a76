"""Falsification by projected gradient descent: it finds violations that uniform sampling misses."""

import numpy as np

from nnverify import Box, Property, Status, verify
from nnverify.model.network import Dense, Network, ReLU
from nnverify.search.attack import pgd
from nnverify.search.compiled import CompiledProperty
from nnverify.spec import Greater


def _corner_net():
    # y0 - y1 = 1.999 - relu(x0) - relu(x1): "y0 > y1" fails only where x0 + x1 >= 1.999 on [0, 1]^2,
    # a corner of area 5e-7
    return Network((Dense(np.eye(2), np.zeros(2)), ReLU(), Dense(np.array([[-1.0, -1.0], [0.0, 0.0]]), [1.999, 0.0])))


def test_pgd_finds_a_tiny_violated_corner():
    net = _corner_net()
    prop = Property.of("corner", Box([0, 0], [1, 1]), Greater(0, 1), 2)
    compiled = CompiledProperty.of(net, prop)
    rng = np.random.default_rng(0)
    x, v = pgd(compiled.layers, compiled.groups, np.zeros(2), np.ones(2), rng)
    assert v[0] <= 0 and np.all(np.diff(v) >= 0)  # sorted, most violating first
    assert prop.violates(net(x[:1]))[0]
    # uniform sampling of the same budget would almost surely miss it
    pts = rng.random((x.shape[0] * 40, 2))
    assert not prop.violates(net(pts)).any()


def test_verify_reports_the_corner_before_bisecting():
    net = _corner_net()
    prop = Property.of("corner", Box([0, 0], [1, 1]), Greater(0, 1), 2)
    r = verify(net, prop, decide=True, timeout=10)
    assert r.status is Status.VIOLATED and r.boxes == 0
    assert r.counterexample.input.sum() >= 1.999


def test_starts_are_the_centre_uniform_points_and_face_points():
    from nnverify.search.attack import starts_in

    lo, hi = np.array([-1.0, 0.0, 2.0]), np.array([1.0, 4.0, 3.0])
    x = starts_in(lo, hi, 400, np.random.default_rng(0))
    assert x.shape == (400, 3) and np.all(x >= lo) and np.all(x <= hi)
    assert np.array_equal(x[0], 0.5 * (lo + hi))
    on_face = (x == lo) | (x == hi)
    assert not on_face[1:200].any()  # the uniform half
    share = on_face[200:].mean()  # each coordinate of the other half is on a face with odds 2/3
    assert 0.55 < share < 0.78
