"""The share of a box on one side of a hyperplane, as a sound lower bound, in exact arithmetic.

For an affine function ``f(x) = a · x + c`` and a box ``[l, u]``, :func:`share_below` bounds from
below the share (volume over the box's volume) of ``{x in box : f(x) <= 0}`` (``< 0`` when strict).
This is what turns a linear bound of a property margin over a box into a proved part of the box
without splitting it (issue 12: partial volumes).

**The formula.** With ``x_i = l_i + w_i t_i`` (``t`` uniform on the unit cube, over the box's
non-degenerate inputs), ``f(x) <= 0`` is ``sum_i b_i t_i <= s`` with ``b_i = a_i w_i`` and
``s = -(c + a · l)``. A negative ``b_i`` is turned positive by ``t_i -> 1 - t_i`` (which moves ``-b_i``
to the right-hand side). For positive ``b`` the share is the cumulative distribution of a weighted
sum of uniforms (inclusion–exclusion over the cube's vertices)::

    F(s) = sum over subsets S of {1..d} of (-1)^|S| (s - b_S)_+^d  /  (d! prod_i b_i)

**Sound under rounding, by not rounding.** Every float is a dyadic rational, so ``b``, ``s`` and
``F(s)`` are computed exactly with Python integers (all values scaled to one power of two) and only
the final quotient is rounded, downwards. The formula's catastrophic cancellation (terms far larger
than their alternating sum) then costs digits of nothing. Two reductions keep it small, both
lower bounds: a coefficient below ``2^-DROP_BITS`` of the largest is dropped and its whole
weight moved to the right-hand side (``b_i t_i <= b_i``, so the smaller set lies inside the exact
one); beyond ``MAX_DIMS`` coefficients the smallest are dropped the same way. Only subsets with
``b_S < s`` contribute; when ``s`` is past the middle, the complement ``1 - F(sum b - s)`` has fewer.

A boundary (``f = 0``) has volume 0 unless no coefficient is left, so strictness matters only then.
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np

from nnverify.fparith import ETA, SLACK, U, gamma

DROP_BITS = 48  # coefficients below 2^-48 of the largest are moved to the constant (a lower bound)
MAX_DIMS = 16  # at most this many coefficients enter the vertex sum (2^16 subsets at worst)


def _scaled(values) -> tuple:
    """Exact rationals (Fractions) as integers over one common power of two: ``(ints, shift)`` with
    ``value = int * 2^-shift``."""
    dens = [v.denominator for v in values]
    shift = max(d.bit_length() - 1 for d in dens) if dens else 0
    return [v.numerator * ((1 << shift) // v.denominator) for v in values], shift


def _cdf(b: list, s: int) -> Fraction:
    """Exact ``P(sum_i b_i t_i <= s)`` for positive integers ``b`` and an integer ``s``, ``t`` uniform
    on the unit cube (the boundary has volume 0)."""
    total = sum(b)
    if s <= 0:
        return Fraction(0)
    if s >= total:
        return Fraction(1)
    if 2 * s > total:  # the complement has fewer vertices below it: 1 - P(sum b (1 - t) < total - s)
        return 1 - _cdf(b, total - s)
    d = len(b)
    order = sorted(b, reverse=True)
    acc = 0

    def walk(k, used, sign):  # subsets with b_S < s, largest coefficients first
        nonlocal acc
        acc += sign * (s - used) ** d
        for j in range(k, d):
            nxt = used + order[j]
            if nxt < s:
                walk(j + 1, nxt, -sign)

    walk(0, 0, 1)
    return Fraction(acc, math.factorial(d) * math.prod(b))


def share_below_exact(a, c, lower, upper, strict: bool = False) -> Fraction:
    """A lower bound (exact rational) of the share of the box where ``a · x + c <= 0`` (``< 0`` if
    ``strict``); ``c`` may be a sequence of floats, summed exactly. Degenerate inputs (``l == u``)
    enter the constant."""
    a, lower, upper = (np.asarray(v, dtype=np.float64) for v in (a, lower, upper))
    cs = np.atleast_1d(np.asarray(c, dtype=np.float64))
    if not all(np.all(np.isfinite(v)) for v in (a, lower, upper, cs)) or np.any(upper < lower):
        return Fraction(0)  # nothing is proved on a box that is not one
    const = sum((Fraction(float(v)) for v in cs), Fraction(0))
    coefs = []
    for ai, li, ui in zip(a, lower, upper):
        fa, fl = Fraction(float(ai)), Fraction(float(li))
        const += fa * fl
        if ui > li and ai != 0:
            coefs.append(fa * (Fraction(float(ui)) - fl))
    # sum b_i t_i <= s, with every b_i > 0 (t_i -> 1 - t_i where b_i < 0)
    s = -const
    b = []
    for bi in coefs:
        if bi < 0:
            s -= bi
            b.append(-bi)
        else:
            b.append(bi)
    if b:
        b.sort(reverse=True)
        keep = [x for x in b[:MAX_DIMS] if x * (1 << DROP_BITS) >= b[0]]
        s -= sum(b[len(keep):], Fraction(0))  # dropped weight: a smaller set inside the exact one
        b = keep
    if not b:
        return Fraction(1) if (s > 0 if strict else s >= 0) else Fraction(0)
    ints, _ = _scaled(b + [s])
    return _cdf(ints[:-1], ints[-1])


def round_down(q: Fraction) -> float:
    """The largest float at most ``q`` (``q`` in [0, 1])."""
    if q <= 0:
        return 0.0
    if q >= 1:
        return 1.0
    f = q.numerator / q.denominator  # correctly rounded
    if Fraction(f) > q:
        f = math.nextafter(f, 0.0)
    return f


def share_below(a, c, lower, upper, strict: bool = False) -> float:
    """:func:`share_below_exact`, rounded down to a float."""
    return round_down(share_below_exact(a, c, lower, upper, strict))


def shares_below(A, C, lower, upper, strict=False) -> np.ndarray:
    """:func:`share_below` for each row of a batch: ``A`` (n, d), ``C`` (n,) or (n, k) constants summed
    exactly, ``lower``/``upper`` (n, d); ``strict`` a bool or (n,) mask."""
    n = A.shape[0]
    C = np.asarray(C, dtype=np.float64).reshape(n, -1)
    strict = np.broadcast_to(np.asarray(strict, dtype=bool), (n,))
    return np.array([share_below(A[i], C[i], lower[i], upper[i], bool(strict[i])) for i in range(n)])


# ---- the same bound in float64, for batches: rigorous error terms instead of exact arithmetic ----

FLOAT_DROPS = (1e-3, 1e-1)  # the float path drops coefficients below these shares of the largest
FLOAT_DIMS = 10  # and keeps at most this many (2^10 vertices)
CLOSE = 1e-9  # a row whose bound is within this of its own exact share is not computed again


def _subsets(k: int) -> tuple:
    """The 2^k subsets of k coefficients as a 0/1 matrix (2^k, k), and their signs (-1)^|S|."""
    idx = np.arange(1 << k)
    S = ((idx[:, None] >> np.arange(k)) & 1).astype(np.float64)
    return S, np.where(S.sum(axis=1) % 2 == 0, 1.0, -1.0)


def _power(x, k: int):
    """``x ** k`` for an integer ``k >= 0`` by repeated squaring: a product of ``k`` factors, so off by
    a relative ``gamma(k - 1)`` at most whatever the order (Higham, Lemma 3.1), as pow is; a few times
    faster than numpy's pow on large arrays."""
    if k == 0:
        return np.ones_like(x)
    out, sq = None, x
    while True:
        if k & 1:
            out = sq if out is None else out * sq
        k >>= 1
        if not k:
            return out
        sq = sq * sq


