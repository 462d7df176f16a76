"""Proved parts of a box that is neither proved safe nor proved violated as a whole (partial volumes).

The backward (crown) bounds of the property margins are affine functions over a box,
``L_k(x) <= m_k(x) <= U_k(x)`` for every ``x`` of the box (:class:`~nnverify.bounds.base.Bounds`'
``affine_lower`` / ``affine_upper``, their constants with every rounding error already charged).
An unsafe alternative is "every margin row of it is ``<= 0``" (``< 0`` for a strict row), so:

* ``{x : U_k(x) <= 0 for every row k of alternative g}`` is proved violated. Its share is at least
  ``1 - sum_k (1 - share{U_k <= 0})`` (Bonferroni: the rows' complements can at most add up), and
  the proved-violated share of the box is at least the largest of these over the alternatives;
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
            viol_parts.append(1.0 - (1.0 - holds[:, idx]).sum(axis=1) if idx.size else np.ones(n))
    safe = np.zeros(n) if not safe_parts else 1.0 - (1.0 - np.stack(safe_parts, axis=1)).sum(axis=1)
    violated = np.zeros(n) if not viol_parts else np.stack(viol_parts, axis=1).max(axis=1)
    # the sums and differences above are rounded (t terms of at most 1: t u for the differences,
    # gamma(t) t for the sum, u for the last): step each result down past that
    t = max(len(groups), max((idx.size for idx in groups), default=0)) + 2
    safe = np.nextafter(np.clip(safe - t * t * 2.0**-52, 0.0, 1.0), 0.0)
    violated = np.nextafter(np.clip(violated - t * t * 2.0**-52, 0.0, 1.0), 0.0)
    return np.where(safe > 0, safe, 0.0), np.where(violated > 0, violated, 0.0)
