"""Proved parts of a box that is neither proved safe nor proved violated as a whole (partial volumes).

The backward (crown) bounds of the property margins are affine functions over a box,
``L_k(x) <= m_k(x) <= U_k(x)`` for every ``x`` of the box (:class:`~nnverify.bounds.base.Bounds`'
``affine_lower`` / ``affine_upper``, their constants with every rounding error already charged).
An unsafe alternative is "every margin row of it is ``<= 0``" (``< 0`` for a strict row), so:

* ``{x : U_k(x) <= 0 for every row k of alternative g}`` is proved violated. Its share is at least
  ``1 - sum_k (1 - share{U_k <= 0})`` (Bonferroni: the rows' complements can at most add up), and at
  least the share of ``{W_g <= 0}`` for an affine ``W_g >= max_k U_k`` on the box (:func:`inner_max`:
  the rows' maximum bounded above as a ReLU is, by the upper line of its triangle); the larger of the
  two counts, and the proved-violated share of the box is at least the largest over the alternatives
  (on ACAS Xu property 2's four rows Bonferroni alone lost 15 % of the violated share the affine
  bounds hold, the inner half-space 0.3 %: docs/benchmarks.md);
* ``{x : for every alternative g some row k of g has L_k(x) > 0}`` is proved safe. Each alternative
  is excluded on at least ``max_{k in g} share{L_k > 0}``, and all of them together on at least
  ``1 - sum_g (1 - that)``.

The shares of half-spaces come from :func:`nnverify.spec.halfspace.fast_shares_below`, sound lower
bounds under rounding. A boundary has volume 0 except where a function is constant on the box, and
there the half-space bound demands the constant be proved strictly on the right side, which is
what both a closed and a strict row need. The two parts are disjoint (``L <= m <= U``) and each is a
lower bound, so ``safe + violated <= 1`` and the box's unknown part is what is left.
"""

from __future__ import annotations

import numpy as np

from nnverify.bounds.relax import relu_slopes
from nnverify.fparith import ETA, SLACK, down, gamma, up
from nnverify.spec.halfspace import fast_shares_below


def _row_shares(coef, const, lower, upper, sign):
    """Per box and row, a lower bound of the share of the box where ``sign (coef · x + const) < 0``
    (``coef`` (n, r, d), ``const`` (n, r))."""
    n, r, d = coef.shape
    A = (sign * coef).reshape(n * r, d)
    C = (sign * const).reshape(n * r)
    lo = np.repeat(lower, r, axis=0)
    hi = np.repeat(upper, r, axis=0)
    return fast_shares_below(A, C, lo, hi).reshape(n, r)


