"""Backward linear bounds (CROWN / DeepPoly back-substitution), sound under rounding.

A linear lower bound of a row ``a · v_L`` of some layer's output is built backwards to the input::

    a · v_L  >=  Lam_k · v_k + c_k      for every x in the box,   v_k the output of layer k

starting from ``Lam = a``. An affine layer ``v_k = W v + b`` gives ``Lam W`` and ``c + Lam·b``. An
activation with input bounds ``[l, u]`` is replaced by a line below it where the coefficient is
positive and a line above it where it is negative (the relaxations of :mod:`nnverify.bounds.relax`: the ReLU
triangle with the adaptive lower line, LeakyReLU's likewise, parallel lines for Tanh and Sigmoid, the
constant lines of its output interval for Softmax; a unit outside the layer's ``units`` mask passes
through, the identity's lines). At the input, ``min
Lam_0·x`` over the box is ``Lam_0+ · lower + Lam_0- · upper``; the upper bound is the same construction
for ``-a``.

Which bounds are built this way:

* the **intermediate** bounds of every ReLU with two activations or more below it, for the units that
  the forward ``linear`` bounds leave unstable (a stable unit's relaxation is exact whatever its
  bounds). This is what makes the method tight: the forward bounds keep a unit's upper and lower
  functions apart and lose the cancellations between them where a later unit adds them with weights
  of both signs, the backward ones do not. With one activation below, there is nothing to cancel and
  both give the same bounds, so those are left alone. Layer by layer, each refined layer's
  relaxations serve the next one (DeepPoly's order);
* the **outputs** (the property margins, once they are folded into the last layer), both signs in one
  pass, or the lower bounds only (``upper_needed=False``).

Each step's rounding is bounded a priori (Higham's gamma on the sums of absolute values, the forward
bounds of ``v`` sizing the products' errors; each step's docstring gives its argument) and
subtracted, so every bound holds for the real-number semantics of the stored weights. Results are
intersected with the forward bounds, so the method is never looser than ``linear`` (nor than
``interval``, up to a few ulps of its rounding), except in the ``lazy`` variant that searches use
(:func:`crown_bounds`), which skips most of the forward linear pass on deep ReLU networks and may be
looser than ``linear``.

Cost: the forward pass, then per unstable unit and per layer below it a product of a ``(2, units)``
row pair with the layer's weights (gathered over all boxes of the batch, so the work is proportional
to the number of unstable units, not to the layer widths), and the outputs' pass.

:data:`CROWN` maps each layer kind to its rule: ``data(layer, v_in, v_out)``, what the backward step
needs from the bounds entering and leaving the layer (computed once per box), and ``step(layer, data,
lam, c, err)``, the backward step itself.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import numpy as np

from nnverify.bounds.base import Bounds, meet
from nnverify.bounds.interval import IBP
from nnverify.bounds.linear import linear_bounds
from nnverify.bounds.relax import leaky_lines, relu_slopes, smooth_lines
from nnverify.fparith import ETA, SLACK, U, down, gamma, up
from nnverify.model.layers import Dense, LeakyReLU, ReLU, Sigmoid, Softmax, Tanh


def _vmax(bounds):
    lo, hi = bounds
    return np.maximum(-lo, hi)  # = max(|lo|, |hi|) per unit, exactly


# ---- per layer, what the backward step needs from the layer's input bounds (arrays (n, units)) ----


def _dense_data(layer: Dense, v_in, v_out):
    """The rounding term per output unit, ``gamma (|W| vmax + |b|)`` plus the fused-weight errors, and
    per box ``sum vmax``: each entry of ``lam W`` may lose up to ``(m + 1) ETA`` to underflow, which
    costs up to that times ``|v_i|`` in the function's value."""
    vmax = _vmax(v_in)
    size = (vmax @ layer.abs_W.T) + np.abs(layer.b)  # (n, m): >= |W v| + |b| over the box
    own = layer.w_err * vmax.max(axis=1, keepdims=True) + layer.b_err
    # (+ ETA: gamma * size underflows where size is subnormal)
    return gamma(layer.out_size + 1) * size + own + ETA, vmax.sum(axis=1)


