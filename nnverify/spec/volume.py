"""Volumes as shares of the domain, computed without overflow, underflow or lost rounding.

A violation rate is a ratio of volumes, and raw volumes do not fit a float: 300 inputs of width 0.02
multiply to 1e-510, 120 inputs of width 1000 to 1e360, 35 inputs of width 1e-9 to a subnormal that
has lost most of its digits. So the search never forms a box's volume. Its **share** is, relative to
the largest of the domain's (disjoint) boxes, over the inputs the domain does not fix::

    share(box) = prod_i (w_i / R_i),   w_i the box's side, R_i the largest box's side

multiplied with the exponents kept apart (``frexp``), so nothing underflows or overflows before the
end (a share is at most 1); a share below the smallest normal float counts as 0 (below 2^-1022 of the
largest box).
A side that overflows (``1e308 - (-1e308)``) is taken in halves, which are exact there.
:func:`volumes` (``Box.volume``) multiplies the sides themselves in the same way: only a volume that
is itself beyond the floats overflows or underflows.

Rounding: a ratio is three rounded operations (two differences, one quotient) and each product one
more, so a computed share is within a relative ``gamma(4 d + 4)`` of the exact one. Shares are summed
exactly (:class:`ExactSum`, Shewchuk's non-overlapping partials, as in ``math.fsum``), each batch's
sum rounded once. :meth:`Domain.rates` turns the sums into sound lower and upper violation rates.

The domain is the **union** of a property's boxes (:func:`union`). Boxes that overlap are cut into
disjoint pieces first (:func:`disjoint`), so no part of the domain is counted twice.
"""

from __future__ import annotations

import math

import numpy as np

from nnverify.errors import PropertyError
from nnverify.fparith import U, down, gamma, up

MAX_PIECES = 10_000  # disjoint pieces the union of a property's boxes may be cut into


def sides(lower, upper):
    """``upper - lower`` and a flag per entry: True where the side was taken in halves (it would
    overflow whole), so that ``2 * side`` is the real one."""
    with np.errstate(over="ignore", invalid="ignore"):
        w = upper - lower
    halved = ~np.isfinite(w)
    if halved.any():
        w = np.where(halved, 0.5 * upper - 0.5 * lower, w)
    return w, halved


def midpoint(lower, upper):
    """The centre of each box, inside it even where ``lower + upper`` would overflow."""
    with np.errstate(over="ignore", invalid="ignore"):
        c = 0.5 * (lower + upper)
    c = np.where(np.isfinite(c), c, 0.5 * lower + 0.5 * upper)
    return np.clip(c, lower, upper)


def uniform(lower, upper, t):
    """Points ``lower + t (upper - lower)`` for ``t`` in [0, 1), finite and inside each box."""
    w, halved = sides(lower, upper)
    x = lower + t * w
    x = np.where(halved, x + t * w, x)  # in halves: lower + 2 t w would overflow
    return np.clip(x, lower, upper)


def _product(factors, exponent) -> np.ndarray:
    """``prod_k factors[:, k] * 2**exponent`` for each row of ``factors`` (n, k) of non-negative floats,
    multiplied with the exponents kept apart (``frexp``): no step underflows or overflows, only the
    result can (to a subnormal or 0 below the smallest float, to inf above the largest). Each step is
    one rounding, as in a plain product."""
    mant, expo = np.frexp(factors)
    total_exp = expo.sum(axis=1) + exponent
    m = np.ones(factors.shape[0])
    for k in range(mant.shape[1]):  # each factor is in [0.5, 1): renormalise as we go
        m, e = np.frexp(m * mant[:, k])
        total_exp += e
    with np.errstate(under="ignore", over="ignore"):
        return np.ldexp(m, total_exp)


def volumes(lower, upper) -> np.ndarray:
    """The volume of each box ``[lower, upper]`` (n, d) over its non-degenerate sides (1.0 for a
    point), as one float per box: ``inf`` only when the volume itself is above the largest float, a
    subnormal or 0 only when it is below the smallest normal one (a plain product of 120 sides of
    1000 and 120 of 0.001 overflows on the way to inf; this one gives about 1)."""
    w, halved = sides(np.atleast_2d(lower), np.atleast_2d(upper))
    positive = w > 0
    return _product(np.where(positive, w, 1.0), (halved & positive).sum(axis=1))


def union(los, his, name: str = "property"):
    """The union of a property's boxes ``los``/``his`` (n, d) as disjoint boxes (:func:`disjoint`),
    over the inputs that some box does not fix. Every box must fix the same inputs: a PropertyError
    (named ``name``) lists those fixed in some boxes only."""
    w, _ = sides(los, his)
    dims = np.flatnonzero(np.any(w > 0, axis=0))
    if np.any(w[:, dims] == 0):
        fixed = sorted({int(i) for i in dims if np.any(w[:, i] == 0)})
        raise PropertyError(f"{name}: its input boxes fix different inputs ({fixed} are fixed in some boxes "
                            "only); give every box the same fixed inputs")
    return disjoint(los, his, dims, name)


