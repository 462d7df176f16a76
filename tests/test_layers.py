"""The layer kinds: every rule table covers every kind, and each layer's own float semantics (forward,
backward, derivative interval) agrees with finite differences and with the formulas it replaced."""

from fractions import Fraction

import numpy as np
import pytest

from nnverify.bounds.base import propagate
from nnverify.bounds.crown import CROWN
from nnverify.bounds.interval import IBP, interval_bounds
from nnverify.bounds.linear import LINEAR, linear_bounds
from nnverify.bounds.relax import SMOOTH
from nnverify.errors import ModelError
from nnverify.model import exact, network
from nnverify.model.layers import ACTIVATIONS, LAYER_KINDS, Activation, Dense, LeakyReLU, ReLU, Sigmoid, Tanh, sigmoid
from nnverify.model.network import Network, describe, forward_layers
from nnverify.search import milp

# ---- the tables ----


@pytest.mark.parametrize("name, table", [("IBP", IBP), ("LINEAR", LINEAR), ("CROWN", CROWN)])
def test_every_bound_method_has_a_rule_for_every_layer_kind(name, table):
    assert set(table) == set(LAYER_KINDS), name


def test_partial_tables_are_subsets_of_the_layer_kinds():
    assert set(milp.SUPPORTED) == set(milp.PHASES) == {Dense, ReLU}  # the MILP encodes ReLU networks only
    assert set(exact.EXACT) == {Dense, ReLU, LeakyReLU}  # the piecewise-linear kinds
    assert set(SMOOTH) == {Tanh, Sigmoid}
    assert set(LAYER_KINDS) == {Dense, *ACTIVATIONS}
    assert network.LAYER_KINDS is LAYER_KINDS and network.ACTIVATIONS is ACTIVATIONS


@pytest.mark.parametrize("kind", ACTIVATIONS)
def test_every_activation_has_its_own_semantics(kind):
    assert issubclass(kind, Activation) and not kind.is_affine and kind.n_params == 0
    for name in ("forward", "backward", "derivative"):
        assert getattr(kind, name) is not getattr(Activation, name), (kind.__name__, name)


def test_dense_has_its_own_semantics():
    assert Dense.is_affine and not issubclass(Dense, Activation)
    for name in ("forward", "backward", "backward_interval", "describe"):
        assert callable(getattr(Dense, name))


def test_an_unknown_layer_kind_is_refused():
    class Softplus(Activation):
        pass

    with pytest.raises(ModelError, match="unknown layer"):
        Network((Dense(np.eye(2), np.zeros(2)), Softplus()))


# ---- each layer's float semantics ----


def _layers():
    rng = np.random.default_rng(5)
    return [Dense(rng.normal(size=(3, 4)), rng.normal(size=3)), ReLU(), LeakyReLU(0.1), LeakyReLU(0.0),
            LeakyReLU(2.5), Tanh(), Sigmoid()]


LAYERS = _layers()
IDS = [type(layer).__name__ + (f"({layer.alpha})" if isinstance(layer, LeakyReLU) else "") for layer in LAYERS]


def _old_forward(layer, h):
    """The forward pass as network._apply wrote it before the layers had their own."""
    if isinstance(layer, Dense):
        return h @ layer.W.T + layer.b
    if isinstance(layer, ReLU):
        return np.maximum(h, 0.0)
    if isinstance(layer, LeakyReLU):
        return np.where(h >= 0, h, layer.alpha * h)
    if isinstance(layer, Tanh):
        return np.tanh(h)
    with np.errstate(over="ignore"):
        return 1.0 / (1.0 + np.exp(-h))


def _old_backward(layer, g, z, out):
    """The gradient step as attack._backward wrote it."""
    if isinstance(layer, Dense):
        return g @ layer.W
    if isinstance(layer, ReLU):
        return g * (z > 0)
    if isinstance(layer, LeakyReLU):
        return g * np.where(z >= 0, 1.0, layer.alpha)
    if isinstance(layer, Tanh):
        return g * (1.0 - out * out)
    return g * out * (1.0 - out)


