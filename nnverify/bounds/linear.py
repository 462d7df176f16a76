"""Symbolic linear bounds, propagated forward (symbolic intervals with the ReLU triangle relaxation).

Every unit ``z`` carries two linear functions of the input ``x``, valid on the box::

    Ll·[x; 1] - el  <=  z(x)  <=  Lu·[x; 1] + eu

with coefficients ``Ll``, ``Lu`` of shape (n, d+1, units) (the last row is the constant term) and
``el``, ``eu`` >= 0 rigorous bounds of the rounding error made so far. An affine layer maps them
exactly (``W+ Ll + W- Lu`` for the lower one); a ReLU with pre-activation bounds ``[l, u]`` that
straddle 0 gets the upper line ``s (z - l)`` with ``s = u / (u - l)`` rounded up, and the lower line
``z`` when ``u > -l``, else ``0`` (the adaptive choice of CROWN/DeepPoly). Concrete bounds of each
layer are the minimum and maximum of these functions over the box, intersected with the interval
bounds. Tanh and Sigmoid get two parallel lines of slope ``min(f'(l), f'(u))``; LeakyReLU and
Softmax are bounded by their interval image (a constant function), the rule for any activation with
an interval rule. A unit outside an activation's ``units`` mask passes through with its functions and
error terms as they are.

Rounding: each step adds to ``el``/``eu`` an a-priori bound of its own rounding error (the same
``(2 gamma + 10u)`` form as the interval method, on the sums of absolute coefficients times
``max(max|x|, 1)``), so the bounds hold for the real-number semantics of the stored weights; each
rule's docstring gives its argument. :data:`LINEAR` maps each layer kind to its rule,
``(layer, state, box) -> state``.

The cost is about ``2 (d + 1)`` times that of interval propagation: meant for the small input
dimension of control policies (ACAS Xu has 5 inputs).
"""

from __future__ import annotations

import numpy as np

from nnverify.bounds.base import Bounds, propagate
from nnverify.bounds.interval import IBP
from nnverify.bounds.relax import relu_slopes, smooth_lines
from nnverify.fparith import ETA, SLACK, U, gamma, valid
from nnverify.model.layers import Dense, LeakyReLU, ReLU, Sigmoid, Softmax, Tanh


class _State:
    """Linear bounds of one layer's units for a batch of boxes.

    ``Al``/``Au`` (n, units) bound the sums of absolute coefficients of ``Ll``/``Lu`` (constant row
    included); they size the rounding-error terms without another pass over the coefficients.
    """

    def __init__(self, Ll, Lu, el, eu, lo, hi, Al, Au, inputs: bool = False):
        self.Ll, self.Lu, self.el, self.eu, self.lo, self.hi, self.Al, self.Au = Ll, Lu, el, eu, lo, hi, Al, Au
        self.inputs = inputs  #: the functions are the inputs themselves (``x_i``, no error): the start


def _concretize(F, A, c, r, xa, lower: bool):
    """Min (or max) of ``F·[x; 1]`` over the box ``c +- r``, rounded outward (``A`` >= sum |F|)."""
    coef = F[:, :-1, :]
    val = np.einsum("ndm,nd->nm", coef, c) + F[:, -1, :]
    rad = np.einsum("ndm,nd->nm", np.abs(coef), r)
    d = c.shape[1]
    # rounding of the box's c and r (2u), of both sums (gamma), and of the three final operations
    # (+ 2 ETA A: the halving of subnormal box ends, times the coefficients)
    err = (2 * gamma(d + 2) + 12 * U) * A * xa * SLACK + (2 * d + 4) * ETA + 2 * ETA * A
    return val - rad - err if lower else val + rad + err