#: the error of a vertex term is charged as if its base were at least this many times its own error
#: bound, plus a constant for the bases below that (see :func:`_cdf_bounds`)
_FAR = 2.0**20


def _cdf_bounds(beta, s, k: int):
    """Per row, ``(F, E)`` with ``|F - P(sum beta t <= s)| <= E`` for positive ``beta`` (n, k) of
    largest entry in [1, 2) and exact ``s`` (n,) positive, the float64 vertex sum with its error bound.

    Each vertex term is ``(s - b_S)_+^k``; its base is computed with an error of at most
    ``delta_S = gamma(k + 1) (s + b_S)``. A base computed at ``<= -delta_S`` is exactly ``<= 0``: the
    term is 0, exactly. Any other has ``b_S < s + 2 delta_S``, so ``delta_S <= delta = 2 gamma(k + 1) s
    (1 + 2 gamma(k + 1))`` (up to a relative ``gamma^2``, inside ``SLACK``), and its power is off by
    at most ``k delta (pos + delta)^(k - 1)`` (the mean value theorem), which is at most
    ``k delta (pos^(k - 1) (1 + 2 (k - 1) / F) + ((F + 1) delta)^(k - 1))`` with ``F`` =
    :data:`_FAR` (whether ``pos >= F delta`` or not): the sum over the vertices needs the powers
    ``pos^(k - 1)`` the terms are made of, not a second power of every base. Underflow is charged on
    its own (an absolute term per product)."""
    S, sign = _subsets(k)
    BS = beta @ S.T  # (n, 2^k); each entry a sum of at most k positive terms: relative gamma(k)
    pos = np.maximum(s[:, None] - BS, 0.0)
    low = _power(pos, k - 1)  # relative gamma(k - 2): a product of k - 1 factors, in any order
    term = low * pos  # relative gamma(k - 1) of pos^k
    total = term @ sign
    D = math.factorial(k) * np.prod(beta, axis=1)  # relative gamma(k + 1)
    F = total / D
    g = gamma(k + 1)
    delta = 2 * g * s * (1 + 2 * g)
    near = ((_FAR + 1) * delta) ** (k - 1) * (1 << k)  # the bases below _FAR delta, all 2^k of them
    far = low.sum(axis=1) * (1 + 2 * (k - 1) / _FAR) * (1 + gamma(k + (1 << k)))  # the others' powers, summed
    err = k * delta * (far + near)  # from the error of each base
    err += (gamma(k) + gamma(1 << k) * (1 + gamma(k))) * term.sum(axis=1)  # the powers and the sum
    # underflow, which the relative bounds above do not cover (a tiny s makes every term subnormal):
    # each of the k products of a term may lose ETA, carried through at most k factors of at most
    # max(s, 1); the error terms' own products likewise
    err += (1 << k) * (k + 4) * ETA * np.maximum(s, 1.0) ** k
    # D is off by a relative gamma(k) (k - 1 products and k!), F by one more rounding
    E = (err / D * (1 + gamma(k + 2)) + np.abs(F) * gamma(k + 2)) * (1 + gamma(4)) * SLACK + 2 * ETA
    return F, E