def _old_derivative(layer, lo, hi):
    """The derivative interval as split._derivative wrote it (ReLU: its masks)."""
    if isinstance(layer, ReLU):
        return np.where(lo > 0, 1.0, 0.0), np.where(hi <= 0, 0.0, 1.0)
    if isinstance(layer, LeakyReLU):
        a = layer.alpha
        return np.where(lo > 0, 1.0, min(a, 1.0)), np.where(hi > 0, max(1.0, a), a)
    t = (lambda x: 1.0 - np.tanh(x) ** 2) if isinstance(layer, Tanh) else (lambda x: sigmoid(x) * (1.0 - sigmoid(x)))
    near = np.clip(0.0, lo, hi)
    far = np.where(np.abs(lo) > np.abs(hi), lo, hi)
    return t(far), t(near)


def _inputs(layer, rng, n=400):
    """Points (n, units) with every coordinate at least 1e-3 from a kink (0)."""
    size = layer.in_size if layer.is_affine else 5
    x = rng.normal(size=(n, size)) * 4.0
    return np.where(np.abs(x) < 1e-3, 1e-3, x)


@pytest.mark.parametrize("layer", LAYERS, ids=IDS)
def test_forward_is_what_it_was(layer, rng):
    x = _inputs(layer, rng)
    x[0], x[1, :2] = 0.0, [800.0, -800.0]  # a kink; exp overflows in the sigmoid: 0 and 1, no warning
    with np.errstate(over="raise"):
        assert np.array_equal(layer.forward(x), _old_forward(layer, x))
    assert np.array_equal(forward_layers([layer], x)[-1], _old_forward(layer, x))


@pytest.mark.parametrize("layer", LAYERS, ids=IDS)
def test_backward_is_what_it_was_and_matches_finite_differences(layer, rng):
    x = _inputs(layer, rng)
    y = layer.forward(x)
    g = rng.normal(size=y.shape)
    got = layer.backward(g, x, y)
    assert np.array_equal(got, _old_backward(layer, g, x, y))
    # g · (f(x + e v) - f(x - e v)) / 2e  ~  backward(g) · v, for a random direction v
    v = rng.normal(size=x.shape)
    e = 1e-6
    numeric = np.sum(g * (layer.forward(x + e * v) - layer.forward(x - e * v)), axis=1) / (2 * e)
    assert np.allclose(np.sum(got * v, axis=1), numeric, rtol=1e-5, atol=1e-6)


ACTS = [layer for layer in LAYERS if not layer.is_affine]
ACT_IDS = [i for i, layer in zip(IDS, LAYERS) if not layer.is_affine]


def _boxes(rng, n=300):
    a, b = rng.normal(size=(n, 5)) * 3.0, rng.normal(size=(n, 5)) * 3.0
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    lo[:20], hi[:20] = lo[:20], lo[:20]  # point boxes
    return lo, hi


@pytest.mark.parametrize("layer", ACTS, ids=ACT_IDS)
def test_derivative_interval_is_what_it_was_and_holds_the_derivative(layer, rng):
    lo, hi = _boxes(rng)
    d_lo, d_hi = layer.derivative(lo, hi)
    want = _old_derivative(layer, lo, hi)
    assert np.array_equal(d_lo, want[0]) and np.array_equal(d_hi, want[1])
    assert np.all(d_lo <= d_hi)
    e = 1e-6
    for t in rng.random(20):
        z = lo + t * (hi - lo)
        z = np.where(np.abs(z) < 1e-3, 1e-3, z)
        inside = (z >= lo) & (z <= hi)
        slope = (layer.forward(z + e) - layer.forward(z - e)) / (2 * e)
        assert np.all(~inside | ((slope >= d_lo - 1e-6) & (slope <= d_hi + 1e-6)))


@pytest.mark.parametrize("layer", LAYERS, ids=IDS)
def test_backward_interval_holds_every_gradient_step(layer, rng):
    size = layer.in_size if layer.is_affine else 5
    lo, hi = _boxes(rng)
    lo, hi = lo[:, :size], hi[:, :size]
    out = layer.out_size if layer.is_affine else size
    a, b = rng.normal(size=(lo.shape[0], out)), rng.normal(size=(lo.shape[0], out))
    g_lo, g_hi = np.minimum(a, b), np.maximum(a, b)
    b_lo, b_hi = layer.backward_interval(g_lo, g_hi, lo, hi)
    for _ in range(20):
        g = g_lo + rng.random(g_lo.shape) * (g_hi - g_lo)
        z = lo + rng.random(lo.shape) * (hi - lo)
        step = layer.backward(g, z, layer.forward(z))
        assert np.all(step >= b_lo - 1e-12 * (1 + np.abs(b_lo))) and np.all(step <= b_hi + 1e-12 * (1 + np.abs(b_hi)))