def _lin_dense(layer: Dense, s: _State, box):
    """``W+ Ll + W- Lu = W Lc - |W| Ld`` with ``Lc, Ld = (Lu +- Ll) / 2``: two products, not four.

    Rounding: the new coefficients' (halves, products, sums, bias) as a bound on the function values
    over the box, ``(2 gamma(2k+2) + 10u) (|W| (Al + Au) + |b|) max(max|x|, 1)``, plus the layer's own
    error terms and the underflow of each entry; the old ``el``/``eu`` are carried through ``W+``/``W-``
    (grown by ``gamma``). The concrete bounds are intersected with the interval rule's."""
    if s.inputs:
        return _lin_dense_inputs(layer, s)
    c, r, xa = box
    n, d1, k = s.Ll.shape
    m = layer.out_size
    if layer.half_W is not None:  # (Lu + Ll) W/2 is (Lu + Ll)/2 W exactly: halving is exact here
        Lc = (s.Lu + s.Ll).reshape(-1, k) @ layer.half_W.T
        Ld = (s.Lu - s.Ll).reshape(-1, k) @ layer.half_abs_W.T
    else:
        Lc = (0.5 * (s.Lu + s.Ll)).reshape(-1, k) @ layer.W.T
        Ld = (0.5 * (s.Lu - s.Ll)).reshape(-1, k) @ layer.abs_W.T
    Lu = (Lc + Ld).reshape(n, d1, m)
    Ll = np.subtract(Lc, Ld, out=Lc).reshape(n, d1, m)
    Ll[:, -1, :] += layer.b
    Lu[:, -1, :] += layer.b
    # rounding of the new coefficients (halves, products, sums, bias), as a bound on the function
    # values over the box: at most g * (|W| (Al + Au) + |b|) * max(max|x|, 1)
    g = 2 * gamma(2 * k + 2) + 10 * U
    grow = 1 + gamma(2 * k + 2)
    spread = ((s.Al + s.Au) @ layer.abs_W.T + np.abs(layer.b)) * grow
    zmax = np.maximum(np.abs(s.lo), np.abs(s.hi)).max(axis=1, keepdims=True)
    own = layer.w_err * zmax + layer.b_err  # the layer's own (fusion) error terms
    # an entry of the new coefficients may lose (2k + 4) ETA to underflow, which costs that times
    # |x_i| <= xa on each of the d + 1 rows (the constant row included; xa >= 1)
    # (and the halving (Lu +- Ll) / 2 may lose ETA / 2 per entry, times |W|, where half_W is not used)
    extra = (g * spread * xa + own) * SLACK + ((2 * k + 4) + layer.row_sums) * ETA * d1 * xa
    Wp, Wn = np.maximum(layer.W, 0.0), np.minimum(layer.W, 0.0)
    el = (s.el @ Wp.T - s.eu @ Wn.T) * grow + extra
    eu = (s.eu @ Wp.T - s.el @ Wn.T) * grow + extra
    lo = _concretize(Ll, spread, c, r, xa, True) - el * SLACK  # SLACK (> 1 + 4u) covers this rounding
    hi = _concretize(Lu, spread, c, r, xa, False) + eu * SLACK
    lo, hi = valid(lo, hi)  # an overflow proves nothing: then the interval bounds below decide
    ibp_lo, ibp_hi = IBP[Dense](layer, s.lo, s.hi)
    return _State(Ll, Lu, el, eu, np.fmax(lo, ibp_lo), np.fmin(hi, ibp_hi), spread, spread)


def _lin_dense_inputs(layer: Dense, s: _State):
    """An affine layer on the inputs themselves: its functions are ``W x + b``, the stored numbers
    (every box the same array, not copied), with no rounding at all; the error terms are the layer's
    own (fused weights) and the concrete bounds its interval rule's, which bounds this very function
    (``W c + b -+ |W| r``, rounding charged). ``Al = Au`` bound ``sum_i |W_ji| + |b_j|`` (a rounded sum
    of d + 1 terms, grown by ``gamma(d + 2)``)."""
    n, d = s.lo.shape
    F = np.vstack([layer.W.T, layer.b[None, :]])  # (d + 1, m): the coefficients, then the constant
    L = np.broadcast_to(F, (n,) + F.shape)
    zmax = np.maximum(-s.lo, s.hi).max(axis=1, keepdims=True)  # max|x| over the box
    e = np.broadcast_to((layer.w_err * zmax + layer.b_err) * SLACK, (n, layer.out_size))
    A = np.broadcast_to((layer.row_sums + np.abs(layer.b)) * (1 + gamma(d + 2)), (n, layer.out_size))
    lo, hi = IBP[Dense](layer, s.lo, s.hi)
    return _State(L, L, e, e, lo, hi, A, A)


def _lin_relu(layer: ReLU, s: _State, box):
    """The relaxation of :func:`nnverify.bounds.relax.relu_slopes` (the triangle's upper line, the
    adaptive lower line 0 or ``z``). Rounding: the lower function is kept or zeroed (exact); the upper
    one is scaled and shifted, which costs ``3u`` of its absolute coefficient sum times
    ``max(max|x|, 1)``, plus underflow, on the unstable units."""
    c, r, xa = box
    lo, hi = s.lo, s.hi
    mid, low_slope, up_scale = relu_slopes(lo, hi, layer.units)
    on = lo >= 0 if layer.units is None else (lo >= 0) | ~layer.units  # kept as they are (passed units too)
    Lu = s.Lu * up_scale[:, None, :]
    shift = np.where(mid, up_scale * lo, 0.0)
    Lu[:, -1, :] -= shift
    keep_lower = low_slope > 0
    Ll = s.Ll * keep_lower[:, None, :]
    Au = (s.Au * up_scale + np.abs(shift)) * (1 + 4 * U)
    d1 = s.Lu.shape[1]
    round_err = np.where(mid, 3 * U * Au * xa * SLACK + 2 * ETA * d1 * xa, 0.0)  # ETA: underflow, per row
    eu = np.where(on, s.eu, up_scale * s.eu * (1 + 2 * U) + round_err)
    el = np.where(keep_lower, s.el, 0.0)
    out_lo, out_hi = IBP[ReLU](layer, lo, hi)
    return _State(Ll, Lu, el, eu, out_lo, out_hi, np.where(keep_lower, s.Al, 0.0), Au)