def fast_shares_below(A, C, lower, upper) -> np.ndarray:
    """Per row of a batch, a sound lower bound (float) of the share of the box ``[lower[i], upper[i]]``
    where ``A[i] · x + C[i] <= 0`` (or ``< 0``: the same share unless no coefficient is left, when
    the constant must be proved negative). Float64 with rigorous error terms, so it may be looser
    than :func:`share_below` (it drops more coefficients and subtracts its own error): it is meant
    for whole batches of boxes. Rows with infinite or NaN values, or inverted boxes, get 0.

    Coefficients below a share of the largest are dropped (their weight moved to the constant): at
    ``FLOAT_DROPS[0]`` and at ``FLOAT_DROPS[1]``, and the larger of the two bounds is kept (many
    coefficients just above a threshold make the vertex sum ill-conditioned; dropping them is then
    the better bound). Dropping more coefficients shrinks the set, so a row whose first bound is
    within ``CLOSE`` of that set's exact share could gain no more than that: it is not computed again
    (a choice of work, not of soundness: each bound is sound on its own)."""
    A = np.asarray(A, dtype=np.float64)
    n, d = A.shape
    C = np.asarray(C, dtype=np.float64).reshape(n)
    lower = np.asarray(lower, dtype=np.float64).reshape(n, d)
    upper = np.asarray(upper, dtype=np.float64).reshape(n, d)
    out = np.zeros(n)
    with np.errstate(over="ignore", invalid="ignore", under="ignore", divide="ignore"):
        ok, beta, s, s_err = _prepare(A, C, lower, upper)
        kept, loose = None, np.ones(n, dtype=bool)
        for drop in FLOAT_DROPS:
            now = _kept(beta, drop)
            fresh = ok if kept is None else ok & loose & np.any(now != kept, axis=1)  # the same coefficients: same bound
            got, err = _shares(fresh, beta, s, s_err, drop)
            out = np.maximum(out, got)
            loose = fresh & ~(err <= CLOSE)
            kept = now
    return np.where(np.isfinite(out), out, 0.0)



