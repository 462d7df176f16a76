"""Floating-point error bounds used to keep every computed interval sound.

numpy gives us round-to-nearest float64 arithmetic and no control of the rounding mode, so soundness
comes from *a-priori error bounds* plus *outward nudges*:

* a dot product of length ``k`` computed in float64 (in any summation order, with or without FMA, as
  BLAS does it) satisfies ``|fl(w·x) - w·x| <= gamma(k) * |w|·|x|`` with
  ``gamma(k) = k*u / (1 - k*u)`` and ``u = 2**-53`` (Higham, *Accuracy and Stability of Numerical
  Algorithms*, §3.1), plus ``k * ETA`` when products underflow (``ETA = 2**-1074``);
* a single rounded operation is off by at most half an ulp, so ``down(x) = nextafter(x, -inf)`` of a
  rounded result lies below the exact one and ``up(x)`` above it.

Every bound function adds such a term before it nudges its result outward.
"""

import numpy as np

U = 2.0**-53
ETA = 2.0**-1074
TINY = 2.0**-1022
# Covers the few rounded operations spent on computing an error term itself (all terms are >= 0,
# so each of them is off by a relative u at most).
SLACK = 1.0 + 1e-9


def gamma(k: int) -> float:
    """Higham's gamma_k = k u / (1 - k u): the relative error bound of a length-k dot product."""
    ku = k * U
    if ku >= 0.5:
        raise ValueError(f"dot products of length {k} are too long for this error bound")
    return ku / (1.0 - ku)


def down(x):
    """The next float below ``x``: below the exact value of one rounded-to-nearest operation."""
    return np.nextafter(x, -np.inf)


def up(x):
    """The next float above ``x``: above the exact value of one rounded-to-nearest operation."""
    return np.nextafter(x, np.inf)


def valid(lower, upper):
    """``(lower, upper)`` with every end that cannot be a bound of a real value made infinite: a lower
    end that is NaN or ``+inf``, an upper end that is NaN or ``-inf``. Such ends come from overflow
    (a sum whose terms overflow, ``inf - inf``, or a fused multiply-add that turns ``inf + (-huge)``
    into ``inf`` while the exact sum is negative), and they say nothing about the sign of the value."""
    with np.errstate(invalid="ignore", over="ignore"):
        if np.isfinite(np.sum(lower)) and np.isfinite(np.sum(upper)):  # the common case: all finite
            return lower, upper
        lower = np.where(np.isnan(lower) | (lower == np.inf), -np.inf, lower)
        upper = np.where(np.isnan(upper) | (upper == -np.inf), np.inf, upper)
    return lower, upper


def widen(lower, upper, rel: float):
    """Widen ``[lower, upper]`` by a relative error ``rel`` of each end plus the smallest normal."""
    lower = down(lower - (np.abs(lower) * rel + TINY))
    upper = up(upper + (np.abs(upper) * rel + TINY))
    return lower, upper
