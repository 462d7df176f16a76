"""Proved parts of undecided boxes (nnverify.search.partial), against hand-computed shares and
against sampled points of the affine bounds' sets."""

from __future__ import annotations

import numpy as np
import pytest

from nnverify.search.partial import proved_fractions


def _affine(coef, const):
    return np.array(coef, dtype=np.float64), np.array(const, dtype=np.float64)


def test_one_row_hand_computed():
    """m(x) = x - 0.25 on [0, 1], known exactly (L = U = m): safe where x > 0.25, violated where
    x <= 0.25."""
    lo, hi = np.zeros((1, 1)), np.ones((1, 1))
    aff = _affine([[[1.0]]], [[-0.25]])
    safe, viol = proved_fractions(aff, aff, [np.array([0])], lo, hi)
    assert safe[0] == pytest.approx(0.75, abs=1e-12) and safe[0] <= 0.75
    assert viol[0] == pytest.approx(0.25, abs=1e-12) and viol[0] <= 0.25


def test_without_upper_bounds_nothing_is_proved_violated():
    lo, hi = np.zeros((1, 1)), np.ones((1, 1))
    safe, viol = proved_fractions(_affine([[[1.0]]], [[-0.25]]), None, [np.array([0])], lo, hi)
    assert viol[0] == 0 and safe[0] > 0.7


def test_two_rows_of_one_alternative_and_two_alternatives():
    """Unit square. One alternative {m0 <= 0 and m1 <= 0} with m0 = x - 0.5, m1 = y - 0.5: violated
    on the quarter x, y <= 0.5 (Bonferroni gives exactly 1 - 0.5 - 0.5 = 0 there: a lower bound),
    safe on at least max(0.5, 0.5)."""
    lo, hi = np.zeros((1, 2)), np.ones((1, 2))
    aff = _affine([[[1.0, 0.0], [0.0, 1.0]]], [[-0.5, -0.5]])
    safe, viol = proved_fractions(aff, aff, [np.array([0, 1])], lo, hi)
    assert 0.5 - 1e-12 <= safe[0] <= 0.75 and 0.0 <= viol[0] <= 0.25
    # two alternatives {m0 <= 0} or {m1 <= 0}: safe only where both are positive (share 0.25;
    # Bonferroni: 1 - 0.5 - 0.5 = 0), violated on at least max(0.5, 0.5)
    safe, viol = proved_fractions(aff, aff, [np.array([0]), np.array([1])], lo, hi)
    assert 0.0 <= safe[0] <= 0.25 and 0.5 - 1e-12 <= viol[0] <= 0.75


def test_fractions_are_below_the_sampled_shares_of_the_affine_sets(rng):
    n, d, r = 30, 3, 2
    lo = rng.normal(size=(n, d))
    hi = lo + rng.random((n, d))
    cl = rng.normal(size=(n, r, d))
    kl = -(cl * (lo + hi)[:, None, :] / 2).sum(axis=2) + rng.normal(size=(n, r)) * 0.3
    cu, ku = cl.copy(), kl + np.abs(rng.normal(size=(n, r)))  # U >= L everywhere
    groups = [np.array([0]), np.array([1])]
    safe, viol = proved_fractions((cl, kl), (cu, ku), groups, lo, hi)
    assert np.all(safe + viol <= 1.0)
    for i in range(n):
        x = lo[i] + rng.random((20000, d)) * (hi[i] - lo[i])
        L = x @ cl[i].T + kl[i]
        U = x @ cu[i].T + ku[i]
        safe_mc = np.mean(np.all(L > 0, axis=1))  # every alternative has its (one) row proved positive
        viol_mc = np.mean(np.any(U <= 0, axis=1))  # some alternative has all its rows proved <= 0
        tol = 5 * np.sqrt(0.25 / 20000)
        assert safe[i] <= safe_mc + tol and viol[i] <= viol_mc + tol


