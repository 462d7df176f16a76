"""Interval bound propagation (Moore arithmetic), one pure function per layer kind.

A box ``[l, u]`` is carried layer by layer. An affine layer works in centre/radius form::

    c = (l + u) / 2,  r = (u - l) / 2,   W x + b  in  [W c + b - |W| r,  W c + b + |W| r]

which is the exact range of an affine map over a box. Monotone activations (ReLU, LeakyReLU with
alpha >= 0, Tanh, Sigmoid) map the end points: ``[f(l), f(u)]``, also exact.

Soundness under rounding: each rule's docstring gives its argument. In short, the affine step is
widened by a rigorous a-priori error term (see :mod:`nnverify.fparith` and :func:`dense_slack`), the
piecewise-linear activations are exact or rounded outward by one ulp, and Tanh and Sigmoid are widened
by 16 ulps relative. Softmax (not element-wise) bounds each probability by the corners of the box.
Units outside an activation's ``units`` mask pass through: the identity, exact.

:data:`IBP` maps each layer kind to its rule, ``(layer, lower, upper) -> (lower, upper)`` on batches
(arrays of shape (n, size)); the ``linear`` method uses the same rules for its concrete bounds.
"""

import numpy as np

from nnverify.bounds.base import Bounds, propagate
from nnverify.fparith import ETA, SLACK, U, down, gamma, up, valid, widen
from nnverify.model.layers import Dense, LeakyReLU, ReLU, Sigmoid, Softmax, Tanh, sigmoid


def dense_slack(layer: Dense):
    """Per-unit ``(p, q)``: the rounding slack of one interval step is ``max|x| * p + q``.

    With ``R = rowsum|W| * max|x| + |b|``, the rounding of ``c``, ``r``, the two products, ``yr + s``
    and ``yc -+ t`` together stay below ``(2 gamma(k+1) + 10u) R`` plus the layer's own error terms and
    ``(2k + 4)`` underflows, plus ``ETA * max|x|`` where ``g * rowsum`` itself underflows and ``ETA *
    rowsum`` for halving subnormal ends; ``SLACK`` covers the rounding of computing the slack itself.
    """
    g = 2 * gamma(layer.in_size + 1) + 10 * U
    # + ETA: g * row_sums underflows when the weights are subnormal, while the products it stands for
    # (weights times inputs up to 1e300) are normal numbers with rounding errors of their own
    p = (g * layer.row_sums + layer.w_err) * SLACK + ETA
    # ETA * row_sums: the halving of the centre and radius may lose ETA / 2 per input (subnormal ends)
    q = (g * np.abs(layer.b) + layer.b_err) * SLACK + (2 * layer.in_size + 4) * ETA + ETA * layer.row_sums
    return p, q


def _ibp_dense(layer: Dense, lower, upper):
    """``W c + b -+ |W| r``, widened by :func:`dense_slack`: ``(2 gamma(k+1) + 10u)·(rowsum|W|·max|x| +
    |b|)`` covers every rounding of the step (centre, radius, both products, the final sums), and the
    layer's own error terms cover fused weights. An overflow gives the infinite bound."""
    big = np.maximum(-lower, upper).max(axis=1, keepdims=True)  # max|x| over the box, exactly
    if layer.half_W is not None:  # (l + u) W/2 = c W and (u - l) |W|/2 = r |W|, halving exact
        yc = (lower + upper) @ layer.half_W.T
        t = (upper - lower) @ layer.half_abs_W.T
    else:
        yc = (0.5 * (lower + upper)) @ layer.W.T
        t = (0.5 * (upper - lower)) @ layer.abs_W.T
    yc += layer.b
    p, q = dense_slack(layer)
    t += big * p + q
    hi = yc + t
    yc -= t
    return valid(yc, hi)


def _ibp_relu(layer: ReLU, lower, upper):
    """``[max(l, 0), max(u, 0)]`` (the identity on passed units): exact, no rounding."""
    return layer.passing(np.maximum(lower, 0.0), lower), layer.passing(np.maximum(upper, 0.0), upper)


def _ibp_leaky_relu(layer: LeakyReLU, lower, upper):
    """``[f(l), f(u)]`` (monotone for ``alpha >= 0``): the one rounded product ``alpha * x`` is stepped
    one ulp outward, below the exact value at ``l`` and above it at ``u``. Passed units: the identity."""
    a = layer.alpha
    lo = np.where(lower >= 0, lower, down(a * lower))
    hi = np.where(upper >= 0, upper, up(a * upper))
    return valid(layer.passing(lo, lower), layer.passing(hi, upper))


def _ibp_tanh(layer: Tanh, lower, upper):
    """``[tanh(l), tanh(u)]`` widened by 16 ulps relative (well above the few-ulp error of the math
    library's ``tanh``) plus the smallest normal, and clipped to ``[-1, 1]``. Passed units: the identity."""
    lo, hi = widen(np.tanh(lower), np.tanh(upper), 16 * U)
    return layer.passing(np.maximum(lo, -1.0), lower), layer.passing(np.minimum(hi, 1.0), upper)