def _relu_data(layer: ReLU, z_in, v_out):
    """The slopes of the relaxation, the upper intercept (>= 0) and ``up_slope * max|z|``."""
    lo, _ = z_in
    mid, ls, us = relu_slopes(*z_in, layer.units)
    ui = np.where(mid, up(-us * lo), 0.0)  # the line us z + ui lies above us (z - l)
    zmax = _vmax(z_in)
    usz = layer.passing(us * zmax, 0.0)  # a passed unit's product by us = 1 is exact
    return ls, us, ui, usz, zmax.sum(axis=1), zmax, mid  # (the last two for optimised slopes)


def _smooth_data(layer, z_in, v_out):
    """The lines of :func:`nnverify.bounds.relax.smooth_lines`, ``max|z|`` and its sum per box."""
    zmax = _vmax(z_in)
    return (*smooth_lines(layer, *z_in), zmax, zmax.sum(axis=1))


def _leaky_data(layer, z_in, v_out):
    """LeakyReLU: with ``alpha <= 1``, the lines of :func:`nnverify.bounds.relax.leaky_lines`; with
    ``alpha > 1`` (concave) the constant lines of the output's interval (slope 0, intercepts its
    bounds), so nothing finer than the interval image. The back-step is the smooth activations'
    (general lines, their rounding charged there)."""
    if layer.alpha > 1:
        return _constant_data(layer, z_in, v_out)
    zmax = _vmax(z_in)
    return (*leaky_lines(layer, *z_in), zmax, zmax.sum(axis=1))


def _constant_data(layer, z_in, v_out):
    """The constant lines of the output's interval (slope 0, intercepts its bounds): nothing finer than
    the interval image (LeakyReLU with ``alpha > 1``, Softmax); on passed units the identity's lines
    (slope 1, intercept 0). The back-step is the smooth activations'."""
    zmax = _vmax(z_in)
    zero = np.zeros_like(v_out[0])
    slope, lo, hi = zero, v_out[0], v_out[1]
    if layer.units is not None:
        slope, lo, hi = layer.passing(zero, 1.0), layer.passing(lo, 0.0), layer.passing(hi, 0.0)
    return slope, lo, slope, hi, zmax, zmax.sum(axis=1)


# ---- the backward steps ----


def _back_dense(layer: Dense, data, lam, c, err):
    """``lam · (W v + b) + c`` = ``(lam W) · v + (c + lam · b)`` plus the rounding residual: ``|lam|``
    times the data's per-unit term (the products ``lam W`` and ``lam · b`` against ``|W| vmax + |b|``),
    ``gamma(m + 1) |c|`` for the sum, and the underflow of the entries of ``lam W``."""
    term, vsum = data
    n, r, m = lam.shape
    err = err + (np.einsum("nrm,nm->nr", np.abs(lam), term) + gamma(m + 1) * np.abs(c)
                 + (m + 2) * ETA * (1.0 + vsum[:, None])) * SLACK
    c = c + lam @ layer.b
    lam = (lam.reshape(n * r, m) @ layer.W).reshape(n, r, layer.in_size)
    return lam, c, err


def _back_relu(layer: ReLU, data, lam, c, err, alpha=None):
    """The ReLU relaxation without (n, r, m) temporaries for the lines: the lower slope is 0 or 1
    (exact products), the lower intercept 0 and the upper intercept >= 0.

    ``alpha`` (n, r, m), optional: each row's own lower slopes on the unstable units, numbers in
    ``[0, 1]`` (any of them gives a valid lower line ``alpha z``; :mod:`nnverify.bounds.alpha` chooses
    them). Their products are rounded: relative ``u`` of ``|lam alpha| max|z|`` more."""
    ls, us, ui, usz, zsum, zmax, mid = data
    neg = np.minimum(lam, 0.0)
    if alpha is None:
        new = (lam - neg) * ls[:, None, :] + neg * us[:, None, :]  # one of the two terms is 0: exact sum
        rounded = 0.0
    else:
        pos_a = (lam - neg) * np.where(mid[:, None, :], np.clip(alpha, 0.0, 1.0), ls[:, None, :])
        new = pos_a + neg * us[:, None, :]  # one of the two terms is 0: exact sum
        rounded = U * (1 + 2 * U) * np.einsum("nrm,nm->nr", pos_a, zmax)
    add = np.einsum("nrm,nm->nr", neg, ui)  # <= 0
    m = lam.shape[2]
    # rounding: neg * us (relative u, or ETA where it underflows, times |z| <= zmax), the sum neg · ui
    # and its addition to c
    err = err + (-U * (1 + 2 * U) * np.einsum("nrm,nm->nr", neg, usz) + rounded
                 + gamma(m + 1) * (np.abs(c) - add) + (m + 2) * ETA + ETA * zsum[:, None]) * SLACK
    return new, c + add, err