def _lin_smooth(layer, s: _State, box):
    """Tanh and Sigmoid: the parallel lines of :func:`nnverify.bounds.relax.smooth_lines` (slope
    ``lam = min f'`` on the unit's bounds, through ``(l, f(l))`` below and ``(u, f(u))`` above) applied to
    the unit's lower and upper linear functions; ``lam >= 0`` keeps each on its side. Rounding: the
    scaled coefficients and shifted constants cost ``3u`` of the absolute coefficient sums times
    ``max(max|x|, 1)``, plus underflow; the old ``el``/``eu`` are scaled by ``lam`` (grown by ``2u``)."""
    c, r, xa = box
    lam, a_lo, _, a_hi = smooth_lines(layer, s.lo, s.hi)
    Ll = s.Ll * lam[:, None, :]
    Lu = s.Lu * lam[:, None, :]
    Ll[:, -1, :] += a_lo
    Lu[:, -1, :] += a_hi
    Al = (s.Al * lam + np.abs(a_lo)) * (1 + 4 * U)
    Au = (s.Au * lam + np.abs(a_hi)) * (1 + 4 * U)
    # rounding of the scaled coefficients and of the shifted constants, as function values on the box
    tiny = 2 * ETA * s.Ll.shape[1] * xa  # underflow of each scaled coefficient, times |x_i| <= xa
    el = lam * s.el * (1 + 2 * U) + 3 * U * Al * xa * SLACK + tiny
    eu = lam * s.eu * (1 + 2 * U) + 3 * U * Au * xa * SLACK + tiny
    if layer.units is not None:  # passed units: slope 1 and intercept 0, exact; their terms as they were
        el, eu = layer.passing(el, s.el), layer.passing(eu, s.eu)
        Al, Au = layer.passing(Al, s.Al), layer.passing(Au, s.Au)
    lo, hi = IBP[type(layer)](layer, s.lo, s.hi)
    return _State(Ll, Lu, el, eu, lo, hi, Al, Au)


def _lin_constant(layer, s: _State, box):
    """Any activation with a sound interval rule (LeakyReLU, Softmax): its interval image (the
    :data:`~nnverify.bounds.interval.IBP` rule, rounded there) as a constant function; no error term.
    Passed units keep their functions and terms as they are (the identity)."""
    lo, hi = IBP[type(layer)](layer, s.lo, s.hi)
    n, d1, m = s.Ll.shape
    Ll = np.zeros((n, d1, m))
    Lu = np.zeros((n, d1, m))
    Ll[:, -1, :], Lu[:, -1, :] = lo, hi
    zeros = np.zeros((n, m))
    state = _State(Ll, Lu, zeros, zeros, lo, hi, np.abs(lo), np.abs(hi))
    if layer.units is not None:
        keep = ~layer.units
        for name in ("Ll", "Lu"):
            getattr(state, name)[:, :, keep] = getattr(s, name)[:, :, keep]
        for name in ("el", "eu", "Al", "Au"):
            setattr(state, name, layer.passing(getattr(state, name), getattr(s, name)))
    return state


LINEAR = {
    Dense: _lin_dense,
    ReLU: _lin_relu,
    LeakyReLU: _lin_constant,
    Tanh: _lin_smooth,
    Sigmoid: _lin_smooth,
    Softmax: _lin_constant,
}


def linear_bounds(layers, lower, upper, keep: bool = False, upper_needed: bool = True, prior=None):
    """Bounds of a batch of boxes through ``layers`` by forward symbolic linear bounds.

    With ``keep=True`` the :class:`~nnverify.bounds.base.Bounds` also hold ``pre`` (the bounds
    entering each layer) and ``coef`` (n, d, outputs): the input coefficients of the outputs' lower
    linear bounds. ``prior``
    (one entry per layer, None or known bounds entering it) is intersected with each layer's
    concrete bounds, which the relaxations of the following layers then use.
    """
    n, d = lower.shape
    c = 0.5 * (lower + upper)
    r = 0.5 * (upper - lower)
    xa = np.maximum(np.abs(c).max(axis=1, keepdims=True) + r.max(axis=1, keepdims=True), 1.0)
    eye = np.zeros((n, d + 1, d))
    eye[:, np.arange(d), np.arange(d)] = 1.0
    zeros = np.zeros((n, d))
    ones = np.ones((n, d))
    box = (c, r, xa)
    s, pre = propagate(layers, LINEAR, _State(eye, eye, zeros, zeros, lower, upper, ones, ones, inputs=True),
                       lambda rule, layer, state: rule(layer, state, box), keep, prior)
    if keep:
        return Bounds(s.lo, s.hi, pre, s.Ll[:, :-1, :])
    return Bounds(s.lo, s.hi)