def test_relu_backward_interval_is_the_product_of_intervals(rng):
    lo, hi = _boxes(rng)
    a, b = rng.normal(size=lo.shape), rng.normal(size=lo.shape)
    g_lo, g_hi = np.minimum(a, b), np.maximum(a, b)
    got = ReLU().backward_interval(g_lo, g_hi, lo, hi)
    generic = Activation.backward_interval(ReLU(), g_lo, g_hi, lo, hi)
    assert np.array_equal(got[0], generic[0]) and np.array_equal(got[1], generic[1])  # -0.0 == 0.0
    inf, off = np.full((1, 1), np.inf), -np.ones((1, 1))  # an overflowed gradient on an inactive unit
    assert [float(a[0, 0]) for a in ReLU().backward_interval(-inf, inf, off, off)] == [0.0, 0.0]  # 0, not NaN


def test_describe_names_every_layer():
    net = Network((Dense(np.ones((3, 2)), np.zeros(3)), ReLU(), Dense(np.ones((2, 3)), np.zeros(2)),
                   LeakyReLU(0.1), Tanh(), Sigmoid(), Dense(np.ones((1, 2)), np.zeros(1), np.ones(1))))
    lines = describe(net).splitlines()
    assert lines[2:9] == [
        "    0  Dense          2 -> 3            9 params",
        "    1  ReLU           3",
        "    2  Dense          3 -> 2            8 params",
        "    3  LeakyReLU(alpha=0.1)     2",
        "    4  Tanh           2",
        "    5  Sigmoid        2",
        "    6  Dense          2 -> 1            3 params  (fused; rounding error tracked)",
    ]
    assert lines[-1] == "parameters: 20" and net.n_params == 20


def test_exact_forward_follows_its_table():
    layers = (Dense([[1.0, -2.0], [0.5, 3.0]], [0.25, -1.0]), LeakyReLU(0.5), Dense([[1.0, 1.0]], [0.0]), ReLU())
    assert exact.supported(layers) and not exact.supported(layers + (Tanh(),))
    x = [0.75, 0.5]
    z = [Fraction(1, 4) + Fraction(3, 4) - 1, Fraction(3, 8) + Fraction(3, 2) - 1]  # [0, 7/8]
    assert exact.forward(layers, x) == [max(Fraction(0), z[0] + z[1])]
    assert not exact.supported((Dense([[1.0]], [0.0], np.ones(1)),))  # a fused layer is not exact


# ---- the layer loop the forward methods share ----


def test_the_shared_loop_intersects_with_the_prior_and_records_it():
    layers = (Dense([[1.0], [-1.0]], [0.0, 0.0]), ReLU(), Dense([[1.0, 1.0]], [0.0]))
    lo, hi = np.array([[-1.0]]), np.array([[2.0]])
    prior = [None, (np.array([[-0.5, -3.0]]), np.array([[1.0, 3.0]])), None]
    for method in (interval_bounds, linear_bounds):
        got = method(layers, lo, hi, keep=True, prior=prior)
        assert got.pre[0][0] is lo and got.pre[0][1] is hi
        p_lo, p_hi = got.pre[1]
        assert p_lo[0, 0] >= -0.5 and p_hi[0, 0] <= 1.0  # the prior cut the first unit
        assert got.upper[0, 0] <= 2.0 + 1e-9  # both ReLU outputs at most 1 under the prior
    seen = []
    rules = {Dense: "dense", ReLU: "relu"}

    class State:
        def __init__(self, lo, hi):
            self.lo, self.hi = lo, hi

    def apply(rule, layer, s):
        seen.append(rule)
        return State(s.lo + 1.0, s.hi + 1.0)

    s, pre = propagate(layers, rules, State(lo, hi), apply, keep=False, prior=prior)
    assert seen == ["dense", "relu", "dense"] and pre is None
    # [-1, 2] + 1, cut to [0, 1] and [0, 3] by the prior, then + 1 twice
    assert np.array_equal(s.lo, [[2.0, 2.0]]) and np.array_equal(s.hi, [[3.0, 5.0]])
