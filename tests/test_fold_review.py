"""Review of the fold (nnverify.search.fold): the rows it writes checked against 80-digit arithmetic
for thresholds of every sign, coefficient and strictness (subnormal, zero, next to the image's ends),
point boxes at and around the bracket ends, rows it must leave alone, the slack charged to partial
volumes, VNN-LIB rows, the MILP on folded comparisons, and verdicts, brackets and counterexamples
of whole searches against the exact semantics."""

from fractions import Fraction

import numpy as np
import pytest
from helpers import exact_forward, random_net, uniform

from nnverify import verify
from nnverify.bounds import get_method
from nnverify.model.network import Dense, Network, Sigmoid, Tanh
from nnverify.search.compiled import CompiledProperty
from nnverify.search.fold import _fold_increasing, fold
from nnverify.spec import Box, Greater, InRange, Linear, Polytope, Property
from nnverify.spec.vnnlib import read_vnnlib

mp = pytest.importorskip("mpmath")

ACTS = [Tanh, Sigmoid]
COEFS = [1.0, -1.0, 3.0, -3.0, -0.1, 7.0, 1e300, -1e300, 1e-300, -1e-300, 5e-324, -1e-310]
EDGES = [0.0, -0.0, 5e-324, -5e-324, 1e-310, 2.0**-1022, 1e-300, -1e-300, 0.5, 1 - 2.0**-53, 1 - 2.0**-52,
         1 - 2.0**-30, -1 + 2.0**-53, -1 + 2.0**-30, 1e-16, 0.9999999]


def _f(act, x):
    x = mp.mpf(x)
    return mp.tanh(x) if act is Tanh else 1 / (1 + mp.exp(-x))


def _q(q: Fraction):
    return mp.mpf(q.numerator) / q.denominator


def _ts(act, rng, n=60):
    low, high = act.image
    return [t for t in list(low + (high - low) * rng.random(n)) + EDGES if low < t < high]


@pytest.mark.parametrize("act", ACTS, ids=["tanh", "sigmoid"])
def test_threshold_rows_are_certified_in_80_digits(act, rng):
    """Where a folded threshold row's margin is <= 0 the original row holds, where it exceeds the slack
    the original row fails: at the two ends, in 80-digit arithmetic, for every sign and coefficient."""
    with mp.workdps(80):
        folded = 0
        for t in _ts(act, rng):
            for c in COEFS:
                with np.errstate(all="ignore"):
                    b = np.float64(t) * np.float64(c)
                if not np.isfinite(b):
                    continue
                r = _fold_increasing(act(), np.array([0.0, c]), b)
                if r is None:
                    continue
                folded += 1
                row, rhs, slack = r
                T = _q(Fraction(float(b)) / Fraction(c))
                assert slack > 0 and np.flatnonzero(row).tolist() == [1] and row[1] == np.sign(c)
                if c > 0:  # unsafe z <= rhs; excluded z > rhs + slack
                    assert _f(act, rhs) <= T <= _f(act, mp.mpf(rhs) + mp.mpf(slack))
                else:  # unsafe z >= -rhs; excluded z < -rhs - slack
                    assert _f(act, mp.mpf(-rhs) - mp.mpf(slack)) <= T <= _f(act, -rhs)
        assert folded > 100


@pytest.mark.parametrize("act", ACTS, ids=["tanh", "sigmoid"])
def test_point_boxes_around_the_bracket_ends_are_never_misjudged(act, rng):
    """z = x and the point boxes at (and a few ulps around) the inverse, theta_lo and theta_hi: a safe or
    violated verdict of any method agrees with the exact value."""
    net = Network((Dense(np.eye(1), np.zeros(1)), act()))
    decided = 0
    with mp.workdps(60):
        for t in _ts(act, rng, 6):
            for c in (1.0, -3.0):
                b = float(np.float64(c) * np.float64(t))
                for strict in (False, True):
                    prop = Property("p", (Box([-800.0], [800.0]),), (Polytope([[c]], [b], [strict]),))
                    cp = CompiledProperty.of(net, prop)
                    if not cp.folded:
                        continue
                    ends = [float(act().inverse(np.float64(t))), cp.b[0], -cp.b[0], cp.b[0] + cp.slack[0],
                            -cp.b[0] - cp.slack[0]]
                    xs = set()
                    for e in ends:
                        for direction in (np.inf, -np.inf):
                            x = e
                            for _ in range(4):
                                xs.add(x)
                                x = float(np.nextafter(x, direction))
                    for x in xs:
                        p = np.array([[x]])
                        exact = mp.mpf(c) * _f(act, x)
                        violates = exact < b if strict else exact <= b
                        for m in ("interval", "linear", "crown"):
                            safe, viol = cp.classify(*get_method(m)(cp.layers, p, p))
                            decided += int(safe[0] or viol[0])
                            assert not (safe[0] and violates), (t, c, strict, x, m)
                            assert not (viol[0] and not violates), (t, c, strict, x, m)
    assert decided > 100