def test_crown_affine_bounds_hold_at_sampled_points(rng):
    from helpers import random_net

    from nnverify.bounds import METHODS
    from nnverify.model.network import forward_layers

    for act in ("relu", "tanh", "sigmoid", "leaky"):
        net = random_net(rng, [3, 12, 12, 2], act=act)
        c = rng.normal(size=(6, 3))
        r = rng.random((6, 3)) * 0.5
        b = METHODS["crown"](net.layers, c - r, c + r, keep=True)
        (cl, kl), (cu, ku) = b.affine_lower, b.affine_upper
        for i in range(6):
            x = c[i] - r[i] + rng.random((2000, 3)) * 2 * r[i]
            y = forward_layers(net.layers, x)[-1]
            assert np.all(x @ cl[i].T + kl[i] <= y + 1e-12), act
            assert np.all(x @ cu[i].T + ku[i] >= y - 1e-12), act
        assert METHODS["crown"](net.layers, c - r, c + r, keep=True, upper_needed=False).affine_upper is None


def test_proved_fractions_of_a_network_bracket_its_true_shares(rng):
    """On a real network's margin (y_0 - y_1 <= 0 unsafe), the proved-violated fraction of a box is below
    the sampled violating share and the proved-safe fraction below the sampled safe share."""
    from helpers import random_net

    from nnverify.bounds import METHODS, margin_layers

    net = random_net(rng, [2, 16, 16, 2])
    layers = margin_layers(net, np.array([[1.0, -1.0]]), np.zeros(1))
    lo = rng.normal(size=(20, 2))
    hi = lo + rng.random((20, 2))
    b = METHODS["crown"](layers, lo, hi, keep=True)
    safe, viol = proved_fractions(b.affine_lower, b.affine_upper, [np.array([0])], lo, hi)
    assert (safe + viol).max() > 0.5  # they do prove something
    for i in range(20):
        x = lo[i] + rng.random((20000, 2)) * (hi[i] - lo[i])
        m = net(x) @ np.array([1.0, -1.0])
        tol = 5 * np.sqrt(0.25 / 20000)
        assert viol[i] <= np.mean(m <= 0) + tol and safe[i] <= np.mean(m > 0) + tol


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_search_with_partial_volumes_brackets_the_sampled_rate_and_closes_faster(seed):
    """Same box budget: the partial bookkeeping's bracket still contains the sampled violation rate,
    lies inside the whole-box one (up to rounding) and is narrower."""
    from helpers import random_net

    import nnverify
    from nnverify.spec import Box, Greater, Property

    rng = np.random.default_rng(seed)
    net = random_net(rng, [3, 16, 16, 2])
    prop = Property.of("p", Box(-np.ones(3), np.ones(3)), Greater(0, 1), 2)
    x = -1 + 2 * rng.random((200_000, 3))
    share = np.mean(prop.violates(net(x)))
    tol = 5 * np.sqrt(0.25 / 200_000)
    rates = {}
    for partial in (False, True):
        opts = nnverify.VerifyOptions(timeout=None, max_boxes=400, precision=0.0, jobs=1, batch_size=16,
                                      partial=partial)  # batches of 16: the same boxes in both runs
        res = nnverify.verify(net, prop, opts)
        r = res.violation_rate
        assert r.lower - tol <= share <= r.upper + tol
        v = res.volumes
        assert v["safe"] + v["violated"] + v["unknown"] == pytest.approx(1.0, abs=1e-9)
        rates[partial] = r
    whole, part = rates[False], rates[True]
    assert part.gap < whole.gap or whole.gap == 0
    assert part.lower >= whole.lower - 1e-12 and part.upper <= whole.upper + 1e-12


def test_partial_volumes_are_off_in_decide_mode_and_for_interval_bounds():
    from helpers import random_net

    import nnverify
    from nnverify.spec import Box, Greater, Property

    net = random_net(np.random.default_rng(5), [2, 8, 2])
    prop = Property.of("p", Box(-np.ones(2), np.ones(2)), Greater(0, 1), 2)
    for opts in (nnverify.VerifyOptions(method="interval", max_boxes=50, jobs=1),
                 nnverify.VerifyOptions(decide=True, max_boxes=50, jobs=1)):
        assert "partial_safe" not in nnverify.verify(net, prop, opts).volumes


