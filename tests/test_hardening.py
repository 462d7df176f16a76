"""Regression tests for the numerical edges an audit broke: underflow, overflow, NaN, volumes.

Each case checks bounds against the exact rational output of the stored weights (``Fraction``), or a
rate against a share known in closed form.
"""

from fractions import Fraction

import numpy as np
import pytest
from helpers import exact_forward

import nnverify
from nnverify.bounds import METHODS
from nnverify.bounds.relax import relu_slopes
from nnverify.errors import OptionsError, PropertyError
from nnverify.model.network import Dense, Network, ReLU, simplify
from nnverify.report.result import Status
from nnverify.search import ledger as ledger_module
from nnverify.search.engine import VerifyOptions
from nnverify.search.ledger import InvariantError, check_invariants
from nnverify.spec import Box, Greater, InRange, Linear, Property
from nnverify.spec.volume import Domain, ExactSum, disjoint, midpoint, uniform


def assert_contains(net, raw_layers, lower, upper, points):
    for method in METHODS:
        lo, hi = nnverify.compute_bounds(net, lower, upper, method=method)
        assert not (np.isnan(lo).any() or np.isnan(hi).any()), method
        for x in points:
            for k, y in enumerate(exact_forward(raw_layers, x)):
                assert Fraction(float(lo[k])) <= y <= Fraction(float(hi[k])), (method, x, k, lo[k], hi[k], float(y))


def test_backward_coefficients_that_underflow():
    """A gain of 1e38 then nine layers of 1e-36: the backward coefficient 1e-324 rounds to 0, and the
    lost term is 1e-324 times inputs of 1e38 (crown said the output stayed below 1.4e-300; it reaches 1e-286)."""
    layers = [Dense([[1e38]], [0.0]), ReLU()]
    for _ in range(9):
        layers += [Dense([[1e-36]], [0.0]), ReLU()]
    layers += [Dense([[1.0]], [0.0])]
    net = Network(layers)
    assert_contains(net, layers, np.zeros(1), np.ones(1), [np.ones(1), np.full(1, 0.5)])
    prop = Property.of("small", Box([0.0], [1.0]), InRange(0, hi=5e-287), 1)  # fails where x > ~0.5
    for method in METHODS:
        r = nnverify.verify(net, prop, method=method, timeout=10, jobs=1)
        assert r.status is Status.VIOLATED and r.violation_rate.lower > 0.4, method


def test_forward_coefficients_that_underflow():
    """Nine layers of 1e-36 then a gain of 1e38 over inputs up to 1e300: the forward coefficient
    1e-324 rounds to 0 (linear gave NaN, then nothing sound)."""
    layers = []
    for _ in range(9):
        layers += [Dense([[1e-36]], [0.0]), ReLU()]
    layers += [Dense([[1e38]], [0.0])]
    net = Network(layers)
    assert_contains(net, layers, np.zeros(1), np.full(1, 1e300), [np.full(1, 1e300), np.full(1, 3e299)])


def test_fused_layers_whose_products_underflow():
    """Two fused layers whose 64 products per output each round to 0 (lost: up to half the smallest
    subnormal each, times inputs of 1e300); the fused error term covered only one such loss."""
    a = 1.5e-162
    raw = [Dense(np.full((1, 64), a), [0.0]), Dense([[a]], [0.0])]
    net = Network(simplify(raw))
    x = np.full(64, 1e300)
    assert_contains(net, raw, np.zeros(64), x, [x, 0.5 * x])


def test_relu_upper_slope_is_valid_at_the_edges():
    # the difference overflows; the quotient is subnormal; an ordinary unit
    lo = np.array([[-1.7e308, -1.0, -2.0]])
    hi = np.array([[1.7e308, 1e-310, 3.0]])
    mid, _, s = relu_slopes(lo, hi)
    assert mid.all() and np.all(s <= 1.0)
    for k in range(3):  # the upper line s (z - l) lies above the ReLU at z = u, exactly
        assert Fraction(float(s[0, k])) * (Fraction(float(hi[0, k])) - Fraction(float(lo[0, k]))) >= Fraction(float(hi[0, k]))