def inner_max(coef, const, lower, upper):
    """An affine function ``(c (n, d), k (n,))`` with ``c · x + k >= max_j (coef[:, j] · x + const[:, j])``
    at every point of each box (``coef`` (n, r, d), ``const`` (n, r); real arithmetic of the stored
    floats, every rounding charged), so ``{c · x + k <= 0}`` lies inside every row's ``{... <= 0}``.

    Built row by row: with ``W >= max`` of the rows so far and the next row ``V``, ``max(W, V) = V +
    relu(W - V)``; over the box, ``D = W - V`` (affine) lies in ``[l, u]``, and where ``l < 0 < u``
    ``relu(D) <= s (D - l)`` for any ``s`` in ``[u / (u - l), 1]`` (the triangle's upper line), so
    ``V + s (W - V - l)`` is the next ``W``; where ``u <= 0`` it is ``V``, where ``l >= 0`` it stays
    ``W``. Rounding: ``[l, u]`` is widened by the dot product's error bound, and the new function's
    constant is raised by the error of its coefficients over the box (``max |x|`` per input) and of
    its own sum; a non-finite value leaves a function that proves nothing (NaN or an infinite constant,
    which :func:`~nnverify.spec.halfspace.fast_shares_below` counts as share 0)."""
    # float64 throughout: the charges below are float64's (a float32 input would round coarser)
    coef, const, lower, upper = (np.asarray(a, dtype=np.float64) for a in (coef, const, lower, upper))
    n, r, d = coef.shape
    xmax = np.maximum(np.abs(lower), np.abs(upper))
    c, k = coef[:, 0].copy(), const[:, 0].copy()
    with np.errstate(over="ignore", invalid="ignore"):
        for j in range(1, r):
            v, kv = coef[:, j], const[:, j]
            dc, dk = c - v, k - kv  # each off by a relative u of itself
            lo = np.where(dc > 0, dc * lower, dc * upper).sum(axis=1) + dk
            hi = np.where(dc > 0, dc * upper, dc * lower).sum(axis=1) + dk
            err = (gamma(d + 3) * ((np.abs(dc) * xmax).sum(axis=1) + np.abs(k) + np.abs(kv)) + (d + 3) * ETA) * SLACK
            lo, hi = down(lo - err), up(hi + err)
            mid, _, s = relu_slopes(lo, hi)  # s >= u / (u - l) rounded up, at most 1, where l < 0 < u
            s = s[:, None]
            nc = v + s * dc  # each entry off by at most gamma(4) (|v| + 2 |dc|)
            nk = kv + s[:, 0] * (dk - lo)
            charge = ((gamma(4) * (np.abs(v) + 2 * np.abs(dc)) + 2 * ETA) * xmax).sum(axis=1)
            charge += gamma(5) * (np.abs(kv) + 2 * np.abs(dk) + np.abs(lo)) + 2 * ETA
            nk = up(nk + charge * SLACK)
            off = hi <= 0  # the new row is the maximum: exactly it
            c = np.where(mid[:, None], nc, np.where(off[:, None], v, c))
            k = np.where(mid, nk, np.where(off, kv, k))
            bad = ~(np.isfinite(lo) & np.isfinite(hi))
            k = np.where(bad, np.nan, k)
    return c, k


def proved_fractions(affine_lower, affine_upper, groups, lower, upper):
    """Per box, ``(safe, violated)``: lower bounds of the fractions of each box ``[lower[i], upper[i]]``
    proved safe and proved violated by the affine bounds of its margin rows (``affine_*`` are
    ``(coef (n, rows, d), const (n, rows))``; ``affine_upper`` may be None: nothing is then proved
    violated). ``groups`` lists the margin rows of each unsafe alternative."""
    n = lower.shape[0]
    safe_parts, viol_parts = [], []
    if affine_lower is not None:
        excluded = _row_shares(*affine_lower, lower, upper, -1.0)  # share where L_k > 0
        for idx in groups:
            safe_parts.append(excluded[:, idx].max(axis=1) if idx.size else np.zeros(n))
    if affine_upper is not None:
        holds = _row_shares(*affine_upper, lower, upper, 1.0)  # share where U_k <= 0 (or < 0)
        for idx in groups:
            part = 1.0 - (1.0 - holds[:, idx]).sum(axis=1) if idx.size else np.ones(n)
            # the inner half-space where it may prove more: it lies inside every row's set, so its
            # share is at most the least of theirs (a choice of work: either bound is sound)
            better = np.nonzero(holds[:, idx].min(axis=1) > part + 1e-9)[0] if idx.size > 1 else ()
            if len(better):
                c, k = inner_max(affine_upper[0][better][:, idx], affine_upper[1][better][:, idx], lower[better],
                                 upper[better])
                part[better] = np.maximum(part[better], fast_shares_below(c, k, lower[better], upper[better]))
            viol_parts.append(part)
    safe = np.zeros(n) if not safe_parts else 1.0 - (1.0 - np.stack(safe_parts, axis=1)).sum(axis=1)
    violated = np.zeros(n) if not viol_parts else np.stack(viol_parts, axis=1).max(axis=1)
    # the sums and differences above are rounded (t terms of at most 1: t u for the differences,
    # gamma(t) t for the sum, u for the last): step each result down past that
    t = max(len(groups), max((idx.size for idx in groups), default=0)) + 2
    safe = np.nextafter(np.clip(safe - t * t * 2.0**-52, 0.0, 1.0), 0.0)
    violated = np.nextafter(np.clip(violated - t * t * 2.0**-52, 0.0, 1.0), 0.0)
    return np.where(safe > 0, safe, 0.0), np.where(violated > 0, violated, 0.0)