def _prepare(A, C, lower, upper):
    """Per row: whether it can be bounded, the sorted (descending) coefficients ``beta >= 0`` of
    ``sum beta t <= s`` over the unit cube, ``s`` and a bound of its error (``s`` is exact up to
    ``s_err``, the coefficients' own rounding included)."""
    n, d = A.shape
    w = upper - lower
    b = A * w
    ok = (np.isfinite(b).all(axis=1) & np.isfinite(C) & np.isfinite(lower).all(axis=1)
          & np.isfinite(upper).all(axis=1) & (w >= 0).all(axis=1))
    b = np.where(ok[:, None], b, 0.0)
    al = np.where(ok[:, None], A * lower, 0.0)
    Cz = np.where(ok, C, 0.0)
    # s = -(C + A · l) with its error; the error of each b_i (w's rounding and the product's, plus
    # underflow) moves to s too: sum b t <= s - sum |db| implies the exact inequality
    s = -(Cz + al.sum(axis=1))
    s_err = gamma(d + 1) * (np.abs(Cz) + np.abs(al).sum(axis=1)) + (d + 2) * ETA
    b_err = (3 * U * np.abs(b) + 2 * ETA).sum(axis=1)
    # t_i -> 1 - t_i where b_i < 0: s grows by |b_i|
    neg = np.where(b < 0, -b, 0.0).sum(axis=1)
    s = s + neg
    s_err = s_err + gamma(d + 2) * (np.abs(s) + neg) + b_err
    beta = -np.sort(-np.abs(b), axis=1)
    return ok & np.isfinite(s) & np.isfinite(s_err), beta, s, s_err


def _kept(beta, drop: float) -> np.ndarray:
    """The coefficients that enter the vertex sum: at least ``drop`` of the largest, the first
    ``FLOAT_DIMS`` of them."""
    return (beta > 0) & (beta >= drop * beta[:, :1]) & (np.arange(beta.shape[1]) < FLOAT_DIMS)


def _shares(ok, beta, s, s_err, drop: float):
    """The lower bounds of :func:`fast_shares_below` with coefficients below ``drop`` of the largest
    (and beyond ``FLOAT_DIMS``) moved to the constant (0 for the rows ``ok`` leaves out), and per row
    how far below the exact share of that smaller set each may be (inf where not computed)."""
    n, d = beta.shape
    keep = _kept(beta, drop)
    dropped = np.where(keep, 0.0, beta).sum(axis=1)
    s = s - dropped
    s_low = np.nextafter(s - (s_err + gamma(d + 2) * (np.abs(s) + dropped)), -np.inf)
    out = np.zeros(n)
    err = np.full(n, np.inf)
    k_of = keep.sum(axis=1)
    none = ok & (k_of == 0)
    out[none] = np.where(s_low[none] > 0, 1.0, 0.0)
    err[none] = 0.0  # no coefficient left: the set is all of the box or none of it, exactly
    for k in np.unique(k_of[ok & (k_of > 0)]):
        rows = np.nonzero(ok & (k_of == k))[0]
        # scaled by a power of two (exact: ldexp), the largest coefficient in [1, 2)
        e = 1 - np.frexp(beta[rows, 0])[1]
        bk = np.ldexp(beta[rows, :k], e[:, None])
        sk = np.ldexp(s_low[rows], e)
        sk = np.where(np.abs(sk) < 2.0**-1000, np.minimum(sk, 0.0), sk)  # scaled down past the normals
        total_hi = np.nextafter(bk.sum(axis=1) * (1 + gamma(k)), np.inf)
        out[rows] = np.where(sk >= total_hi, np.where(np.isfinite(sk), 1.0, 0.0), 0.0)  # all or nothing
        inside = (sk > 0) & (sk < total_hi)
        err[rows[sk <= 0]] = 0.0  # nothing of the set: the bound 0 is its share
        err[rows[(sk >= total_hi) & np.isfinite(sk)]] = 0.0  # all of it
        if not inside.any():
            continue
        rows, bk, sk, total_hi = rows[inside], bk[inside], sk[inside], total_hi[inside]
        # past the middle, the complement: P(sum b t <= s) = 1 - P(sum b t' < T - s), which needs an
        # upper bound of the complement's share (its argument rounded up, F + E rounded up)
        flip = 2 * sk > total_hi
        arg = np.where(flip, np.nextafter(total_hi - sk, np.inf), sk)
        F, E = _cdf_bounds(bk, arg, int(k))
        low = np.where(flip, 1.0 - np.nextafter(F + E, np.inf), F - E)
        fine = np.isfinite(low)
        low = np.where(fine, low, 0.0)
        out[rows] = np.clip(np.nextafter(low, -np.inf), 0.0, 1.0)
        err[rows] = np.where(fine, 2 * E + 4 * U, np.inf)
    return out, err