@pytest.mark.parametrize("bound", [1e200, 1e300, 1.7e308])
def test_huge_boxes_give_no_nan_and_a_finite_counterexample(bound):
    rng = np.random.default_rng(1)
    net = Network([Dense(rng.normal(size=(8, 2)), rng.normal(size=8)), ReLU(),
                   Dense(rng.normal(size=(2, 8)), rng.normal(size=2))])
    prop = Property.of("p", Box([-bound, -bound], [bound, bound]), Greater(0, 1), 2)
    pts = rng.uniform(-1, 1, (20000, 2)) * bound
    share = prop.violates(net(pts)).mean()
    for method in METHODS:
        lo, hi = nnverify.compute_bounds(net, np.full(2, -bound), np.full(2, bound), method=method)
        assert not (np.isnan(lo).any() or np.isnan(hi).any())
        r = nnverify.verify(net, prop, method=method, timeout=2, jobs=1)
        rate = r.violation_rate
        assert rate.lower - 0.01 <= share <= rate.upper + 0.01, (method, rate, share)
        if r.counterexample is not None:
            x = r.counterexample.input
            assert np.all(np.isfinite(x)) and np.all(np.abs(x) <= bound)
            assert prop.violates(net(x))[0]


def test_nan_bounds_never_decide_a_box():
    """A box so wide that every bound overflows is neither safe nor violated (NaN margins counted as
    violated, rate [1, 1]): it is split, and the parts where the bounds are finite are proved safe."""
    big = 1.7e308
    net = Network([Dense([[1.0, 1.0]], [0.0]), ReLU(), Dense([[1.0], [-1.0]], [1.0, 0.0])])  # x0 + x1 overflows
    lo, hi = METHODS["crown"](net.layers, np.full((1, 2), -big), np.full((1, 2), big))
    assert np.all(lo == -np.inf) and np.all(hi == np.inf)
    prop = Property.of("p", Box([-big, -big], [big, big]), Greater(0, 1), 2)  # y0 = relu + 1 > y1 = -relu: holds
    r = nnverify.verify(net, prop, timeout=None, max_boxes=20000, jobs=1)
    assert r.status is Status.UNKNOWN and r.violation_rate.lower == 0 and r.volumes["safe"] > 0.1


def test_overlapping_boxes_count_once():
    """y = x, violated where x < 0.5, over [0, 1] and [0.5, 1]: the union is [0, 1], the share 0.5."""
    net = Network((Dense([[1.0]], [0.0]),))
    prop = Property.of("over", (Box([0.0], [1.0]), Box([0.5], [1.0])), InRange(0, lo=0.5), 1)
    r = nnverify.verify(net, prop, precision=0.0, timeout=10, jobs=1)
    assert r.violation_rate.lower == pytest.approx(0.5, abs=1e-9)
    assert r.violation_rate.upper == pytest.approx(0.5, abs=1e-9)


def test_disjoint_pieces_cover_the_union_once():
    rng = np.random.default_rng(3)
    los = rng.uniform(0, 0.6, (6, 3))
    his = los + rng.uniform(0.1, 0.4, (6, 3))
    dims = np.arange(3)
    p_lo, p_hi = disjoint(los, his, dims)
    pts = rng.uniform(0, 1, (20000, 3))
    in_union = np.any(np.all((pts[:, None] >= los) & (pts[:, None] <= his), axis=2), axis=1)
    count = np.sum(np.all((pts[:, None] > p_lo) & (pts[:, None] < p_hi), axis=2), axis=1)
    assert np.all(count[in_union] <= 1) and np.all(count[~in_union] == 0)
    assert np.all(count[in_union] == 1 | np.any(np.isclose(pts[in_union][:, None], p_lo), axis=(1, 2)))


@pytest.mark.parametrize("n, half", [(35, 5e-10), (300, 0.01), (120, 500.0)])
def test_volumes_in_many_dimensions(n, half):
    """Box volumes that underflow (1e-315), vanish (0.02^300) or overflow (1000^120) as raw products:
    shares of the domain do neither. y = x0 violates y >= c on a quarter of the box."""
    centre = 0.3
    lo, hi = np.full(n, centre - half), np.full(n, centre + half)
    W = np.zeros((1, n))
    W[0, 0] = 1.0
    net = Network((Dense(W, [0.0]),))
    cut = centre - half + 0.5 * half  # a quarter of the first side lies below
    prop = Property.of("q", Box(lo, hi), InRange(0, lo=cut), 1)
    r = nnverify.verify(net, prop, precision=1e-6, timeout=20, jobs=1)
    true = (cut - lo[0]) / (hi[0] - lo[0])
    assert r.violation_rate.lower <= true <= r.violation_rate.upper
    assert r.violation_rate.gap < 1e-3
    ok = Property.of("ok", Box(lo, hi), InRange(0, lo=centre - 2 * half), 1)
    assert nnverify.verify(net, ok, timeout=5, jobs=1).status is Status.VERIFIED