def test_two_rows_of_a_wedge_hand_computed():
    """On [-1, 1]^2, U0 = x and U1 = x + 0.1 y: violated where x <= min(0, -0.1 y), share
    (1 + 0.95) / 4 = 0.4875. Bonferroni gives 1 - 0.5 - 0.5 = 0; the inner half-space W = U1 +
    (U0 - U1 + 0.1) / 2 = x + 0.05 y + 0.05 (D = -0.1 y in [-0.1, 0.1], slope 1/2) gives
    {x <= -0.05 - 0.05 y}: (2 - 0.1) / 4 = 0.475."""
    lo, hi = -np.ones((1, 2)), np.ones((1, 2))
    aff = _affine([[[1.0, 0.0], [1.0, 0.1]]], [[0.0, 0.0]])
    _, viol = proved_fractions(None, aff, [np.array([0, 1])], lo, hi)
    assert 0.475 - 1e-9 <= viol[0] <= 0.475


def test_inner_max_is_above_every_row_in_exact_arithmetic(rng):
    from fractions import Fraction

    from nnverify.search.partial import inner_max

    for trial in range(40):
        n, r, d = 5, int(rng.integers(2, 6)), int(rng.integers(1, 6))
        scale = 10.0 ** rng.uniform(-8, 8, size=(n, r, d))
        coef = rng.normal(size=(n, r, d)) * scale
        const = rng.normal(size=(n, r)) * 10.0 ** rng.uniform(-8, 8, size=(n, r))
        lo = rng.normal(size=(n, d)) * 10.0 ** rng.uniform(-3, 3)
        hi = lo + rng.random((n, d)) * rng.choice([0.0, 1e-6, 1.0, 100.0], size=(n, d))
        c, k = inner_max(coef, const, lo, hi)
        for i in range(n):
            if not np.isfinite(k[i]):
                continue
            corners = np.where((np.arange(1 << d)[:, None] >> np.arange(d)) & 1, hi[i], lo[i])
            pts = np.vstack([lo[i] + rng.random((8, d)) * (hi[i] - lo[i]), corners])  # the corners: D's extremes
            for x in pts:
                fx = [Fraction(float(v)) for v in x]
                w = sum(Fraction(float(a)) * b for a, b in zip(c[i], fx)) + Fraction(float(k[i]))
                top = max(sum(Fraction(float(a)) * b for a, b in zip(coef[i, j], fx)) + Fraction(float(const[i, j]))
                          for j in range(r))
                assert w >= top, (trial, i)


def test_violated_fractions_of_several_rows_are_below_the_sampled_shares(rng):
    """Four rows that differ a little (as the margins of one alternative often do): each holds on
    about half the box, so Bonferroni proves nothing, the inner half-space most of their intersection."""
    n, d, r = 40, 3, 4
    lo = rng.normal(size=(n, d))
    hi = lo + rng.random((n, d))
    cu = rng.normal(size=(n, 1, d)) + 0.1 * rng.normal(size=(n, r, d))
    ku = -(cu * (lo + hi)[:, None, :] / 2).sum(axis=2) + 0.05 * rng.normal(size=(n, r))
    _, viol = proved_fractions(None, (cu, ku), [np.array([0, 1, 2, 3])], lo, hi)
    mc = []
    for i in range(n):
        x = lo[i] + rng.random((20000, d)) * (hi[i] - lo[i])
        mc.append(np.mean(np.all(x @ cu[i].T + ku[i] <= 0, axis=1)))
        assert viol[i] <= mc[-1] + 5 * np.sqrt(0.25 / 20000)
    assert np.mean(viol) > 0.5 * np.mean(mc) > 0.1


def test_inner_max_works_in_float64_whatever_it_is_given():
    """Found by review: float32 coefficients were combined in float32 while charged float64's rounding."""
    from nnverify.search.partial import inner_max

    coef = np.array([[[1.0, 0.0], [1.0, 0.1]]], dtype=np.float32)
    c, k = inner_max(coef, np.zeros((1, 2), dtype=np.float32), -np.ones((1, 2), np.float32), np.ones((1, 2), np.float32))
    assert c.dtype == np.float64 and k.dtype == np.float64