def test_rows_the_fold_leaves_alone(rng):
    inner = random_net(rng, [2, 6, 3], "relu")
    tanh, sig = Network(inner.layers + (Tanh(),)), Network(inner.layers + (Sigmoid(),))
    box = Box(-np.ones(2), np.ones(2))

    def p(cond):
        return Property.of("p", box, cond, 3)

    assert fold(tanh, p(Linear([1.0, -2.0, 0.0], 0.0))) is None  # unequal weights
    assert fold(tanh, p(Linear([1.0, -1.0, 0.0], 1e-300))) is None  # a comparison with an offset
    assert fold(tanh, p(Linear([1.0, -1.0, 1.0], 0.0))) is None  # three outputs
    assert fold(tanh, p(InRange(0, hi=1.0))) is None and fold(tanh, p(InRange(0, lo=-1.0))) is None
    assert fold(sig, p(InRange(0, lo=0.0))) is None and fold(sig, p(InRange(0, lo=-0.0))) is None
    assert fold(sig, p(InRange(0, lo=5e-324))) is None  # below the smallest normal: no certified lower end
    assert fold(tanh, p(Linear([1e-300, 0.0, 0.0], 0.5))) is None  # t = 5e299, outside the image
    # one unfoldable row anywhere leaves the whole property to the relaxation
    mixed = Property("p", (box,), (Polytope([[1.0, 0, 0]], [0.1]), Polytope([[1.0, -2.0, 0]], [0.0])))
    assert fold(tanh, mixed) is None
    # comparisons (scaled, either sign) fold with no slack; thresholds with some
    f = fold(tanh, Property("p", (box,), (Polytope([[1e300, -1e300, 0], [0, 0, -3.0]], [0.0, 1.0], [True, False]),)))
    assert f.slack[0] == 0.0 and f.slack[1] > 0 and f.unsafe[0].strict.tolist() == [True, False]
    assert f.unsafe[0].A[0].tolist() == [1e300, -1e300, 0]


def test_excluding_lowers_only_the_slacked_rows_and_never_rounds_up(rng):
    net = Network(random_net(rng, [2, 5, 2], "relu").layers + (Tanh(),))
    prop = Property("p", (Box(-np.ones(2), np.ones(2)),), (Polytope([[1.0, -1.0], [0.0, 3.0]], [0.0, 1.0]),))
    cp = CompiledProperty.of(net, prop)
    assert cp.folded == "Tanh" and cp.slack[0] == 0 and cp.slack[1] > 0
    coef = rng.normal(size=(50, 2, 2))
    const = rng.normal(size=(50, 2)) * 10.0 ** rng.uniform(-20, 2, size=(50, 2))
    c2, k2 = cp.excluding((coef, const))
    assert c2 is coef and np.array_equal(k2[:, 0], const[:, 0])
    for k, k_new in zip(const[:, 1], k2[:, 1]):
        assert Fraction(float(k_new)) <= Fraction(float(k)) - Fraction(float(cp.slack[1]))
    assert cp.excluding(None) is None


def _share_tanh_line(w, c, T, lo, hi):
    """The exact share of [lo, hi] where tanh(w x + c) <= T (w > 0), 60 digits."""
    with mp.workdps(60):
        x = (mp.atanh(_q(Fraction(T))) - mp.mpf(c)) / mp.mpf(w)
        return float(min(max((x - lo) / (mp.mpf(hi) - lo), 0), 1))