def test_shares_and_exact_sums():
    s = ExactSum()
    for v in [1e16, 1.0, -1e16, 1e-300, 3.0]:
        s.add(v)
    assert s.value == 4.0 + 1e-300
    d = Domain(np.zeros((1, 2)), np.array([[2.0, 4.0]]))
    assert d.shares(np.zeros((1, 2)), np.array([[1.0, 1.0]]))[0] == 0.125
    lo, hi = np.full((1, 2), -1.7e308), np.full((1, 2), 1.7e308)
    assert np.all(midpoint(lo, hi) == 0.0) and np.all(np.isfinite(uniform(lo, hi, np.full((1, 2), 0.99))))


def test_leaves_are_counted_not_kept(monkeypatch):
    monkeypatch.setattr(ledger_module, "LEAF_SAMPLE", 16)
    net = Network((Dense([[1.0, -1.0]], [0.0]),))  # y = x0 - x1 >= 0 fails on half the square
    prop = Property.of("diag", Box([0.0, 0.0], [1.0, 1.0]), InRange(0, lo=0.0), 1)
    r = nnverify.verify(net, prop, method="interval", max_depth=8, precision=0.0, timeout=20, jobs=1)
    assert r.stop_reason == "max_depth" and r.volumes["unknown_boxes"] > 16
    assert r.violation_rate.lower <= 0.5 <= r.violation_rate.upper
    assert r.violation_rate.lower < r.violation_rate.estimate < r.violation_rate.upper


def test_invariants_are_checked():
    net = Network((Dense([[1.0]], [0.0]),))
    prop = Property.of("p", Box([0.0], [1.0]), InRange(0, lo=0.5), 1)
    r = nnverify.verify(net, prop, timeout=5, jobs=1)
    check_invariants(r, violated_boxes=1)
    bad = type(r)(r.property, Status.VERIFIED, r.violation_rate, None, r.boxes, r.seconds, r.stop_reason, r.volumes)
    with pytest.raises(InvariantError):
        check_invariants(bad, violated_boxes=1)


@pytest.mark.parametrize("field, value, words", [("seed", -1, "seed"), ("max_boxes", 0, "max_boxes"),
                                                 ("batch_size", 0, "batch_size"), ("samples", 1.5, "samples")])
def test_options_name_the_field_at_fault(field, value, words):
    with pytest.raises(OptionsError, match=words) as e:
        VerifyOptions(**{field: value}).validated()
    others = {"seed", "max_boxes", "batch_size", "samples"} - {field}
    assert not any(o in str(e.value) for o in others)


def test_boxes_fixing_different_inputs_are_refused_clearly():
    net = Network((Dense([[1.0, 1.0]], [0.0]),))
    prop = Property.of("p", (Box([0.0, 0.0], [0.0, 1.0]), Box([0.0, 0.0], [1.0, 1.0])), InRange(0, lo=0.0), 1)
    with pytest.raises(PropertyError, match="fix different inputs"):
        nnverify.verify(net, prop, jobs=1)


def test_a_tie_everywhere_is_confirmed_exactly():
    """Two identical outputs: ``y0 > y1`` fails everywhere (a tie violates a strict comparison), but
    no floating-point point bound can tell 0 from [-eps, eps]: the exact check confirms it."""
    net = Network([Dense([[1.0, -2.0], [1.0, -2.0]], [0.25, 0.25])])
    prop = Property.of("tie", Box([0.0, 0.0], [1.0, 1.0]), Greater(0, 1), 2)
    r = nnverify.verify(net, prop, timeout=2, jobs=1)
    assert r.status is Status.VIOLATED
    assert r.counterexample.output[0] == r.counterexample.output[1]


def test_range_is_closed_and_comparisons_strict():
    """y = x: ``range min 0.5`` holds at x = 0.5 (closed), ``greater`` fails on a tie."""
    net = Network([Dense([[1.0], [0.0]], [0.0, 0.5])])  # y0 = x, y1 = 0.5
    at = Box([0.5], [0.5])
    assert nnverify.verify(net, Property.of("r", at, InRange(0, lo=0.5), 2), jobs=1).status is Status.VERIFIED
    assert nnverify.verify(net, Property.of("r", at, InRange(0, hi=0.5), 2), jobs=1).status is Status.VERIFIED
    r = nnverify.verify(net, Property.of("g", at, Greater(0, 1), 2), jobs=1)
    assert r.status is Status.VIOLATED and r.violation_rate.lower == 1.0
    # over [0, 1]: the range fails on [0, 0.5) only; a counterexample lies strictly below 0.5
    r = nnverify.verify(net, Property.of("r", Box([0.0], [1.0]), InRange(0, lo=0.5), 2), precision=0.0,
                        timeout=5, jobs=1)
    assert r.counterexample.input[0] < 0.5
    assert r.violation_rate.lower <= 0.5 <= r.violation_rate.upper and r.violation_rate.gap < 1e-6