class ExactSum:
    """An exact running sum of floats (the non-overlapping partials of Shewchuk's algorithm)."""

    def __init__(self):
        self.partials = []

    def add(self, x: float) -> None:
        x = float(x)
        kept = []
        for y in self.partials:
            if abs(x) < abs(y):
                x, y = y, x
            hi = x + y
            lo = y - (hi - x)
            if lo:
                kept.append(lo)
            x = hi
        kept.append(x)
        self.partials = kept

    def add_all(self, values) -> None:
        """Add an array's sum, rounded once (``math.fsum`` is correctly rounded)."""
        self.add(math.fsum(np.asarray(values, dtype=np.float64).ravel().tolist()))

    @property
    def value(self) -> float:
        return math.fsum(self.partials)


def _overlap(a_lo, a_hi, b_lo, b_hi, dims):
    """True when the boxes share volume over ``dims`` (and agree on every fixed input)."""
    fixed = np.ones(a_lo.size, dtype=bool)
    fixed[dims] = False
    if np.any(fixed & ((a_lo != b_lo) | (a_hi != b_hi))):
        return False
    return bool(np.all(np.minimum(a_hi[dims], b_hi[dims]) > np.maximum(a_lo[dims], b_lo[dims])))


def _minus(lo, hi, p_lo, p_hi, dims):
    """The box ``[lo, hi]`` less the box ``[p_lo, p_hi]``, as disjoint boxes (at most 2 per dim)."""
    if not _overlap(lo, hi, p_lo, p_hi, dims):
        return [(lo, hi)]
    out = []
    lo, hi = lo.copy(), hi.copy()
    for i in dims:
        if lo[i] < p_lo[i]:
            a, b = lo.copy(), hi.copy()
            b[i] = p_lo[i]
            out.append((a, b))
            lo[i] = p_lo[i]
        if hi[i] > p_hi[i]:
            a, b = lo.copy(), hi.copy()
            a[i] = p_hi[i]
            out.append((a, b))
            hi[i] = p_hi[i]
    return out  # what is left of [lo, hi] lies inside the other box


def disjoint(los, his, dims, name="property"):
    """The union of the boxes ``los``/``his`` (n, d) as boxes that overlap in no volume over ``dims``.
    Boxes that touch only on a face are kept as they are (a face has no volume)."""
    pieces = []
    for lo, hi in zip(los, his):
        parts = [(lo.copy(), hi.copy())]
        for p_lo, p_hi in pieces:
            parts = [q for a, b in parts for q in _minus(a, b, p_lo, p_hi, dims)]
            if not parts:
                break
        pieces.extend(parts)
        if len(pieces) > MAX_PIECES:
            raise PropertyError(f"{name}: its input boxes overlap so much that their union needs more than "
                                f"{MAX_PIECES} disjoint boxes; give boxes that do not overlap")
    return np.array([p[0] for p in pieces]), np.array([p[1] for p in pieces])


class Domain:
    """The non-degenerate inputs of a union of disjoint boxes and its largest box, for shares."""

    def __init__(self, los, his):
        self.dims = np.flatnonzero(np.any(his > los, axis=0))
        # the reference: the largest piece (shares of the others are at most 1, and nothing underflows
        # for a union of pieces far apart, which a bounding box would dwarf)
        w, halved = sides(los[:, self.dims], his[:, self.dims])
        with np.errstate(divide="ignore"):
            logs = (np.log2(w) + halved).sum(axis=1)
        big = int(np.argmax(logs))
        self.ref, self.ref_halved = w[big], halved[big]
        self.rel = gamma(4 * self.dims.size + 8)  # a share's relative error, the sums' included
        # rounded up: each piece's share within rel, its sum correctly rounded, the floored ones added
        total = math.fsum(self.shares(los, his).tolist())
        self.total = up(total * (1 + 4 * U) * (1 + self.rel) + los.shape[0] * 2.0**-1021)

    def shares(self, lower, upper) -> np.ndarray:
        """Each box's share of the largest box, within a relative ``self.rel`` below or above."""
        n = lower.shape[0]
        if self.dims.size == 0:
            return np.ones(n)
        w, halved = sides(lower[:, self.dims], upper[:, self.dims])
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(self.ref > 0, w / self.ref, 0.0)
        # a side or the reference taken in halves: a factor of 2 either way, exact in the exponent
        share = _product(ratio, halved.sum(axis=1) - self.ref_halved.sum())
        return np.where(share >= 2.0**-1022, share, 0.0)

    def rates(self, violated: float, safe: float, decided: bool = False):
        """Sound ``(lower, upper)`` violation rates from the summed shares proved violated and safe.
        ``decided``: every box of the domain is one or the other, so the rate is ``V / (V + S)``."""
        r = self.rel
        if decided and (violated == 0 or safe == 0):
            rate = 1.0 if safe == 0 else 0.0
            return rate, rate
        if decided:  # V (1 -+ r) / (V (1 -+ r) + S (1 +- r)), each end rounded outward
            lo_v, hi_v = down(violated * (1 - r)), up(violated * (1 + r))
            lower = down(lo_v / up(lo_v + up(safe * (1 + r))))
            upper = up(hi_v / down(hi_v + down(safe * (1 - r))))
        else:
            d = self.total
            lower = down(down(violated * (1 - r)) / d) if violated > 0 else 0.0
            upper = up(1.0 - down(down(safe * (1 - r)) / d)) if safe > 0 else 1.0
        lower, upper = min(max(float(lower), 0.0), 1.0), min(max(float(upper), 0.0), 1.0)
        return min(lower, upper), upper
