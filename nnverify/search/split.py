"""Splitting boxes: which input dimension to bisect, for each box of a batch (the heuristics), and the
bisection itself (:func:`bisect`, a pure function of the boxes).

Box ``i`` is cut at the midpoint of side ``dims[i]`` into a lower and an upper half, one level deeper.
It is a **leaf** instead (left as it is) when it is at ``max_depth`` or when that side has no float
strictly between its ends (a side of width zero, or two adjacent floats): halving it would give a
child equal to its parent.

The heuristics:

* ``widest``: the longest side, normalised by the domain's side (ties to the lowest index).
* ``smear`` (ReluVal, Wang et al. 2018): for the margin row that blocks the proof, an interval of its
  gradient with respect to the inputs over the box is propagated backwards through the layers
  (each layer's ``backward_interval``: for a ReLU the masks the forward bounds found, derivative
  ``[1,1]`` for active, ``[0,0]`` for inactive, ``[0,1]`` for unstable units; for another activation
  the interval of its derivative over the unit's bounds); the smear of input ``i`` is
  ``max|grad_i| * width_i``, the most the margin can move along it.

  The masks come from the bound method's own pre-activation bounds (tighter with ``linear``).
* ``relax`` (the default): the input whose width causes the most relaxation error in the target row's
  bound, and along which the row moves most. Its score is the sum of two shares, each relative to
  the box's largest: the relaxation error charged to the input (below) and its smear (as ``smear``).
  Each unstable ReLU unit ``j`` (bounds ``[l, u]``) stands in the row's bound for its triangle,
  whose height is ``-l u / (u - l)``; its cost in the row is that height times ``|lam_j|``, the row's
  weight on the unit (a backward pass of the row through the network, each ReLU replaced by the
  slope of its line: the adaptive lower one where ``lam > 0``, the upper one where ``lam < 0``). Input
  ``i`` is charged the part of each unit's range ``u - l`` that its width spans, ``|J_ji| width_i /
  (u - l)``, with ``J`` the Jacobian of the unit's input in the network whose unstable units are
  replaced by their upper lines' slopes (a forward pass). Halving the input with the largest charge
  shrinks the most triangles the row pays for; the smear's share keeps the inputs the row varies
  along most in play (the relaxation error alone lost to ``smear`` on the shallow retraction
  policies, the sum about ties with it there). Networks with other activations than ReLU between their affine
  layers fall back to ``smear``. Measured (docs/benchmarks.md): ACAS Xu decided in 22 % less time
  than with ``smear``, with half the boxes; its property 2's violation-rate gap 2.5x smaller at 60 s;
  the retraction study's gaps about the same (their mean 1 % smaller, 10 smaller and 8 larger).
* ``coef``: with the linear method, ``|coef_i| * width_i``, the part of the margin's lower bound that
  input ``i``'s width costs. It is blind to inputs that act only through unstable ReLUs.

Each box has a *target row* (:func:`target_rows`): for a box whose centre is safe, the margin row
closest to a proof of safety within the unsafe alternative furthest from it; for a box whose centre
violates alternative ``k``, the row of ``k`` furthest from a proof of violation. A heuristic is
``f(layers, lower, upper, scale, rows, bounds) -> dims``, where ``bounds`` is what the bound method
kept (a :class:`~nnverify.bounds.base.Bounds`: ``pre``, the bounds entering each layer; ``coef``, the
input coefficients of the margin rows' lower linear bounds), or None. No heuristic picks a side that
cannot be halved (no float strictly between its ends) while another side can be. Heuristics steer the
search only; they never affect soundness.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nnverify.bounds.interval import interval_bounds
from nnverify.bounds.relax import relu_slopes
from nnverify.model.layers import Dense, ReLU
from nnverify.spec.volume import midpoint


def split_widest(layers, lower, upper, scale, rows, bounds):
    return np.argmax(np.where(_room(lower, upper), (upper - lower) / scale, -1.0), axis=1)


def _room(lower, upper):
    """(n, d): the sides that can be halved (a float strictly between their ends)."""
    mid = midpoint(lower, upper)
    return (mid > lower) & (mid < upper)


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
    return _pick(_gradient_smear(layers, lower, upper, rows, _seen(layers, lower, upper, bounds)), lower, upper, scale)


def split_coef(layers, lower, upper, scale, rows, bounds):
    if bounds is None or bounds.coef is None:
        return split_smear(layers, lower, upper, scale, rows, bounds)
    smear = np.abs(bounds.coef[np.arange(lower.shape[0]), :, rows]) * (upper - lower)
    return _pick(smear, lower, upper, scale)


def _pick(smear, lower, upper, scale):
    n = lower.shape[0]
    smear = np.where(_room(lower, upper), smear, -1.0)  # a side that cannot be halved is never picked
    dims = np.argmax(smear, axis=1)
    flat = smear[np.arange(n), dims] <= 0
    if np.any(flat):
        dims[flat] = split_widest(None, lower[flat], upper[flat], scale, None, None)
    return dims


def _seen(layers, lower, upper, bounds):
    """The bounds entering each layer: the bound method's (``bounds.pre``), or else interval ones."""
    return (bounds if bounds is not None and bounds.pre is not None
            else interval_bounds(layers, lower, upper, keep=True)).pre


