"""The share of a box below a hyperplane (nnverify.spec.halfspace): hand-computed cases, exact
rationals, ill-conditioned and degenerate inputs, and the float path never above the exact one."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from nnverify.spec import halfspace
from nnverify.spec.halfspace import fast_shares_below, share_below, share_below_exact

UNIT2 = ([0.0, 0.0], [1.0, 1.0])


@pytest.mark.parametrize("a, c, box, want", [
    ([1.0, 1.0], -1.0, UNIT2, Fraction(1, 2)),  # a triangle
    ([1.0, -1.0], 0.0, UNIT2, Fraction(1, 2)),  # x <= y
    ([1.0, 1.0], -1.5, UNIT2, Fraction(7, 8)),  # all but a corner triangle of area 1/8
    ([1.0, 1.0, 1.0], -1.0, ([0.0] * 3, [1.0] * 3), Fraction(1, 6)),  # a corner simplex
    ([1.0, 1.0, 1.0], -2.0, ([0.0] * 3, [1.0] * 3), Fraction(5, 6)),
    ([2.0, 1.0], -1.0, ([0.0, 0.0], [1.0, 2.0]), Fraction(1, 8)),  # 2x + y <= 1 on [0,1]x[0,2]: area 1/4 of 2
    ([1.0, 5.0], -1.125, ([0.0, 0.125], [1.0, 0.125]), Fraction(1, 2)),  # a degenerate input enters the constant
    ([3.0], -7.0, ([2.0], [4.0]), Fraction(1, 6)),  # 3x <= 7 on [2, 4]: x <= 7/3
    ([1.0, 1.0], 5.0, UNIT2, Fraction(0)),
    ([1.0, 1.0], -5.0, UNIT2, Fraction(1)),
])
def test_hand_computed_shares(a, c, box, want):
    assert share_below_exact(a, c, *box) == want
    assert share_below(a, c, *box) <= float(want) and share_below(a, c, *box) == pytest.approx(float(want), abs=1e-15)
    fast = fast_shares_below(np.array([a]), np.array([c]), np.array([box[0]]), np.array([box[1]]))[0]
    assert fast <= float(want) and fast == pytest.approx(float(want), abs=1e-9)


def test_an_ill_conditioned_coefficient_is_exact_not_cancelled():
    """t1 + 1e-8 t2 <= 1/2 has share exactly 1/2 - 1e-8/2: the naive vertex formula cancels here."""
    eps = 1e-8
    assert share_below_exact([1.0, eps], -0.5, *UNIT2) == Fraction(1, 2) - Fraction(eps) / 2
    tiny = share_below_exact([1.0, 1e-20], -0.5, *UNIT2)  # dropped: a lower bound, and barely below
    assert Fraction(1, 2) - Fraction(1e-20) <= tiny <= Fraction(1, 2) - Fraction(1e-20) / 2


def test_constants_decide_when_no_coefficient_is_left():
    zero = ([0.0, 0.0], UNIT2)
    assert share_below_exact(zero[0], 0.0, *UNIT2) == 1 and share_below_exact(zero[0], 0.0, *UNIT2, strict=True) == 0
    assert share_below_exact(zero[0], [-1.0, 1.0], *UNIT2, strict=True) == 0  # constants are summed exactly
    assert share_below_exact(zero[0], [-1.0, 1.0 + 2**-52], *UNIT2) == 0  # 2^-52 > 0
    assert share_below_exact(zero[0], [1.0, -1.0 - 2**-52], *UNIT2, strict=True) == 1
    fast = fast_shares_below(np.zeros((3, 2)), np.array([-1.0, 0.0, 1.0]), np.zeros((3, 2)), np.ones((3, 2)))
    assert list(fast) == [1.0, 0.0, 0.0]  # 0 <= 0 is not proved in floats: a lower bound


def test_exact_share_matches_monte_carlo_and_the_float_path_stays_below():
    rng = np.random.default_rng(7)
    for d in (1, 2, 3, 5, 8):
        n = 40
        A = rng.normal(size=(n, d)) * np.exp(rng.normal(size=(n, d)))
        lo = rng.normal(size=(n, d))
        hi = lo + rng.random((n, d)) * 2
        C = -(A * (lo + hi) / 2).sum(axis=1) + rng.normal(size=n) * np.abs(A * (hi - lo)).sum(axis=1) * 0.3
        fast = fast_shares_below(A, C, lo, hi)
        for i in range(n):
            exact = share_below_exact(A[i], C[i], lo[i], hi[i])
            assert fast[i] <= exact, (d, i)
            assert float(exact) - fast[i] < 2e-3
            if i < 5:
                x = lo[i] + rng.random((20000, d)) * (hi[i] - lo[i])
                mc = np.mean(x @ A[i] + C[i] <= 0)
                assert abs(mc - float(exact)) <= 5 * np.sqrt(0.25 / 20000) + 1e-12


def test_rounding_of_the_constant_is_charged():
    """c + a · l is not computed exactly in floats: a box whose hyperplane sits within rounding of a
    face must not be credited with the side the rounding favours."""
    a = np.array([[1.0, 1e-17]])
    lo = np.array([[0.1, 0.0]])
    hi = np.array([[0.3, 1.0]])
    c = np.array([-0.1])  # f = x - 0.1 + 1e-17 y: f <= 0 only on a set of share 0 (x = 0.1 exactly)
    assert fast_shares_below(a, c, lo, hi)[0] == 0.0
    assert share_below_exact(a[0], c[0], lo[0], hi[0]) == 0


def test_found_by_review_subnormal_scales_float32_boxes_and_bad_boxes():
    """A subnormal largest coefficient once scaled to inf (share 1); float32 boxes were subtracted in
    float32; NaN or inverted boxes must prove nothing."""
    one = (np.zeros((1, 1)), np.ones((1, 1)))
    for A, C in (([[1e-310]], [-5e-311]), ([[1e-310]], [-1e-320]), ([[1e-310, -3e-311]], [-1e-320])):
        A = np.array(A)
        lo, hi = np.zeros_like(A), np.ones_like(A)
        exact = share_below_exact(A[0], C[0], lo[0], hi[0])
        assert fast_shares_below(A, np.array(C), lo, hi)[0] <= exact
    got = fast_shares_below(np.array([[1.0]]), np.array([-(3.0 - 1e-9)]),
                            np.array([[-1e-7]], np.float32), np.array([[3.0]], np.float32))[0]
    assert got <= share_below_exact([1.0], -(3.0 - 1e-9), [float(np.float32(-1e-7))], [3.0])
    assert share_below_exact([1.0], -0.5, [0.0], [np.nan]) == 0
    assert share_below_exact([1.0], -0.5, [1.0], [0.0]) == 0
    assert fast_shares_below(np.array([[1.0]]), np.array([-0.5]), *one)[0] == pytest.approx(0.5)
    assert fast_shares_below(np.array([[1.0]]), np.array([-0.5]), np.ones((1, 1)), np.zeros((1, 1)))[0] == 0


def test_many_coefficients_near_the_drop_threshold_keep_a_useful_bound():
    for k in range(6, 11):
        a = np.array([[1.0] + [1.01e-3] * (k - 1)])
        got = fast_shares_below(a, np.array([-0.5]), np.zeros_like(a), np.ones_like(a))[0]
        assert 0.48 < got <= share_below_exact(a[0], -0.5, np.zeros(k), np.ones(k))


def test_a_row_bounded_closely_is_not_computed_again_and_loses_nothing(monkeypatch):
    """A row whose first bound is within CLOSE of its set's share skips the second drop level: the
    bounds equal those computed with both levels everywhere, up to CLOSE, and stay below the exact
    share."""
    import nnverify.spec.halfspace as halfspace

    rng = np.random.default_rng(3)
    n, d = 400, 9
    A = rng.normal(size=(n, d)) * rng.choice([1.0, 0.05, 0.003], size=(n, d))
    A[: n // 4, 1:] = 1.01e-3  # ill-conditioned at the first level: the second is the better bound
    lower = rng.uniform(-1, 0, size=(n, d))
    upper = lower + 1.0
    upper[n // 4:] = lower[n // 4:] + rng.uniform(0.01, 1, size=(n - n // 4, d))
    C = -(A * (lower + upper) / 2).sum(axis=1) + rng.normal(scale=0.3, size=n)
    fast = fast_shares_below(A, C, lower, upper)
    monkeypatch.setattr(halfspace, "CLOSE", -1.0)  # every row computed at both levels
    both = fast_shares_below(A, C, lower, upper)
    assert np.all(fast <= both) and np.all(both - fast <= 2 * 1e-9)
    monkeypatch.setattr(halfspace, "CLOSE", np.inf)  # never computed again: the ill-conditioned rows lose
    assert np.any(both - fast_shares_below(A, C, lower, upper) > 0.1)
    for i in range(0, n, 40):
        assert fast[i] <= share_below_exact(A[i], C[i], lower[i], upper[i])


def _exact_cdf(beta, s) -> Fraction:
    ints, _ = halfspace._scaled([Fraction(float(b)) for b in beta] + [Fraction(float(s))])
    return halfspace._cdf(ints[:-1], ints[-1])


def test_the_vertex_sums_error_bound_holds_against_exact_arithmetic():
    """The float vertex sum F and its bound E: F - E <= the exact share <= F + E, including arguments
    next to a vertex (bases of either sign near 0), ill-conditioned coefficients and every k used."""
    rng = np.random.default_rng(7)
    for k in range(1, 11):
        beta = np.exp(rng.uniform(np.log(1e-3), 0.0, (40, k)))
        beta = -np.sort(-beta, axis=1)
        beta = beta / beta[:, :1] * rng.uniform(1.0, 2.0, (40, 1))
        S = (np.arange(1 << k)[:, None] >> np.arange(k)) & 1
        vertex = (beta @ S.T)[np.arange(40), rng.integers(0, 1 << k, 40)]
        s = np.where(np.arange(40) % 2 == 0, rng.uniform(0.0, 0.5, 40) * beta.sum(axis=1),
                     np.abs(vertex + rng.choice([-1.0, 1.0], 40) * rng.uniform(0, 1e-12, 40)))
        s = np.maximum(s, 1e-3)
        # and ill-conditioned rows: one large coefficient, the others small (terms ~0.1 whose
        # alternating sum is ~1e-10: the error bound decides), the argument at a vertex or between
        small = np.array([1e-2, 3e-3, 1e-3])[np.arange(6) % 3]
        hard = np.hstack([np.full((6, 1), 1.5), np.repeat(small[:, None], k - 1, axis=1)])
        at = np.array([0.75, 0.3, 0.75, 1.5 - 1e-9, 0.75 + 1e-3 * (k - 1), 1.0])
        beta, s = np.vstack([beta, hard]), np.concatenate([s, at])
        F, E = halfspace._cdf_bounds(beta, s, k)
        assert np.all(E >= 0) and np.median(E) < 1e-6  # checked where it is tight
        for i in range(beta.shape[0]):
            exact = _exact_cdf(beta[i], s[i])
            assert Fraction(float(F[i])) - Fraction(float(E[i])) <= exact <= Fraction(float(F[i])) + Fraction(float(E[i]))


def test_powers_by_squaring_match_pow():
    x = np.random.default_rng(0).uniform(0, 3, 1000)
    for k in range(0, 12):
        assert np.allclose(halfspace._power(x, k), x**k, rtol=1e-14, atol=0)


def test_the_vertex_sums_error_bound_holds_where_every_term_underflows():
    """Found by review: for an argument near 2^-104 every term (s - b_S)^k is subnormal, where relative
    error bounds say nothing; the bound charges underflow too."""
    rng = np.random.default_rng(0)
    for k in range(2, 11):
        beta = np.array([1.5] + [1.6e-3 * (1 + 1e-3 * j) for j in range(k - 1)])[None, :]
        for arg in (1 + rng.random(20)) * 2.0 ** rng.uniform(-1022 / k - 8, -1022 / k + 8, 20):
            F, E = halfspace._cdf_bounds(beta, np.array([arg]), k)
            exact = _exact_cdf(beta[0], arg)
            assert Fraction(float(F[0])) - Fraction(float(E[0])) <= exact <= Fraction(float(F[0])) + Fraction(float(E[0]))