def _back_smooth(layer, data, lam, c, err):
    """Tanh and Sigmoid: replace ``v = f(z)`` by its lower line where ``lam >= 0`` and its upper line
    where ``lam < 0``."""
    ls, li, us, ui, zmax, zsum = data
    pos = lam >= 0
    slope = np.where(pos, ls[:, None, :], us[:, None, :])
    icpt = np.where(pos, li[:, None, :], ui[:, None, :])
    new = lam * slope
    add = np.einsum("nrm,nrm->nr", lam, icpt)
    m = lam.shape[2]
    # rounding: the products lam*slope (relative u each, or ETA where they underflow, times |z| <= zmax)
    # and the sum lam·icpt
    err = err + (U * np.einsum("nrm,nm->nr", np.abs(new), zmax) * (1 + 2 * U)
                 + gamma(m + 1) * (np.einsum("nrm,nrm->nr", np.abs(lam), np.abs(icpt)) + np.abs(c))
                 + (m + 2) * ETA + ETA * zsum[:, None]) * SLACK
    return new, c + add, err


class _Rule(NamedTuple):
    data: Callable  # (layer, v_in, v_out) -> the arrays (n, ...) the step needs
    step: Callable  # (layer, data, lam, c, err) -> (lam, c, err)


CROWN = {
    Dense: _Rule(_dense_data, _back_dense),
    ReLU: _Rule(_relu_data, _back_relu),
    LeakyReLU: _Rule(_leaky_data, _back_smooth),
    Tanh: _Rule(_smooth_data, _back_smooth),
    Sigmoid: _Rule(_smooth_data, _back_smooth),
    Softmax: _Rule(_constant_data, _back_smooth),
}


def _backward(layers, data, lam, lower, upper, slopes=None, c=None, err=None):
    """Sound lower bounds (n, r) of the rows ``lam`` (n, r, outputs) of ``layers``' output over the
    boxes, the input coefficients used and the affine constants: ``lam_out · x + const <= row(x)`` at
    every ``x`` of the box (``const`` is the backward constant with every rounding error charged, the
    concretisation's included). ``data[k]`` is the :data:`CROWN` rule's data of layer ``k``. ``c`` and
    ``err`` (n, r), optional: a constant and its rounding bound already added to the rows (0 if not
    given)."""
    n, r = lam.shape[:2]
    c = np.zeros((n, r)) if c is None else c
    err = np.zeros((n, r)) if err is None else err
    for k in range(len(layers) - 1, -1, -1):
        layer = layers[k]
        if slopes is not None and k in slopes:  # a ReLU with optimised lower slopes
            lam, c, err = _back_relu(layer, data[k], lam, c, err, slopes[k])
        else:
            lam, c, err = CROWN[type(layer)].step(layer, data[k], lam, c, err)
    d = lower.shape[1]
    val = np.einsum("nrd,nd->nr", np.maximum(lam, 0.0), lower) + np.einsum("nrd,nd->nr", np.minimum(lam, 0.0), upper)
    xmax = _vmax((lower, upper))
    err = err + (gamma(d + 2) * (np.einsum("nrd,nd->nr", np.abs(lam), xmax) + np.abs(c)) + (d + 2) * ETA) * SLACK
    raw = val + c
    out = down(down(raw) - err)
    const = down(c - err)  # one rounded difference, stepped below the exact one
    # an overflow says nothing about the sign (and down(inf) would be finite): no bound
    with np.errstate(over="ignore", invalid="ignore"):
        if not np.isfinite(np.sum(raw) + np.sum(err)):
            out = np.where(np.isfinite(raw) & np.isfinite(err), out, -np.inf)
            const = np.where(np.isfinite(c) & np.isfinite(err), const, -np.inf)
    return out, lam, const


