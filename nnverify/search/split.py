"""Split heuristics: which input dimension to bisect, for each box of a batch.

* ``widest``: the longest side, normalised by the domain's side (ties to the lowest index).
* ``smear`` (ReluVal, Wang et al. 2018): for the margin row that blocks the proof, an interval of its
  gradient with respect to the inputs over the box is propagated backwards through the layers
  (each layer's ``backward_interval``: for a ReLU the masks the forward bounds found, derivative
  ``[1,1]`` for active, ``[0,0]`` for inactive, ``[0,1]`` for unstable units; for another activation
  the interval of its derivative over the unit's bounds); the smear of input ``i`` is
  ``max|grad_i| * width_i``, the most the margin can move along it.

  The masks come from the bound method's own pre-activation bounds (tighter with ``linear``).
* ``coef``: with the linear method, ``|coef_i| * width_i``, the part of the margin's lower bound that
  input ``i``'s width costs. It is blind to inputs that act only through unstable ReLUs.

Each box has a *target row* (:func:`target_rows`): for a box whose centre is safe, the margin row
closest to a proof of safety within the unsafe alternative furthest from it; for a box whose centre
violates alternative ``k``, the row of ``k`` furthest from a proof of violation. A heuristic is
``f(layers, lower, upper, scale, rows, bounds) -> dims``, where ``bounds`` is what the bound method
kept (a :class:`~nnverify.bounds.base.Bounds`: ``pre``, the bounds entering each layer; ``coef``, the
input coefficients of the margin rows' lower linear bounds), or None. Heuristics steer the search only; they never affect soundness.
"""

from __future__ import annotations

import numpy as np

from nnverify.bounds.interval import interval_bounds


def split_widest(layers, lower, upper, scale, rows, bounds):
    return np.argmax((upper - lower) / scale, axis=1)


def target_rows(margin_lower, margin_upper, groups, hit):
    """Per box, the margin row to split for (see the module docstring); ``hit`` is the alternative
    the box's centre violates, or -1."""
    n = margin_lower.shape[0]
    worst = np.full(n, np.inf)
    row = np.zeros(n, dtype=np.int64)
    for idx in groups:
        if idx.size == 0:
            continue
        local = margin_lower[:, idx]
        best = local.argmax(axis=1)
        value = local[np.arange(n), best]
        take = value < worst
        worst = np.where(take, value, worst)
        row = np.where(take, idx[best], row)
    for k, idx in enumerate(groups):
        mine = hit == k
        if idx.size and mine.any():
            row[mine] = idx[margin_upper[mine][:, idx].argmax(axis=1)]
    return row


def split_smear(layers, lower, upper, scale, rows, bounds):
    return _pick(_gradient_smear(layers, lower, upper, rows, bounds), lower, upper, scale)


def split_coef(layers, lower, upper, scale, rows, bounds):
    if bounds is None or bounds.coef is None:
        return split_smear(layers, lower, upper, scale, rows, bounds)
    smear = np.abs(bounds.coef[np.arange(lower.shape[0]), :, rows]) * (upper - lower)
    return _pick(smear, lower, upper, scale)


def _pick(smear, lower, upper, scale):
    n = lower.shape[0]
    dims = np.argmax(smear, axis=1)
    flat = smear[np.arange(n), dims] <= 0
    if np.any(flat):
        dims[flat] = split_widest(None, lower[flat], upper[flat], scale, None, None)
    return dims


def _gradient_smear(layers, lower, upper, rows, bounds):
    seen = (bounds if bounds is not None and bounds.pre is not None
            else interval_bounds(layers, lower, upper, keep=True)).pre
    g_lo = g_hi = layers[-1].W[rows]  # (n, k): the exact gradient of the chosen margin row
    for layer, (lo, hi) in zip(reversed(layers[:-1]), reversed(seen[:-1])):
        g_lo, g_hi = layer.backward_interval(g_lo, g_hi, lo, hi)
    return np.maximum(np.abs(g_lo), np.abs(g_hi)) * (upper - lower)


SPLITS = {
    "widest": split_widest,
    "smear": split_smear,
    "coef": split_coef,
}
