"""Linear relaxations of the activations, shared by the ``linear`` and ``crown`` bound methods.

* ReLU with bounds ``[l, u]``: stable units are exact (slope 1 or 0); an unstable unit gets the upper
  line ``s (z - l)`` with ``s = u / (u - l)`` rounded up (still above the ReLU on ``[l, u]``) and the
  lower line ``z`` when ``u > -l``, else ``0`` (the adaptive choice of CROWN/DeepPoly).
* LeakyReLU(alpha), ``alpha <= 1`` (convex): on an active unit ``z``, on an inactive one ``alpha z``
  (both lines); an unstable one gets the lower line ``z`` when ``u > -l``, else ``alpha z`` (both lie
  below ``max(z, alpha z)`` everywhere), and the upper line through ``(l, alpha l)`` with the chord's
  slope ``(u - alpha l) / (u - l)`` rounded up (at most 1; a steeper line through that point stays
  above on ``[l, u]``), its intercept rounded up.
* Tanh and Sigmoid: two parallel lines of slope ``lam = min(f'(l), f'(u))`` through ``(l, f(l))``
  (below) and ``(u, f(u))`` (above). They are valid because ``f'`` is unimodal with its peak at 0, so
  on any interval it is smallest at an end: ``f(z) - f(l) >= lam (z - l)`` and ``f(u) - f(z) >= lam
  (u - z)``. ``f`` is widened by 16 ulps as in interval propagation, ``lam`` is lowered by ``128 u``
  (more than the few-ulp error of computing ``f'``), and the intercepts are rounded outward.

A unit outside a layer's ``units`` mask passes through: every function here gives it the identity's
lines (slope 1, intercept 0), which are exact.
"""

from __future__ import annotations

import numpy as np

from nnverify.fparith import ETA, U, down, up, widen
from nnverify.model.layers import Sigmoid, Tanh, sigmoid, sigmoid_derivative, tanh_derivative


def relu_slopes(lo, hi, units=None):
    """Per unit: ``(mid, low_slope, up_slope)``; ``mid`` marks the unstable units, ``low_slope`` is 0
    or 1, ``up_slope`` is 1 (active), 0 (inactive) or ``u / (u - l)`` rounded up (unstable). A unit
    outside the layer's ``units`` mask passes through: it gets what an active unit gets (the identity)."""
    on, off = lo >= 0, hi <= 0
    if units is not None:
        on, off = on | ~units, off & units
    mid = ~(on | off)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        # >= u / (u - l) (the rounding of the difference and the division, an underflowing quotient
        # included), and at most 1: any slope in [u / (u - l), 1] gives a valid upper line; where
        # u - l overflows, 1
        span = hi - lo
        s = np.minimum(np.where(mid, hi / span, 0.0) * (1 + 8 * U) + 2 * ETA, 1.0)
        s = np.where(np.isfinite(span) & np.isfinite(s), s, 1.0)
    up_slope = np.where(on, 1.0, np.where(mid, s, 0.0))
    low_slope = np.where(on | (mid & (hi > -lo)), 1.0, 0.0)
    return mid, low_slope, up_slope


def leaky_lines(layer, lo, hi):
    """(lower slope, lower intercept, upper slope, upper intercept) per unit of a LeakyReLU with
    ``alpha <= 1`` on ``[lo, hi]`` (see the module docstring); every line is valid for the real
    function, its rounding charged as stated there."""
    a = layer.alpha
    on, off = lo >= 0, hi <= 0
    if layer.units is not None:  # a passed unit gets an active one's lines, the identity
        on, off = on | ~layer.units, off & layer.units
    mid = ~(on | off)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        num = up(hi - down(a * lo))  # >= u - alpha l
        den = down(hi - lo)  # <= u - l, > 0 on the unstable units
        chord = np.where(mid, up(num / np.where(mid, den, 1.0)), 1.0)
        chord = np.where(np.isfinite(chord) & (den > 0), np.minimum(chord, 1.0), 1.0)
        up_icpt = np.where(mid, up(up(a * lo) - down(chord * lo)), 0.0)  # >= alpha l - s l
        up_icpt = np.where(np.isfinite(up_icpt), up_icpt, np.inf)
    low_slope = np.where(on | (mid & (hi > -lo)), 1.0, a)
    up_slope = np.where(on, 1.0, np.where(off, a, chord))
    zero = np.zeros_like(lo)
    return low_slope, zero, up_slope, np.where(mid, up_icpt, 0.0)


# the smooth activations: their float function and derivative, each a few ulps from the exact value
SMOOTH = {Tanh: (np.tanh, tanh_derivative), Sigmoid: (sigmoid, sigmoid_derivative)}


def smooth_lines(layer, lo, hi):
    """(slope, lower intercept, slope, upper intercept) per unit of a Tanh or Sigmoid on ``[lo, hi]``."""
    f, deriv = SMOOTH[type(layer)]
    f_lo, f_hi = widen(f(lo), f(hi), 16 * U)
    lam = np.maximum(np.minimum(deriv(lo), deriv(hi)) - 128 * U, 0.0)  # <= the true minimum slope
    low_icpt = down(f_lo - up(lam * lo))  # f(z) >= f(l) + lam (z - l) >= lam z + low_icpt
    up_icpt = up(f_hi - down(lam * hi))  # f(z) <= f(u) - lam (u - z) <= lam z + up_icpt
    if layer.units is not None:  # a passed unit: the identity, lines of slope 1 and intercept 0 (exact)
        lam, low_icpt, up_icpt = layer.passing(lam, 1.0), layer.passing(low_icpt, 0.0), layer.passing(up_icpt, 0.0)
    return lam, low_icpt, lam, up_icpt