def _refine(layers, data, k, z, lower, upper, chunk: int = 512):
    """Tighten the bounds ``z`` entering the ReLU or LeakyReLU ``layers[k]`` by backward bounds through
    ``layers[:k]``, for the units that ``z`` leaves unstable; the others keep their bounds."""
    lo, hi = z
    unstable = (lo < 0) & (hi > 0)
    if layers[k].units is not None:  # a passed unit is exact whatever its bounds
        unstable &= layers[k].units
    box, unit = np.nonzero(unstable)
    if box.size == 0:
        return z
    lo, hi = lo.copy(), hi.copy()
    dense = layers[k - 1]
    if not isinstance(dense, Dense):  # pragma: no cover - crown refines only after a Dense
        raise TypeError(f"crown refines the bounds after a Dense layer, not after {type(dense).__name__}")
    term, vsum = data[k - 1]
    m = dense.out_size
    for s in range(0, box.size, chunk):
        b, u = box[s:s + chunk], unit[s:s + chunk]
        # the rows +-e_u through the Dense layer below, done here: the step of _back_dense on a unit
        # row is exact (its products are by 0 and +-1), so it is that step's result, with its error
        # term (the sum of |lam| term is term[u] alone)
        start = np.stack([dense.W[u], -dense.W[u]], axis=1)
        c0 = np.stack([dense.b[u], -dense.b[u]], axis=1)
        e0 = ((term[b, u] + (m + 2) * ETA * (1.0 + vsum[b])) * SLACK)[:, None] * np.ones(2)
        sub = [tuple(a[b] for a in dk) for dk in data[:k - 1]]
        val, _, _ = _backward(layers[:k - 1], sub, start, lower[b], upper[b], c=c0, err=e0)
        lo[b, u] = np.fmax(lo[b, u], val[:, 0])
        hi[b, u] = np.fmin(hi[b, u], -val[:, 1])
    return lo, hi


def _refined(layers, k, activations) -> bool:
    """Whether crown refines the bounds entering ``layers[k]`` (``activations`` below it): a ReLU or
    LeakyReLU right after an affine layer, with two activations or more below it."""
    return type(layers[k]) in (ReLU, LeakyReLU) and activations >= 2 and layers[k - 1].is_affine


def _lazy_cut(layers) -> int | None:
    """The affine layer before the first refined activation, when every activation from there on is
    refined too and relaxed by lines finer than its interval image (not a LeakyReLU with ``alpha >
    1``, whose lines are the constant ones of that image); else None."""
    activations, first = 0, None
    for k, layer in enumerate(layers):
        if not layer.is_affine:
            if _refined(layers, k, activations) and not (type(layer) is LeakyReLU and layer.alpha > 1):
                first = k if first is None else first
            elif first is not None:
                return None
            activations += 1
    return None if first is None else first - 1


def _forward(layers, lower, upper, prior, upper_needed: bool, lazy: bool = False):
    """The forward bounds crown starts from, as ``(bounds, cut)``: ``linear``'s through ``layers[:cut]``;
    the bounds entering the layers past ``cut`` are left to :func:`crown_bounds` (None in ``pre``).

    * ``lazy``, when every activation from the first refined one on is refined (:func:`_lazy_cut`): ``cut`` is the affine
      layer before the first one. From there on each layer's bounds are the interval image of the
      bounds entering it, once those are refined (DeepPoly's order): the linear functions past that
      point only chose which units to refine and were intersected with the refined bounds. (The
      outputs are then no longer intersected with ``linear``'s, so they may come out looser than
      those; not than ``interval``'s, up to a few ulps of its rounding.)
    * Otherwise, where the outputs' backward pass computes both their bounds (``upper_needed``) and
      the chain ends in an activation and an affine layer, those two take the interval rule (``cut``
      is the activation): their linear functions would only bound the outputs, which the backward
      bounds replace (on the retraction and ACAS Xu frontiers the forward output bounds were never the
      tighter lower ones, and the tighter upper ones for 2 % of ACAS Xu's rows), and they were a
      quarter of a rate search on a two-layer policy.
    * Otherwise ``linear`` runs through every layer (``cut = len(layers)``)."""
    cut = _lazy_cut(layers) if lazy else None
    if cut is None:
        tail = upper_needed and len(layers) > 2 and layers[-1].is_affine and not layers[-2].is_affine
        cut = len(layers) - 2 if tail else len(layers)
    if cut >= len(layers):
        return linear_bounds(layers, lower, upper, keep=True, prior=prior), cut
    head = linear_bounds(layers[:cut], lower, upper, keep=True, prior=None if prior is None else prior[:cut])
    entering = meet((head.lower, head.upper), None if prior is None else prior[cut])  # layers[cut]
    return Bounds(*entering, tuple(head.pre) + (entering,) + (None,) * (len(layers) - cut - 1)), cut