@pytest.mark.parametrize("seed", range(4))
def test_partial_volumes_bracket_the_exact_share(seed):
    """y = tanh(w x + c) on one input, the unsafe set y <= t: the share is known in closed form; the
    bracket (partial volumes on, folded, strict and closed rows) contains it."""
    rng = np.random.default_rng(seed)
    w, c = float(rng.uniform(0.5, 3.0)), float(rng.normal())
    net = Network((Dense(np.array([[w]]), np.array([c])), Tanh()))
    lo, hi = -1.0, 1.0
    t = float(np.tanh(w * rng.uniform(-0.8, 0.8) + c))
    share = _share_tanh_line(w, c, t, lo, hi)
    for strict in (False, True):
        for coef in (1.0, 3.0, -1.0):
            b = coef * t
            # coef y <= b: y <= b / coef for coef > 0, else y >= b / coef: the share of the complement
            prop = Property("p", (Box([lo], [hi]),), (Polytope([[coef]], [b], [strict]),))
            T = Fraction(b) / Fraction(coef)
            s = _share_tanh_line(w, c, float(T), lo, hi) if float(T) == T else share
            truth = s if coef > 0 else 1 - s
            r = verify(net, prop, timeout=None, max_boxes=400, precision=0.0, jobs=1)
            assert r.folded == "Tanh"
            v = r.violation_rate
            assert v.lower - 1e-12 <= truth <= v.upper + 1e-12, (strict, coef, v, truth)
            assert v.upper - v.lower < 0.05
            if r.counterexample is not None:
                x = float(r.counterexample.input[0])
                y = mp.tanh(mp.mpf(w) * x + c)
                assert (mp.mpf(coef) * y < b) if strict else (mp.mpf(coef) * y <= b)


def test_vnnlib_rows_fold(tmp_path, rng):
    """A VNN-LIB unsafe set with a threshold (>=), a strict comparison and a second alternative: the
    rows fold, and verdicts agree with dense sampling."""
    net = Network(random_net(rng, [2, 8, 2], "relu").layers + (Sigmoid(),))
    y = net(uniform(rng, -np.ones(2), np.ones(2), 20000))
    t = float(np.quantile(y[:, 0], 0.7))
    text = f"""(declare-const X_0 Real)
(declare-const X_1 Real)
(declare-const Y_0 Real)
(declare-const Y_1 Real)
(assert (<= X_0 1.0))
(assert (>= X_0 -1.0))
(assert (<= X_1 1.0))
(assert (>= X_1 -1.0))
(assert (or (and (>= Y_0 {t!r}) (< Y_1 Y_0)) (and (<= Y_1 0.25))))
"""
    path = tmp_path / "p.vnnlib"
    path.write_text(text)
    (prop,) = read_vnnlib(path, 2, 2)
    cp = CompiledProperty.of(net, prop)
    assert cp.folded == "Sigmoid" and cp.slack.tolist().count(0.0) == 1
    x = uniform(rng, -np.ones(2), np.ones(2), 100000)
    share = prop.violates(net(x)).mean()
    r = verify(net, prop, timeout=None, max_boxes=2000, precision=0.0, jobs=1)
    assert r.folded == "Sigmoid"
    assert r.violation_rate.lower - 0.01 <= share <= r.violation_rate.upper + 0.01
    if r.counterexample is not None:
        assert prop.violates(net(r.counterexample.input[None]))[0]


@pytest.mark.parametrize("seed", range(3))
def test_complete_mode_on_folded_comparisons(seed):
    """ReLU layers then a sigmoid, a comparison: folded exactly, so the MILP decides the leaves on the
    ReLU part; a proof of safety holds at every sampled point, exactly (z_1 > z_0 in rationals), and a
    counterexample violates exactly."""
    pytest.importorskip("cvxpy")
    rng = np.random.default_rng(seed)
    inner = random_net(rng, [2, 6, 2], "relu")
    net = Network(inner.layers + (Sigmoid(),))
    lo, hi = rng.normal(size=2) - 0.3, None
    hi = lo + 0.6
    prop = Property.of("p", Box(lo, hi), Greater(1, 0), 2)
    r = verify(net, prop, timeout=None, max_boxes=200, complete=True, max_depth=3, jobs=1)
    assert r.folded == "Sigmoid"
    pts = uniform(rng, lo, hi, 300)
    exact_bad = []
    for p in pts:
        z = exact_forward(inner.layers, p)
        exact_bad.append(z[1] <= z[0])
    if r.status.value == "verified":
        assert not any(exact_bad)
    if r.counterexample is not None:
        z = exact_forward(inner.layers, r.counterexample.input)
        assert z[1] <= z[0]


def test_counterexamples_of_a_tie_are_confirmed_on_the_original_network():
    """Saturated outputs: tanh(40) == tanh(41) == 1.0 in float64, so the float forward pass says
    y_1 > y_0 fails (a tie) everywhere, but in reals z_1 > z_0 and nothing violates."""
    net = Network((Dense(np.array([[1.0], [1.0]]), np.array([40.0, 41.0])), Tanh()))
    prop = Property.of("p", Box([-1.0], [1.0]), Greater(1, 0), 2)
    assert prop.violates(net(np.array([[0.0]])))[0]  # float64 says violated
    for f in (True, False):
        r = verify(net, prop, timeout=5, max_boxes=200, jobs=1, fold=f)
        assert r.counterexample is None
        if f:
            assert r.status.value == "verified"