def _gradient_smear(layers, lower, upper, rows, seen):
    g_lo = g_hi = layers[-1].W[rows]  # (n, k): the exact gradient of the chosen margin row
    for layer, (lo, hi) in zip(reversed(layers[:-1]), reversed(seen[:-1])):
        g_lo, g_hi = layer.backward_interval(g_lo, g_hi, lo, hi)
    return np.maximum(np.abs(g_lo), np.abs(g_hi)) * (upper - lower)


def split_relax(layers, lower, upper, scale, rows, bounds, chunk: int = 1 << 22):
    if not isinstance(layers[-1], Dense) or any(type(layer) not in (Dense, ReLU) for layer in layers):
        return split_smear(layers, lower, upper, scale, rows, bounds)
    seen = _seen(layers, lower, upper, bounds)
    n, d = lower.shape
    widest = max([d] + [layer.out_size for layer in layers if isinstance(layer, Dense)])
    step = max(1, chunk // (d * widest))  # boxes per pass: (step, d, units) float32 Jacobians
    charge = np.concatenate([_relax_charge(layers, [tuple(b[s:s + step] for b in bk) for bk in seen], rows[s:s + step], d)
                             for s in range(0, n, step)]) if n else np.zeros((0, d))
    return _pick(_share(charge * (upper - lower)) + _share(_gradient_smear(layers, lower, upper, rows, seen)),
                 lower, upper, scale)


def _share(score):
    """Each row of ``score`` (n, d) >= 0 relative to its largest entry (a row of zeros stays zeros)."""
    top = score.max(axis=1, keepdims=True)
    return np.where(top > 0, score / np.where(top > 0, top, 1.0), 0.0)


def _relax_charge(layers, seen, rows, d):
    """(n, d): per box and input, the relaxation error the row charges to a unit of the input's width
    (float32, steering only)."""
    n = rows.shape[0]
    jac, lines = {}, {}  # per ReLU layer: the Jacobian of its inputs, (d, units) while the same for all boxes
    J = np.eye(d, dtype=np.float32)  # the Jacobian so far
    with np.errstate(divide="ignore", invalid="ignore", over="ignore", under="ignore"):
        for k, layer in enumerate(layers[:-1]):
            if type(layer) is Dense:
                J = J @ layer.W.T.astype(np.float32)
                continue
            lo, hi = (b.astype(np.float32) for b in seen[k])
            mid, low, up_slope = relu_slopes(lo, hi, layer.units)
            span = np.where(mid, hi - lo, 1.0)
            jac[k], lines[k] = J, (mid, low, up_slope, np.where(mid, -lo * hi / span / span, 0.0))
            J = J * up_slope[:, None, :].astype(np.float32)  # (n, d, units) from here on
        lam = layers[-1].W[rows].astype(np.float32)
        charge = np.zeros((n, d), dtype=np.float32)
        for k in range(len(layers) - 2, -1, -1):
            if type(layers[k]) is Dense:
                lam = lam @ layers[k].W.astype(np.float32)
                continue
            mid, low, up_slope, per_range = lines[k]  # per_range: the triangle's height over u - l
            cost = np.nan_to_num(np.abs(lam) * per_range, nan=0.0, posinf=0.0).astype(np.float32)
            a = np.abs(jac[k])
            charge += cost @ a.T if a.ndim == 2 else np.einsum("ndm,nm->nd", a, cost)
            lam = lam * np.where(lam > 0, np.where(mid, low, up_slope), up_slope).astype(np.float32)
    return np.nan_to_num(charge, nan=0.0, posinf=0.0)


SPLITS = {
    "relax": split_relax,
    "widest": split_widest,
    "smear": split_smear,
    "coef": split_coef,
}


@dataclass(frozen=True, eq=False)
class Halves:
    """The children of the boxes that were cut: the lower halves of the cut boxes in order, then their
    upper halves, so child ``j`` and child ``j + k`` (``k`` boxes cut) share a parent."""

    lower: np.ndarray  #: (2k, d)
    upper: np.ndarray  #: (2k, d)
    depth: np.ndarray  #: (2k,) the parents' depth plus one
    leaf: np.ndarray  #: (n,) True for a box that was not cut; ``~leaf`` picks the k parents


def bisect(lower, upper, depth, dims, max_depth: int) -> Halves:
    """Cut each box ``[lower[i], upper[i]]`` (n, d), at depth ``depth[i]``, along side ``dims[i]``."""
    rows = np.arange(lower.shape[0])
    mid = midpoint(lower[rows, dims], upper[rows, dims])
    cut = (depth < max_depth) & (mid > lower[rows, dims]) & (mid < upper[rows, dims])
    d, m = dims[cut], mid[cut]
    left_hi, right_lo = upper[cut].copy(), lower[cut].copy()
    left_hi[np.arange(d.size), d] = m
    right_lo[np.arange(d.size), d] = m
    deeper = depth[cut] + 1
    return Halves(np.concatenate([lower[cut], right_lo]), np.concatenate([left_hi, upper[cut]]),
                  np.concatenate([deeper, deeper]), ~cut)