def crown_search_bounds(layers, lower, upper, keep: bool = False, upper_needed: bool = True, prior=None):
    """:func:`crown_bounds` with ``lazy=True``: the variant a search uses."""
    return crown_bounds(layers, lower, upper, keep=keep, upper_needed=upper_needed, prior=prior, lazy=True)


def crown_bounds(layers, lower, upper, keep: bool = False, upper_needed: bool = True, prior=None,
                 optimise=None, lazy: bool = False):
    """Forward linear bounds, refined backwards for the unstable ReLU units and the outputs.

    With ``keep=True`` the :class:`~nnverify.bounds.base.Bounds` also hold ``pre`` (the bounds
    entering each layer) and ``coef`` (n, d, outputs): the input coefficients of the outputs' backward
    lower bounds. ``upper_needed=False``
    skips the backward pass for the outputs' upper bounds (they stay the forward ones: sound, looser),
    which saves work when only proofs of safety matter (``decide`` mode). ``prior`` (known bounds
    entering the layers, see :mod:`nnverify.bounds.prior`) goes to the forward pass, so the units it proves
    stable are not refined.

    ``optimise(layers, data, lam, lower, upper)``, optional, returns lower slopes for the ReLU layers
    of the outputs' backward pass (:func:`nnverify.bounds.alpha.optimise_slopes`); the refinement of
    the units before each ReLU keeps crown's own slopes.

    ``lazy=True`` stops the forward linear pass at the affine layer before the first refined ReLU when
    every activation past it is refined too (:func:`_forward`): cheaper, and the bounds are no longer
    intersected with ``linear``'s, so they may be looser than those (on 4-11 % of small random ReLU
    networks, the more the wider the box, up to 1.5x crown's widths; as :func:`_forward` says). The
    search uses it (:data:`nnverify.bounds.SEARCH`), where it pays: on ACAS Xu 1.13-1.16x the boxes
    per second for the same gap at the same boxes, decisions 10-20 % faster (docs/benchmarks.md).
    """
    fwd, cut = _forward(layers, lower, upper, prior, upper_needed, lazy)
    if not any(layer.is_affine for layer in layers):
        return fwd if keep else Bounds(fwd.lower, fwd.upper)
    pre = list(fwd.pre) + [(fwd.lower, fwd.upper) if cut >= len(layers) else None]  # pre[k]: entering layer k
    data = []
    activations = 0  # seen so far
    for k, layer in enumerate(layers):
        if _refined(layers, k, activations):
            pre[k] = _refine(layers, data, k, pre[k], lower, upper)
            if pre[k + 1] is not None:  # the activation of the refined bounds, kept inside the forward ones
                pre[k + 1] = meet(pre[k + 1], IBP[type(layer)](layer, *pre[k]))
        if pre[k + 1] is None:  # past the forward pass: the interval image of the (refined) bounds
            known = None if prior is None or k + 1 >= len(layers) else prior[k + 1]
            pre[k + 1] = meet(IBP[type(layer)](layer, *pre[k]), known)
        if not layer.is_affine:
            activations += 1
        data.append(CROWN[type(layer)].data(layer, pre[k], pre[k + 1]))
    lo, hi = pre[-1]
    m = lo.shape[1]
    start = np.vstack([np.eye(m), -np.eye(m)]) if upper_needed else np.eye(m)
    lam = np.broadcast_to(start, (lower.shape[0], start.shape[0], m)).copy()
    slopes = None if optimise is None else optimise(layers, data, lam, lower, upper)
    both, lam, const = _backward(layers, data, lam, lower, upper, slopes)
    lo = np.fmax(lo, both[:, :m])
    if upper_needed:
        hi = np.fmin(hi, -both[:, m:])
    if keep:
        # the upper rows bound -m from below: -m >= lam x + const, so m <= -lam x - const
        upper_affine = (-lam[:, m:, :], -const[:, m:]) if upper_needed else None
        return Bounds(lo, hi, tuple(pre[:-1]), np.transpose(lam[:, :m, :], (0, 2, 1)),
                      (lam[:, :m, :], const[:, :m]), upper_affine)
    return Bounds(lo, hi)