def test_an_overflowing_centre_is_no_bound():
    """The last layer's centre overflows: (lower + upper) W/2 sums terms of +-1e311, and with fused
    multiply-adds BLAS returns +inf although the exact sum is -1.5e311; the radius term does not
    overflow (it multiplies by the small rounding factor first), so the bounds came out [inf, inf]: a
    lower bound above a negative value. Found by benchmarks/soundness.py (margin-20240611-267)."""
    W1 = np.array([[-1.8073414684074885e+206, -7.7417344135934167e+206],
                   [-4.8129513183257619e+206, 4.3805254651463178e+206],
                   [-3.3287922534838205e+206, 2.4975518876807134e+206]])
    b1 = np.array([-1.3254816289489051e+206, -2.1443534710580086e+206, 1.9408498029317922e+206])
    from nnverify.model.network import LeakyReLU
    W2 = np.array([[-3.5013828901677039e+105, 2.1850635407683333e+105, 7.1667985175676315e+104]])
    layers = [Dense(W1, b1), LeakyReLU(0.1), Dense(W2, [-1.6201069036303088e+105])]
    net = Network(layers)
    lo, hi = np.array([0.8421820794662304, -0.3014330327931344]), np.array([0.8421820804662304, -0.3014330317931344])
    for method in METHODS:
        m_lo, m_hi = nnverify.compute_bounds(net, lo, hi, method=method)
        assert m_lo[0] < np.inf and m_hi[0] > -np.inf, method


def test_affine_layers_whose_fusion_overflows_stay_apart():
    """1e200 * 1e200 overflows: fusing the two layers (or the property's 1e200 into the last one) was
    refused as 'a weight that is NaN or infinite', though the real network is fine."""
    net = Network(simplify([Dense([[1e200]], [0.0]), Dense([[1e-200]], [0.0]), ReLU(), Dense([[1e200]], [0.0])]))
    assert len(net.layers) == 3  # the first two fuse (to 1), the last stays
    net = Network(simplify([Dense([[1e200]], [0.0]), Dense([[1e200]], [0.0])]))
    assert len(net.layers) == 2
    # y = 1e400 x > 0 holds, but its bounds overflow to +inf, which proves nothing: unknown, never violated
    r = nnverify.verify(net, Property.of("p", Box([0.5], [1.0]), InRange(0, lo=0.0), 1), max_boxes=2000, jobs=1)
    assert r.status is Status.UNKNOWN and r.violation_rate.lower == 0.0
    net = Network((Dense([[1e-200]], [0.0]), ReLU(), Dense([[1e200]], [0.0])))  # y = x
    r = nnverify.verify(net, Property.of("p", Box([0.5], [1.0]), Linear((1e200,), 0.0), 1), max_boxes=2000, jobs=1)
    assert r.status is Status.VERIFIED  # 1e200 y > 0, once the property is kept apart from the last layer


def test_constant_unsafe_rows_are_decided_exactly():
    """``y0 < y0`` is never true: a margin that is identically 0 can not be proved >= 0 by rounded
    bounds, so such rows are decided when the property is built (the alternative is dropped)."""
    from nnverify.spec import Polytope

    net = Network([Dense([[1.0], [2.0]], [0.0, 0.0])])
    empty = Polytope(np.zeros((1, 2)), [0.0], [True])  # 0 < 0
    always = Polytope(np.array([[0.0, 0.0], [1.0, 0.0]]), [1.0, -5.0])  # 0 <= 1 and y0 <= -5
    prop = Property("p", (Box([0.0], [1.0]),), (empty, always))
    assert len(prop.unsafe) == 1 and prop.unsafe[0].A.shape == (1, 2)
    assert nnverify.verify(net, prop, jobs=1).status is Status.VERIFIED
    assert nnverify.verify(net, Property("q", (Box([0.0], [1.0]),), (empty,)), jobs=1).status is Status.VERIFIED