def _ibp_sigmoid(layer: Sigmoid, lower, upper):
    """``[s(l), s(u)]`` widened by 16 ulps relative (above the few-ulp error of ``exp``, the sum and
    the division) plus the smallest normal, and clipped to ``[0, 1]``. Passed units: the identity."""
    lo, hi = widen(sigmoid(lower), sigmoid(upper), 16 * U)
    return layer.passing(np.maximum(lo, 0.0), lower), layer.passing(np.minimum(hi, 1.0), upper)


SOFTMAX_CHUNK = 1 << 22  # (boxes x units x units) values of the softmax rule at a time


def _ibp_softmax(layer: Softmax, lower, upper):
    """The softmax of ``m`` units: ``p_i = 1 / (1 + S_i)`` with ``S_i = sum_{j != i} exp(z_j - z_i)``,
    which over the box lies in ``[sum exp(l_j - u_i), sum exp(u_j - l_i)]``; so ``p_i`` in ``[1 / (1 +
    S_hi), 1 / (1 + S_lo)]`` and ``log p_i = -log(1 + S_i)`` in ``[-log1p(S_hi), -log1p(S_lo)]``, exact
    at the corners. Passed units: the identity.

    Rounding: each difference is stepped outward (one rounded subtraction), each ``exp`` widened by 16
    ulps relative plus the smallest normal (the math library's ``exp`` is accurate to a few ulps), the
    sums of ``m - 1`` non-negative terms scaled by ``1 -+ 3 gamma(m)`` (their error is at most
    ``gamma(m - 2)`` of the sum) and stepped outward, then ``1 + S``, the quotient and ``log1p`` (widened
    by 16 ulps plus the smallest normal) each rounded outward. An overflow gives ``S_hi = inf``: the
    lower bound 0 (or ``-inf``), which holds."""
    lo_in, hi_in = (a if layer.units is None else a[:, layer.units] for a in (lower, upper))
    n, m = lo_in.shape
    g = 3 * gamma(max(m, 2))
    off = ~np.eye(m, dtype=bool)
    out_lo, out_hi = np.empty((n, m)), np.empty((n, m))
    step = max(1, SOFTMAX_CHUNK // max(m * m, 1))
    with np.errstate(over="ignore", invalid="ignore"):
        for s in range(0, n, step):
            lo, hi = lo_in[s:s + step], hi_in[s:s + step]
            d_hi = up(hi[:, None, :] - lo[:, :, None])  # [., i, j] >= u_j - l_i
            d_lo = down(lo[:, None, :] - hi[:, :, None])  # <= l_j - u_i
            e_lo, e_hi = widen(np.exp(d_lo), np.exp(d_hi), 16 * U)
            s_hi = up(np.where(off, e_hi, 0.0).sum(axis=2) * (1 + g))
            s_lo = np.fmax(down(np.where(off, np.fmax(e_lo, 0.0), 0.0).sum(axis=2) * (1 - g)), 0.0)  # NaN: 0
            s_hi = np.where(np.isnan(s_hi), np.inf, s_hi)
            if layer.log:
                a_lo, a_hi = widen(np.log1p(s_lo), np.log1p(s_hi), 16 * U)
                out_lo[s:s + step], out_hi[s:s + step] = -a_hi, np.minimum(-np.maximum(a_lo, 0.0), 0.0)
            else:
                out_lo[s:s + step] = np.maximum(down(1.0 / up(1.0 + s_hi)), 0.0)
                out_hi[s:s + step] = np.minimum(up(1.0 / down(1.0 + s_lo)), 1.0)
    if layer.units is None:
        return out_lo, out_hi
    lo, hi = lower.copy(), upper.copy()
    lo[:, layer.units], hi[:, layer.units] = out_lo, out_hi
    return lo, hi


IBP = {
    Dense: _ibp_dense,
    ReLU: _ibp_relu,
    LeakyReLU: _ibp_leaky_relu,
    Tanh: _ibp_tanh,
    Sigmoid: _ibp_sigmoid,
    Softmax: _ibp_softmax,
}


class _Box:
    """The interval method's state: the bounds of the current units."""

    __slots__ = ("lo", "hi")

    def __init__(self, lo, hi):
        self.lo, self.hi = lo, hi


def _apply(rule, layer, box: _Box) -> _Box:
    box.lo, box.hi = rule(layer, box.lo, box.hi)
    return box


def interval_bounds(layers, lower, upper, keep: bool = False, upper_needed: bool = True, prior=None):
    """Propagate a batch of boxes through ``layers``.

    Returns the :class:`~nnverify.bounds.base.Bounds` of the output; with ``keep=True`` its ``pre``
    lists the bounds entering each layer (the pre-activation bounds the split heuristics look at).
    ``prior`` (one entry per layer, None or known bounds entering it, see :mod:`nnverify.bounds.prior`) is
    intersected with the bounds entering each layer.
    """
    box, pre = propagate(layers, IBP, _Box(lower, upper), _apply, keep, prior)
    return Bounds(box.lo, box.hi, pre)
