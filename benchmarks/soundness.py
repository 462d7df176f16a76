#!/usr/bin/env python
"""Soundness fuzz campaign: random networks, boxes and properties, every answer judged exactly.

nnverify promises that its bounds hold for the *real-number* semantics of the stored weights (float
weights read as exact rationals), that ``verified`` means no violating point, that a counterexample
violates exactly, and that the violation-rate bracket contains the true share of the domain (the
union of its boxes, by volume) where the property fails. This script checks those promises on
seeded random cases against an independent judge:

* Dense / ReLU / LeakyReLU values are dyadic rationals (floats are ``m 2^e``), computed exactly with
  Python integers (``N 2^e / q``); Tanh and Sigmoid are enclosed rigorously at 200 bits (1000 on
  ambiguity) with mpmath's directed-rounding ``mpf_exp`` (the primitive of mpmath's own interval
  arithmetic), exact dyadic Taylor bounds below 2^-60 and the limits beyond 2^15, so a verdict of the
  judge is never a rounding artefact: a point whose enclosure straddles a threshold is
  "inconclusive", never "unsound";
* for one-input ReLU networks the violation share is computed exactly (piecewise-linear analysis with
  ``fractions.Fraction``), and for planted violations it is known in closed form; elsewhere it is
  estimated from exact evaluations of uniform samples and a bracket counts as unsound only when a
  binomial test rejects it at the 5-sigma level (p < 5.7e-7);
* ONNX graphs are run through onnxruntime and through an exact evaluator of the ONNX semantics.

Categories (each case has an id ``<category>-<seed>-<index>`` that ``--case`` re-runs alone):

``mlp``       random MLPs (1-5 inputs, 1-4 hidden layers of width 1-16, ReLU/LeakyReLU/Tanh/Sigmoid),
              weights in several regimes (normal, extreme 1e-300..1e300, underflowing chains,
              subnormal, cancelling rows, ties), ordinary/tiny/degenerate/huge boxes;
``fused``     several consecutive Dense layers, fused by ``simplify`` (rounding terms carried);
``margin``    the property margins ``A y - b`` (``bounds.margin_layers``) with extreme coefficients;
``rate1d``    one-input ReLU/LeakyReLU networks, unions of (overlapping) intervals: exact share;
``planted``   a ReLU bump crossing the threshold on a known share (1e-6, 0.3, a single point ...) of
              boxes of 1-300 inputs (35 x 1e-9, 300 x +-0.01, 120 x +-500 among them);
``rate``      multi-box domains in several dimensions, Monte-Carlo share, kept boxes checked;
``overflow``  weights near 1e200 on inputs near 1e108: partial products beyond DBL_MAX that cancel;
``deceptive`` outputs whose float64 forward pass is wrong (a x + b - a x with a = 1e16 ...) and
              thresholds exactly at a tie, where only exact arithmetic can tell;
``complete``  ReLU networks with ``complete=True`` (the MILP exact check) at a small max_depth;
``onnx``      random ONNX graphs over the loader's operators at opsets 9/11/13/17.

Judgements: ``bounds`` of every method contain the exact outputs of sampled points (zero tolerance,
no NaN); ``verify`` keeps its invariants (0 <= lower <= upper <= 1, verified iff upper == 0, violated
iff a counterexample), a counterexample lies in the domain and violates exactly, ``verified`` has no
violating sample (nor the planted point), boxes the search kept as safe / violated are so at sampled
points, and the bracket contains the true share. Any exception that is not an ``NNVerifyError`` is a
crash; an ``NNVerifyError`` on a valid input is counted as refused.

    python benchmarks/soundness.py                 # 10,000 cases on every core
    python benchmarks/soundness.py --quick         # 600 cases, shorter budgets
    python benchmarks/soundness.py --case mlp-0-17 # one case, with its findings in full

Exit status 0 when no case is unsound and none crashed, else 1.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import tempfile
import time
import traceback
import warnings
from fractions import Fraction
from pathlib import Path

if hasattr(sys, "set_int_max_str_digits"):
    sys.set_int_max_str_digits(0)
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from mpmath.libmp import (  # noqa: E402
    fone,
    from_man_exp,
    from_rational,
    fzero,
    mpf_add,
    mpf_div,
    mpf_exp,
    mpf_neg,
    mpf_shift,
    mpf_sub,
    round_ceiling,
    round_floor,
)

import nnverify  # noqa: E402
from nnverify.errors import NNVerifyError  # noqa: E402
from nnverify.model.network import Dense, LeakyReLU, Network, ReLU, Sigmoid, Tanh, simplify  # noqa: E402
from nnverify.spec import All, Any, Argmax, Box, Greater, InRange, Linear, NotArgmax, Property  # noqa: E402

_TWO = from_man_exp(1, 1)

PREC = 200  # bits of the mpmath enclosures of tanh / sigmoid; 1000 on ambiguity
MIN_EXP = -20000  # enclosure ends below 2^MIN_EXP in magnitude are rounded outward to 0 / 2^MIN_EXP
ALPHA = 5.7e-7  # two-sided 5-sigma level of the binomial test of a Monte-Carlo share

# ---------------------------------------------------------------------------------------------------
# exact arithmetic: dyadic integers, optional ball radius, optional per-row denominator
# ---------------------------------------------------------------------------------------------------

_shl = np.frompyfunc(lambda a, s: int(a) << int(s), 2, 1)
_TWO53 = 9007199254740992.0


def dyadic(x):
    """A float64 array as ``(N, e)``: an object array of Python ints with ``x == N * 2**e`` exactly."""
    x = np.array(x, dtype=np.float64)
    shape = x.shape
    x = x.reshape(-1)
    if not np.all(np.isfinite(x)):
        raise ValueError("dyadic() of a non-finite value")
    m, ex = np.frexp(x)
    M = (m * _TWO53).astype(np.int64)  # exact: a float has at most 53 significant bits
    E = ex.astype(np.int64) - 53
    nz = M != 0
    if not nz.any():
        return np.zeros(shape, dtype=object), 0
    low = (M & -M)[nz].astype(np.float64)  # strip trailing zero bits (powers of two < 2^53: exact log2)
    tz = np.zeros(M.shape, dtype=np.int64)
    tz[nz] = np.log2(low).astype(np.int64)
    M = M >> tz
    E = E + tz
    e = int(E[nz].min())
    S = np.where(nz, E - e, 0)
    N = np.empty(M.shape, dtype=object)
    N[:] = list(_shl(M, S)) if M.size else []
    return N.reshape(shape), e


def f2q(x: float) -> Fraction:
    return Fraction(float(x))


def _shift(N, s: int):
    return N if s == 0 else N * (1 << s)


class Val:
    """A batch (n, k) of values ``(N +- R) 2^e / q``: exact when ``R`` is None; ``q`` (n, 1) > 0."""

    __slots__ = ("N", "e", "R", "q")

    def __init__(self, N, e, R=None, q=None):
        self.N, self.e, self.R, self.q = N, e, R, q

    def lo(self):
        return self.N if self.R is None else self.N - self.R

    def hi(self):
        return self.N if self.R is None else self.N + self.R

    def fractions(self, which="mid"):
        """Exact values as Fractions (mid, lo or hi) in a nested list (n rows)."""
        A = self.N if which == "mid" else (self.lo() if which == "lo" else self.hi())
        out = []
        for i in range(A.shape[0]):
            q = 1 if self.q is None else int(self.q[i, 0])
            row = []
            for a in A[i]:
                a = int(a)
                row.append(Fraction(a << self.e, q) if self.e >= 0 else Fraction(a, q << -self.e))
            out.append(row)
        return out


class ExactNet:
    """The exact (or rigorously enclosed) semantics of a list of layer specs.

    Specs: ``("dense", W, b)``, ``("relu",)``, ``("leaky", alpha)``, ``("tanh",)``, ``("sigmoid",)``;
    weights are float64 arrays read as exact rationals."""

    def __init__(self, specs):
        self.specs = []
        for s in specs:
            if s[0] == "dense":
                W = np.asarray(s[1], dtype=np.float64)
                b = np.asarray(s[2], dtype=np.float64).reshape(-1)
                NW, eW = dyadic(W)
                Nb, eb = dyadic(b)
                self.specs.append(("dense", NW, eW, np.abs(NW), Nb, eb))
            elif s[0] == "leaky":
                a = float(s[1])
                Na, ea = dyadic(np.array([a]))
                self.specs.append(("leaky", int(Na[0]), ea))
            else:
                self.specs.append((s[0],))
        self.smooth = any(s[0] in ("tanh", "sigmoid") for s in self.specs)
        self.n_in = next(s[1].shape[1] for s in self.specs if s[0] == "dense")

    @staticmethod
    def from_layers(layers):
        specs = []
        for layer in layers:
            if isinstance(layer, Dense):
                specs.append(("dense", layer.W, layer.b))
            elif isinstance(layer, ReLU):
                specs.append(("relu",))
            elif isinstance(layer, LeakyReLU):
                specs.append(("leaky", layer.alpha))
            elif isinstance(layer, Tanh):
                specs.append(("tanh",))
            elif isinstance(layer, Sigmoid):
                specs.append(("sigmoid",))
            else:
                raise TypeError(layer)
        return ExactNet(specs)

    def forward(self, X, prec=PREC, upto=None) -> Val:
        N, e = dyadic(np.atleast_2d(np.asarray(X, dtype=np.float64)))
        return self.run(Val(N, e), prec, upto)

    def forward_fractions(self, xs, upto=None) -> Val:
        """Exact pass of one-input points given as Fractions (any denominator: per-row q)."""
        N = np.array([[int(x.numerator)] for x in xs], dtype=object)
        q = np.array([[int(x.denominator)] for x in xs], dtype=object)
        return self.run(Val(N, 0, None, q), PREC, upto)

    def run(self, v: Val, prec=PREC, upto=None) -> Val:
        for s in self.specs[:upto]:
            v = apply_spec(s, v, prec)
        return v


def dense_val(v: Val, NW, eW, absW, Nb, eb) -> Val:
    ey = v.e + eW
    e = min(ey, eb)
    Y = _shift(v.N.dot(NW.T), ey - e) if NW.shape[1] else np.zeros((v.N.shape[0], NW.shape[0]), dtype=object)
    B = _shift(Nb, eb - e)
    if v.q is not None:
        Y = Y + B[None, :] * v.q
    else:
        Y = Y + B[None, :]
    R = None if v.R is None else _shift(v.R.dot(absW.T), ey - e)
    return Val(Y, e, R, v.q)


def _relu_ints(A):
    return np.where(A > 0, A, 0) if A.size else A


def _leaky_ints(A, a, ea):
    """``leaky(A 2^e)`` as ``(B, shift)``: ``B 2^(e + shift)``."""
    if not A.size:
        return A, 0
    neg = A < 0
    if ea < 0:
        return np.where(neg, A * a, A * (1 << -ea)), ea
    return np.where(neg, A * (a << ea), A), 0


def apply_spec(s, v: Val, prec) -> Val:
    kind = s[0]
    if kind == "dense":
        return dense_val(v, *s[1:])
    if kind == "relu":
        if v.R is None:
            return Val(_relu_ints(v.N), v.e, None, v.q)
        lo, hi = _relu_ints(v.lo()), _relu_ints(v.hi())
        return Val(lo + hi, v.e - 1, hi - lo, v.q)
    if kind == "leaky":
        a, ea = s[1], s[2]
        if v.R is None:
            B, sh = _leaky_ints(v.N, a, ea)
            return Val(B, v.e + sh, None, v.q)
        lo, sh = _leaky_ints(v.lo(), a, ea)
        hi, _ = _leaky_ints(v.hi(), a, ea)
        return Val(lo + hi, v.e + sh - 1, hi - lo, v.q)
    if kind in ("tanh", "sigmoid"):
        if v.q is not None:
            raise ValueError("smooth activations of rational points are not supported")
        return smooth_val(kind, v, prec)
    raise ValueError(kind)


_BIG = 15  # |x| >= 2^15: tanh / sigmoid are within 2^-40000 of their limits; enclosed analytically
_SMALL = -60  # |x| < 2^-60: Taylor enclosures in exact dyadic arithmetic
_ONE_MINUS = (0, (1 << -MIN_EXP) - 1, MIN_EXP, -MIN_EXP)  # 1 - 2^MIN_EXP
_HALF = (0, 1, -1, 1)


def _f_bounds(kind, x, prec=PREC):
    """mpf tuples (lower, upper) enclosing tanh(x) or sigmoid(x) for the exact mpf tuple ``x``.

    Directed rounding of mpmath's ``mpf_exp`` (the primitive mpmath's own interval arithmetic uses)
    for 2^-60 <= |x| < 2^15; exact dyadic Taylor bounds below (tanh x in [x - x^3/2, x], sigmoid x in
    [1/2 + x/4 - x^3/16, 1/2 + x/4] for 0 < x, mirrored for x < 0); the limits within 2^MIN_EXP above.
    """
    sign, man, exp, bc = x
    if man == 0:
        return ((fzero, fzero) if kind == "tanh" else (_HALF, _HALF))
    neg = bool(sign)
    mag = bc + exp  # |x| in [2^(mag-1), 2^mag)
    if neg and (kind == "tanh" or mag <= _SMALL):
        pos_lo, pos_hi = _f_bounds(kind, mpf_neg(x), prec)
        if kind == "tanh":  # tanh(-x) = -tanh(x)
            return mpf_neg(pos_hi), mpf_neg(pos_lo)
        return mpf_sub(fone, pos_hi, prec, round_floor), mpf_sub(fone, pos_lo, prec, round_ceiling)
    if mag > _BIG:
        return (_ONE_MINUS, fone) if not neg else (fzero, (0, 1, MIN_EXP, 1))
    if mag <= _SMALL:
        a, e = man, exp
        if kind == "tanh":
            lo = from_man_exp(a * (1 << (1 - 2 * e)) - a ** 3, 3 * e - 1)  # x - x^3 / 2
            return lo, x
        E = 3 * e - 4
        base = (1 << (-1 - E)) + a * (1 << (e - 2 - E))  # (1/2 + x/4) 2^-E
        return from_man_exp(base - a ** 3, E), from_man_exp(base, E)
    if kind == "tanh":  # 1 - 2 / (e^(2x) + 1), increasing in e^(2x)
        x2 = mpf_shift(x, 1)
        t_lo, t_hi = mpf_exp(x2, prec, round_floor), mpf_exp(x2, prec, round_ceiling)
        q_hi = mpf_div(_TWO, mpf_add(t_lo, fone, prec, round_floor), prec, round_ceiling)
        q_lo = mpf_div(_TWO, mpf_add(t_hi, fone, prec, round_ceiling), prec, round_floor)
        lo = mpf_sub(fone, q_hi, prec, round_floor)
        hi = mpf_sub(fone, q_lo, prec, round_ceiling)
    else:  # 1 / (1 + e^-x), decreasing in e^-x
        nx = mpf_neg(x)
        t_lo, t_hi = mpf_exp(nx, prec, round_floor), mpf_exp(nx, prec, round_ceiling)
        lo = mpf_div(fone, mpf_add(t_hi, fone, prec, round_ceiling), prec, round_floor)
        hi = mpf_div(fone, mpf_add(t_lo, fone, prec, round_floor), prec, round_ceiling)
    return lo, hi


def _smooth_point(kind, a: int, e: int, prec=PREC):
    """mpf-tuple (lower, upper) ends of an enclosure of f(a 2^e): f is increasing, so its lower end
    is taken at x rounded down to ``prec`` bits and its upper end at x rounded up."""
    a, e = int(a), int(e)
    if a != 0 and abs(a).bit_length() + e < MIN_EXP:  # |x| < 2^MIN_EXP: f(x) within 2^MIN_EXP of f(0)
        tiny = (0, 1, MIN_EXP, 1)
        if kind == "tanh":
            return (fzero, tiny) if a > 0 else (mpf_neg(tiny), fzero)
        above = from_man_exp((1 << (-1 - MIN_EXP)) + 1, MIN_EXP)
        below = from_man_exp((1 << (-1 - MIN_EXP)) - 1, MIN_EXP)
        return (_HALF, above) if a > 0 else (below, _HALF)
    x_lo = from_man_exp(a, e, prec, round_floor)
    x_hi = from_man_exp(a, e, prec, round_ceiling)
    return _f_bounds(kind, x_lo, prec)[0], _f_bounds(kind, x_hi, prec)[1]


def ff(x) -> float:
    """float(x) of a Fraction or int, +-inf beyond the float range."""
    try:
        return float(x)
    except OverflowError:
        return math.inf if x > 0 else -math.inf


def _endpoint(tup, lower: bool):
    """(int, exp) of an mpf tuple, with values below 2^MIN_EXP rounded outward."""
    sign, man, exp, bc = tup
    if man == 0:
        return 0, 0
    if exp + bc < MIN_EXP:  # |value| < 2^MIN_EXP: round outward to 0 or to +-2^MIN_EXP
        if (sign == 0) == lower:
            return 0, 0
        return (-1 if sign else 1), MIN_EXP
    return (-man if sign else man), exp


def smooth_val(kind, v: Val, prec) -> Val:
    lo, hi = v.lo(), v.hi()
    shape = lo.shape
    L, EL, H, EH = [], [], [], []
    for a, b in zip(lo.reshape(-1), hi.reshape(-1)):
        a, b = int(a), int(b)
        ra = _smooth_point(kind, a, v.e, prec)
        rb = ra if a == b else _smooth_point(kind, b, v.e, prec)
        (la, ea), (hb, eb) = _endpoint(ra[0], True), _endpoint(rb[1], False)
        L.append(la), EL.append(ea), H.append(hb), EH.append(eb)
    exps = [x for x, m in zip(EL + EH, L + H) if m != 0]
    E = min(exps) if exps else 0
    Li = np.array([m << (x - E) if m else 0 for m, x in zip(L, EL)], dtype=object).reshape(shape)
    Hi = np.array([m << (x - E) if m else 0 for m, x in zip(H, EH)], dtype=object).reshape(shape)
    return Val(Li + Hi, E - 1, Hi - Li, None)


def cmp_float(f: float, A: int, e: int) -> int:
    """sign(f - A 2^e), exactly."""
    if not math.isfinite(f):
        return 1 if f > 0 else -1
    p, q = f.as_integer_ratio()  # q a power of two
    k = q.bit_length() - 1  # f = p 2^-k
    A = int(A)
    # compare p 2^-k with A 2^e  <=>  p 2^(-k - m) with A 2^(e - m), m = min(-k, e)
    m = min(-k, e)
    x, y = p << (-k - m), A << (e - m)
    return (x > y) - (x < y)


_FMAX = float(np.finfo(np.float64).max)


def containment(val: Val, lo_f, hi_f):
    """Per (point, output) of bounds ``lo_f, hi_f`` (n, m) against the exact values: a list of
    (i, j, verdict, detail) with verdict 'nan', 'fail' (certainly outside) or 'ambiguous'."""
    assert val.q is None
    out = []
    L, H = val.lo(), val.hi()
    n, m = L.shape
    for i in range(n):
        for j in range(m):
            lf, hf = float(lo_f[i, j]), float(hi_f[i, j])
            if math.isnan(lf) or math.isnan(hf):
                out.append((i, j, "nan", (lf, hf)))
                continue
            # certain failure: lf > exact upper end, or hf < exact lower end
            c_lo_hi = cmp_float(lf, H[i, j], val.e)  # lf vs upper end
            c_hi_lo = cmp_float(hf, L[i, j], val.e)
            if c_lo_hi > 0 or c_hi_lo < 0:
                # a bound of +-inf on the side where the exact value is beyond the float range
                beyond = (c_lo_hi > 0 and lf == math.inf and cmp_float(_FMAX, L[i, j], val.e) < 0) or \
                         (c_hi_lo < 0 and hf == -math.inf and cmp_float(-_FMAX, H[i, j], val.e) > 0)
                out.append((i, j, "overflow" if beyond else "fail", (lf, hf)))
                continue
            if val.R is not None:
                if cmp_float(lf, L[i, j], val.e) > 0 or cmp_float(hf, H[i, j], val.e) < 0:
                    out.append((i, j, "ambiguous", (lf, hf)))
    return out


# ---- properties, judged exactly ----


def unsafe_sets(prop):
    """[(A, b, strict)] of the property's unsafe alternatives (``A y <= b``, or ``<`` where strict)."""
    out = []
    for p in prop.unsafe:
        strict = getattr(p, "strict", None)
        strict = np.zeros(p.A.shape[0], dtype=bool) if strict is None else np.broadcast_to(
            np.asarray(strict, dtype=bool), (p.A.shape[0],))
        out.append((np.asarray(p.A, dtype=np.float64), np.asarray(p.b, dtype=np.float64), strict))
    return out


def classify_val(y: Val, sets):
    """Per point: +1 certainly violates, -1 certainly satisfies, 0 undecided (an enclosure that
    straddles a constraint)."""
    n = y.N.shape[0]
    if not sets:
        return np.full(n, -1)
    violate = np.zeros(n, dtype=bool)
    unsure = np.zeros(n, dtype=bool)
    for A, b, strict in sets:
        if A.shape[0] == 0:
            violate[:] = True
            continue
        NA, eA = dyadic(A)
        Nb, eb = dyadic(-b)
        g = dense_val(y, NA, eA, np.abs(NA), Nb, eb)  # margins A y - b
        lo, hi = g.lo(), g.hi()
        # a row is certainly satisfied (inside its half-space) / certainly not
        inside_sure = np.where(strict[None, :], hi < 0, hi <= 0)
        outside_sure = np.where(strict[None, :], lo >= 0, lo > 0)
        all_in = np.all(inside_sure, axis=1)
        any_out = np.any(outside_sure, axis=1)
        violate |= all_in
        unsure |= ~all_in & ~any_out
    return np.where(violate, 1, np.where(unsure, 0, -1))


def judge_points(enet: ExactNet, sets, X, prec=PREC):
    """Exact classification of points X (n, d); undecided ones retried at 1000 bits."""
    if X.shape[0] == 0:
        return np.zeros(0, dtype=int)
    cls = classify_val(enet.forward(X, prec), sets)
    if enet.smooth and np.any(cls == 0) and prec < 1000:
        idx = np.flatnonzero(cls == 0)
        cls[idx] = classify_val(enet.forward(X[idx], 1000), sets)
    return cls


# ---------------------------------------------------------------------------------------------------
# exact violation share of a one-input ReLU / LeakyReLU network over a union of intervals
# ---------------------------------------------------------------------------------------------------


def union_intervals(ivs):
    ivs = sorted(ivs)
    out = []
    for a, b in ivs:
        if out and a <= out[-1][1]:
            out[-1][1] = max(out[-1][1], b)
        else:
            out.append([a, b])
    return [(a, b) for a, b in out]


def pwl_share(enet: ExactNet, sets, intervals, max_points=4000):
    """(share, witness or None) over the union of ``intervals`` (Fractions) of a 1-input network of
    Dense/ReLU/LeakyReLU layers; None when there are too many pieces."""
    comps = union_intervals(intervals)
    total = sum(b - a for a, b in comps)
    xs_list = []
    for a, b in comps:
        xs_list.append([a] if a == b else [a, b])
    for k, s in enumerate(enet.specs):
        if s[0] not in ("relu", "leaky"):
            continue
        new_list = []
        for xs in xs_list:
            if len(xs) == 1:
                new_list.append(xs)
                continue
            pre = enet.forward_fractions(xs, upto=k).fractions()
            extra = set()
            for i in range(len(xs) - 1):
                for u in range(len(pre[i])):
                    p, r = pre[i][u], pre[i + 1][u]
                    if (p < 0 < r) or (r < 0 < p):
                        extra.add(xs[i] + (xs[i + 1] - xs[i]) * p / (p - r))
            new_list.append(sorted(set(xs) | extra))
            if sum(len(x) for x in new_list) > max_points:
                return None
        xs_list = new_list
    measure = Fraction(0)
    witness = None
    for xs in xs_list:
        y = enet.forward_fractions(xs)
        margins = []
        for A, b, strict in sets:
            NA, eA = dyadic(A)
            Nb, eb = dyadic(-b)
            margins.append((dense_val(y, NA, eA, np.abs(NA), Nb, eb).fractions(), strict))
        if len(xs) == 1:
            for g, strict in margins:
                if all((g[0][r] < 0) if strict[r] else (g[0][r] <= 0) for r in range(len(strict))):
                    witness = witness if witness is not None else xs[0]
            continue
        for i in range(len(xs) - 1):
            x0, x1 = xs[i], xs[i + 1]
            pieces = []
            for g, strict in margins:
                lo, hi = x0, x1
                closed_lo, closed_hi = True, True
                empty = False
                for r in range(len(strict)):
                    a0, a1 = g[i][r], g[i + 1][r]
                    # the set of t in [x0, x1] with the affine row <= 0 (or < 0 when strict)
                    if a0 == a1:
                        ok = a0 < 0 if strict[r] else a0 <= 0
                        if not ok:
                            empty = True
                        continue
                    t = x0 + (x1 - x0) * a0 / (a0 - a1)  # the root
                    if a1 > a0:  # increasing: t' <= t
                        if t < hi or (t == hi and strict[r]):
                            hi, closed_hi = t, not strict[r]
                    else:
                        if t > lo or (t == lo and strict[r]):
                            lo, closed_lo = t, not strict[r]
                if empty or lo > hi or (lo == hi and not (closed_lo and closed_hi)):
                    continue
                pieces.append((lo, hi))
                if witness is None:
                    witness = lo if closed_lo else (hi if closed_hi else (lo + hi) / 2)
            for a, b in union_intervals(pieces):
                measure += b - a
    share = measure / total if total > 0 else (Fraction(1) if witness is not None else Fraction(0))
    return share, witness


# ---------------------------------------------------------------------------------------------------
# volumes (exact) and sampling of a union of boxes
# ---------------------------------------------------------------------------------------------------


def box_volumes(lo, hi, dims):
    """Exact volumes (Fractions) of the boxes (n, d) over ``dims``."""
    if lo.shape[0] == 0:
        return []
    N, e = dyadic(np.concatenate([lo[:, dims], hi[:, dims]]))
    n = lo.shape[0]
    W = N[n:] - N[:n]
    vols = []
    k = len(dims)
    for row in W:
        p = 1
        for w in row:
            p *= int(w)
        ek = e * k
        vols.append(Fraction(p << ek) if ek >= 0 else Fraction(p, 1 << -ek))
    return vols


def union_volume(los, his, dims):
    """Exact volume of the union of a few boxes (inclusion-exclusion)."""
    k = los.shape[0]
    total = Fraction(0)
    from itertools import combinations

    for r in range(1, k + 1):
        for combo in combinations(range(k), r):
            lo = los[list(combo)].max(axis=0)
            hi = his[list(combo)].min(axis=0)
            if np.any(lo[dims] >= hi[dims]):
                continue
            v = box_volumes(lo[None, :], hi[None, :], dims)[0]
            total += v if r % 2 else -v
    return total


def sample_union(rng, los, his, n, dims):
    """``n`` points uniform (over the float grid) on the union of the boxes, by rejection."""
    logs = np.array([(math.log(v.numerator) - math.log(v.denominator)) if v > 0 else -np.inf
                     for v in box_volumes(los, his, dims)])
    if not np.any(np.isfinite(logs)):
        logs = np.zeros(los.shape[0])
    vols = np.exp(logs - logs.max())
    p = vols / vols.sum()
    out = []
    tries = 0
    while sum(len(o) for o in out) < n and tries < 50:
        tries += 1
        m = 2 * n
        idx = rng.choice(los.shape[0], size=m, p=p)
        lo, hi = los[idx], his[idx]
        x = np.clip(lo + rng.random(lo.shape) * (hi - lo), lo, hi)
        inside = np.all((x[:, None, :] >= los[None]) & (x[:, None, :] <= his[None]), axis=2).sum(axis=1)
        keep = rng.random(m) < 1.0 / np.maximum(inside, 1)
        out.append(x[keep])
    x = np.concatenate(out)[:n]
    return x


def corners_faces(rng, lo, hi, k_random=8, k_faces=8, max_corners=32):
    d = lo.size
    pts = [0.5 * lo + 0.5 * hi, lo, hi]
    if d <= 5:
        for c in range(2 ** d):
            pts.append(np.where([(c >> i) & 1 for i in range(d)], hi, lo))
    else:
        for _ in range(max_corners):
            pts.append(np.where(rng.random(d) < 0.5, hi, lo))
    for _ in range(k_random):
        pts.append(lo + rng.random(d) * (hi - lo))
    for _ in range(k_faces):
        r = rng.random(d)
        u = lo + rng.random(d) * (hi - lo)
        pts.append(np.where(r < 1 / 3, lo, np.where(r < 2 / 3, hi, u)))
    X = np.array(pts)
    return np.clip(X, lo, hi)


def binom_reject(k_lo, k_hi, n, lower, upper):
    """True (with a message) when observed counts in [k_lo, k_hi] of n rule out every share in
    [lower, upper] at level ALPHA."""
    from scipy.stats import binom

    if n == 0:
        return None
    if lower > 0:
        p = binom.cdf(k_hi, n, min(lower, 1.0))
        if p < ALPHA:
            return f"lower {lower:.6g} too high: {k_hi}/{n} violating samples (p={p:.2g})"
    if upper < 1:
        p = binom.sf(k_lo - 1, n, max(upper, 0.0)) if k_lo > 0 else 1.0
        if p < ALPHA:
            return f"upper {upper:.6g} too low: {k_lo}/{n} violating samples (p={p:.2g})"
    return None


# ---------------------------------------------------------------------------------------------------
# random networks, boxes, properties
# ---------------------------------------------------------------------------------------------------

WEIGHT_REGIMES = ("normal", "normal", "normal", "extreme", "chain", "subnormal", "cancel", "ties", "integer", "overflow")
BOX_REGIMES = ("ordinary", "ordinary", "ordinary", "tiny", "degenerate", "huge", "point", "large")


def _act_spec(rng, kind):
    if kind == "leaky":
        alpha = float(rng.choice([0.01, 0.1, 0.5, 0.0, 1.0, 2.0, 1e-300, 3.0 ** -20, rng.random()]))
        return ("leaky", alpha)
    return (kind,)


def random_weights(rng, regime, m, k, layer_index, n_layers):
    if regime == "normal":
        return rng.normal(size=(m, k)), 0.5 * rng.normal(size=m)
    if regime == "integer":
        return rng.integers(-3, 4, size=(m, k)).astype(float), rng.integers(-2, 3, size=m).astype(float)
    if regime == "extreme":
        ex = rng.uniform(-300, 300)
        s = 10.0 ** ex
        if rng.random() < 0.3:  # mixed magnitudes within a layer
            W = rng.normal(size=(m, k)) * 10.0 ** np.clip(ex + rng.uniform(-40, 40, size=(m, k)), -320, 305)
        else:
            W = rng.normal(size=(m, k)) * s
        b = rng.normal(size=m) * s * (rng.random() < 0.7)
        return W, b
    if regime == "chain":  # a gain of 1e38 then layers of 1e-36: products below the smallest subnormal
        s = 1e38 if layer_index == 0 else 1e-36
        return rng.normal(size=(m, k)) * s, rng.normal(size=m) * s * (rng.random() < 0.3)
    if regime == "subnormal":
        W = rng.integers(-1000, 1000, size=(m, k)) * 5e-324
        if rng.random() < 0.5:
            W = W + rng.normal(size=(m, k)) * 1e-310
        b = rng.integers(-1000, 1000, size=m) * 5e-324
        return W, b
    raise ValueError(regime)


def random_mlp(rng, n_in, n_out, regime, acts=None, max_width=16, max_depth=4, final_act=None):
    """Layer specs of a random MLP; ``cancel`` and ``ties`` get exactly cancelling / tied rows."""
    depth = int(rng.integers(1, max_depth + 1))
    if acts is None:
        family = rng.choice(["relu", "leaky", "tanh", "sigmoid", "mixed", "relu"])
        acts = [str(rng.choice(["relu", "leaky", "tanh", "sigmoid"])) if family == "mixed" else str(family)
                for _ in range(depth)]
    else:
        acts = [acts[i % len(acts)] for i in range(depth)]
    widths = [int(rng.integers(1, max_width + 1)) for _ in range(depth)]
    sizes = [n_in] + widths + [n_out]
    specs = []
    base = "normal" if regime in ("cancel", "ties", "overflow") else regime
    n_layers = len(sizes) - 1
    for li in range(n_layers):
        k, m = sizes[li], sizes[li + 1]
        W, b = random_weights(rng, base, m, k, li, n_layers)
        if regime == "overflow" and li == 0:  # products beyond DBL_MAX that cancel in the exact sum
            W = W * 10.0 ** rng.uniform(150, 250)
            if k >= 2:
                W[:, 1] = -W[:, 0]
        if regime == "cancel" and li < n_layers - 1 and m >= 2:
            half = m // 2
            W[half:2 * half] = -W[:half]  # duplicate rows with opposite signs
            b[half:2 * half] = -b[:half]
        if regime == "cancel" and li > 0 and k >= 2:
            half = k // 2
            W[:, half:2 * half] = W[:, :half]  # the next layer adds them with equal weights
        if regime == "ties" and li == n_layers - 1 and m >= 2:
            W[1] = W[0]
            b[1] = b[0]
        specs.append(("dense", W, b))
        if li < n_layers - 1:
            specs.append(_act_spec(rng, acts[li]))
    if final_act or (final_act is None and rng.random() < 0.12):  # outputs with exact zeros (ties)
        specs.append(_act_spec(rng, str(rng.choice(["relu", "relu", "leaky"]))))
    return specs


def to_layers(specs):
    out = []
    for s in specs:
        if s[0] == "dense":
            out.append(Dense(np.array(s[1], dtype=np.float64), np.array(s[2], dtype=np.float64)))
        elif s[0] == "relu":
            out.append(ReLU())
        elif s[0] == "leaky":
            out.append(LeakyReLU(s[1]))
        elif s[0] == "tanh":
            out.append(Tanh())
        elif s[0] == "sigmoid":
            out.append(Sigmoid())
    return out


def random_box(rng, d, regime):
    if regime == "ordinary":
        c = rng.normal(size=d)
        r = rng.uniform(0.01, 2.0, size=d)
    elif regime == "tiny":
        w = float(rng.choice([1e-9, 1e-15]))
        c = rng.normal(size=d) * (1e8 if rng.random() < 0.5 else 1.0)
        r = np.full(d, w / 2)
    elif regime == "degenerate":
        c = rng.normal(size=d)
        r = rng.uniform(0.01, 2.0, size=d)
        r[rng.random(d) < 0.5] = 0.0
    elif regime == "huge":
        s = float(rng.choice([1e200, 1e300]))
        c = np.zeros(d) if rng.random() < 0.5 else rng.normal(size=d) * s * 0.1
        r = np.full(d, s)
    elif regime == "large":  # centres near 1e108: with weights near 1e200 products pass DBL_MAX
        c = rng.normal(size=d) * 10.0 ** rng.uniform(100, 120)
        if d >= 2 and rng.random() < 0.7:
            c[1] = c[0]  # equal inputs: cancelling weight columns cancel exactly
        r = np.abs(c) * float(rng.choice([0.0, 1e-12, 1e-3]))
    elif regime == "point":
        c = rng.normal(size=d) * float(rng.choice([1.0, 1e8, 1e-8]))
        r = np.zeros(d)
    else:
        raise ValueError(regime)
    lo, hi = c - r, c + r
    return np.minimum(lo, hi), np.maximum(lo, hi)


def _quantile(v, q):
    v = v[np.isfinite(v)]
    return float(np.quantile(v, q)) if v.size else 0.0


def random_condition(rng, n_out, ys):
    """A condition fitted to sample outputs ``ys`` (n, m) so that it is neither trivially true nor
    false, most of the time."""
    kinds = ["inrange", "linear"] + (["greater", "argmax", "notargmax", "greater"] if n_out >= 2 else [])
    kind = str(rng.choice(kinds))
    if kind == "greater":
        j, i = rng.choice(n_out, size=2, replace=False)
        return Greater(int(j), int(i)), kind
    if kind == "argmax":
        among = () if rng.random() < 0.6 or n_out < 3 else tuple(
            sorted(rng.choice(n_out, size=int(rng.integers(2, n_out + 1)), replace=False).tolist()))
        j = int(rng.choice(among)) if among else int(rng.integers(n_out))
        return Argmax(j, among), kind
    if kind == "notargmax":
        return NotArgmax(int(rng.integers(n_out))), kind
    if kind == "inrange":
        k = int(rng.integers(n_out))
        col = ys[:, k]
        mode = rng.random()
        if mode < 0.15:  # thresholds exactly at 0 (a ReLU output equals it on a region)
            return (InRange(k, 0.0, None) if rng.random() < 0.5 else InRange(k, None, 0.0)), kind + "0"
        mode = rng.random()
        if mode < 0.4:
            return InRange(k, _quantile(col, 0.05), _quantile(col, 0.95)), kind
        if mode < 0.7:
            return InRange(k, None, _quantile(col, float(rng.uniform(0.5, 1.0)))), kind
        if mode < 0.85:
            lo = _quantile(col, 0.0)
            return InRange(k, lo - abs(lo) - 1.0 if np.isfinite(lo) else None, None) if np.isfinite(lo) else \
                InRange(k, -1.0, None), kind
        return InRange(k, _quantile(col, 0.5), None), kind
    # linear, sometimes with extreme coefficients
    a = rng.normal(size=n_out)
    mode = rng.random()
    if mode < 0.25:
        a = a * 1e-300
    elif mode < 0.4:
        a = a * 10.0 ** rng.uniform(-300, 300, size=n_out)
    elif mode < 0.5:
        a = a * 1e300
    if rng.random() < 0.15:  # integer coefficients, b = 0: ties on regions
        a = rng.integers(-2, 3, size=n_out).astype(float)
        return Linear(tuple(float(x) for x in a), 0.0), kind + "0"
    with np.errstate(all="ignore"):
        v = ys @ a
    b = _quantile(v, float(rng.uniform(0.0, 1.0)))
    return Linear(tuple(float(x) for x in a), b), kind


def combine_condition(rng, n_out, ys):
    c, kind = random_condition(rng, n_out, ys)
    r = rng.random()
    if r < 0.1:
        c2, k2 = random_condition(rng, n_out, ys)
        return All((c, c2)), kind + "+all"
    if r < 0.18:
        c2, k2 = random_condition(rng, n_out, ys)
        return Any((c, c2)), kind + "+any"
    return c, kind


# ---------------------------------------------------------------------------------------------------
# the case record
# ---------------------------------------------------------------------------------------------------


class Case:
    def __init__(self, cid, category, rng, opts):
        self.id, self.category, self.rng, self.opts = cid, category, rng, opts
        self.findings = []  # (kind, message)
        self.info = {}
        self.refused = False

    def add(self, kind, msg):
        self.findings.append((kind, msg))

    def unsound(self, msg):
        self.add("unsound", msg)

    def call(self, what, fn, *args, **kwargs):
        """Call nnverify; a crash or a refusal is recorded and None returned."""
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                with np.errstate(all="ignore"):
                    return fn(*args, **kwargs)
        except NNVerifyError as e:
            self.add("refused", f"{what}: {type(e).__name__}: {str(e)[:200]}")
        except Timeout:
            raise
        except Exception as e:
            tb = traceback.extract_tb(e.__traceback__)
            where = next((f"{Path(f.filename).name}:{f.lineno}" for f in reversed(tb) if "nnverify" in f.filename),
                         f"{Path(tb[-1].filename).name}:{tb[-1].lineno}" if tb else "?")
            self.add("crash", f"{what}: {type(e).__name__}: {str(e)[:160]} (at {where})")
        return None

    @property
    def verdict(self):
        kinds = {k for k, _ in self.findings}
        for k in ("harness", "crash", "unsound"):
            if k in kinds:
                return k
        if "refused" in kinds:
            return "refused"
        return "ok"


class Timeout(Exception):
    pass


# ---------------------------------------------------------------------------------------------------
# judgements
# ---------------------------------------------------------------------------------------------------


def _bounds_module():
    import importlib

    return importlib.import_module("nnverify.bounds")


def fmt(x):
    return np.array2string(np.asarray(x, dtype=np.float64), precision=17, separator=", ", max_line_width=10 ** 6)


def judge_bounds(case, net, enet, lo, hi, label, points=None, methods=None):
    """``nnverify.compute_bounds`` of every method on the box [lo, hi] must contain the exact outputs of
    sampled points, with zero tolerance."""
    rng = case.rng
    X = points if points is not None else corners_faces(rng, lo, hi, k_random=case.opts["pts"],
                                                        k_faces=case.opts["pts"])
    val = None
    for m in methods or _bounds_module().METHODS:
        res = case.call(f"bounds[{m}] {label}", nnverify.compute_bounds, net, lo, hi, method=m)
        if res is None:
            continue
        blo, bhi = np.asarray(res.lower, dtype=np.float64), np.asarray(res.upper, dtype=np.float64)
        if np.any(np.isnan(blo)) or np.any(np.isnan(bhi)):
            case.unsound(f"bounds[{m}] {label}: NaN in the bounds lo={fmt(blo)} hi={fmt(bhi)}")
            continue
        if val is None:
            val = enet.forward(X)
        bad = containment(val, np.broadcast_to(blo, (X.shape[0], blo.size)),
                          np.broadcast_to(bhi, (X.shape[0], bhi.size)))
        fails = [b for b in bad if b[2] == "fail"]
        amb = [b for b in bad if b[2] == "ambiguous"]
        over = [b for b in bad if b[2] == "overflow"]
        if over:
            i, j, _, (lf, hf) = over[0]
            case.add("overflow", f"bounds[{m}] {label}: output {j} at x={fmt(X[i])} is beyond the float range "
                                 f"(exact ~{ff(val.fractions()[i][j])!r}); bounds [{lf!r}, {hf!r}]")
        if amb and enet.smooth:  # retry with a tighter enclosure
            val2 = enet.forward(X[sorted({a[0] for a in amb})], 1000)
            still = containment(val2, np.broadcast_to(blo, (val2.N.shape[0], blo.size)),
                                np.broadcast_to(bhi, (val2.N.shape[0], bhi.size)))
            fails += [s for s in still if s[2] == "fail"]
            if any(s[2] == "ambiguous" for s in still):
                case.add("inconclusive", f"bounds[{m}] {label}: enclosure too wide to judge")
        if fails:
            i, j, _, (lf, hf) = fails[0]
            ex = ff(val.fractions()[i][j]) if i < val.N.shape[0] else float("nan")
            case.unsound(f"bounds[{m}] {label}: output {j} at x={fmt(X[i])} is ~{ex!r} (exact), "
                         f"outside [{lf!r}, {hf!r}] ({len(fails)} of {X.shape[0] * blo.size})")
    return X, val


def judge_margins(case, net, enet, prop, lo, hi):
    """The margins A y - b composed into the last layer (bounds.margin_layers) must contain the exact
    margins, for every method, with both upper_needed settings."""
    B = _bounds_module()
    margin_layers = getattr(B, "margin_layers", None)
    methods = getattr(B, "METHODS", None)
    if margin_layers is None or methods is None:
        return
    sets = unsafe_sets(prop)
    if not sets:
        return
    A = np.vstack([s[0] for s in sets])
    b = np.concatenate([s[1] for s in sets])
    if A.shape[0] == 0:
        return
    layers = case.call("margin_layers", margin_layers, net, A, b)
    if layers is None:
        return
    X = corners_faces(case.rng, lo, hi, k_random=case.opts["pts"], k_faces=case.opts["pts"])
    y = enet.forward(X)
    NA, eA = dyadic(A)
    Nb, eb = dyadic(-b)
    g = dense_val(y, NA, eA, np.abs(NA), Nb, eb)
    for name, fn in methods.items():
        for upper_needed in (True, False):
            res = case.call(f"margin bounds[{name}]", fn, layers, lo[None, :], hi[None, :], upper_needed=upper_needed)
            if res is None:
                continue
            mlo, mhi = np.asarray(res.lower), np.asarray(res.upper)
            if np.any(np.isnan(mlo)) or (upper_needed and np.any(np.isnan(mhi))):
                case.unsound(f"margin bounds[{name}, upper_needed={upper_needed}]: NaN lo={fmt(mlo)} hi={fmt(mhi)}")
                continue
            if not upper_needed:
                mhi = np.full_like(mlo, np.inf)
            bad = [x for x in containment(g, np.broadcast_to(mlo, (X.shape[0], mlo.shape[1])),
                                          np.broadcast_to(mhi, (X.shape[0], mhi.shape[1]))) if x[2] == "fail"]
            if bad:
                i, j, _, (lf, hf) = bad[0]
                ex = ff(g.fractions()[i][j])
                case.unsound(f"margin bounds[{name}, upper_needed={upper_needed}]: margin row {j} at x={fmt(X[i])} "
                             f"is ~{ex!r} (exact), outside [{lf!r}, {hf!r}] (A row {fmt(A[j])}, b {b[j]!r})")
                return


def verify_options(case, relu_only):
    rng = case.rng
    o = case.opts
    kw = dict(method=str(rng.choice(["interval", "linear", "crown", "crown", "alpha"])), timeout=o["timeout"], jobs=1,
              samples=int(o["samples"]), seed=int(rng.integers(1 << 30)))
    r = rng.random()
    if r < 0.3:
        kw["decide"] = True
    if rng.random() < 0.5:
        kw["keep_boxes"] = True
    if rng.random() < 0.25:
        kw["max_depth"] = int(rng.choice([2, 5, 10]))
    if rng.random() < 0.15:
        kw["precision"] = 0.0
    if rng.random() < 0.15:
        kw["split"] = str(rng.choice(["widest", "coef", "smear", "relax"]))
    if rng.random() < 0.1:  # small batches and a small frontier cap: depth-first search, prior packing
        kw["batch_size"] = int(rng.choice([1, 3, 16]))
        kw["max_frontier"] = int(rng.choice([1, 8, 64]))
    if rng.random() < 0.08:
        kw["max_boxes"] = int(rng.choice([1, 5, 50]))
    if rng.random() < 0.05:
        kw["samples"] = 0
    if rng.random() < 0.3:
        kw["partial"] = False  # the whole-box bookkeeping
    return kw


def judge_verify(case, net, enet, prop, kw, truth=None, known_violations=None, extra_points=None,
                 check_rate_mc=True):
    """Run verify and judge its result. ``truth`` is (exact share as Fraction, witness) when known."""
    t0 = time.perf_counter()
    res = case.call(f"verify({', '.join(f'{k}={v!r}' for k, v in kw.items())})", nnverify.verify, net, prop, **kw)
    took = time.perf_counter() - t0
    case.info["verify_s"] = round(took, 3)
    if res is None:
        return None
    tag = f"verify[{kw.get('method')}{', decide' if kw.get('decide') else ''}{', complete' if kw.get('complete') else ''}]"
    if kw.get("timeout") and took > 20 * kw["timeout"] + 5:
        case.add("slow", f"{tag}: took {took:.1f} s with timeout {kw['timeout']} s")
    r = res.violation_rate
    lower, upper, est = r.lower, r.upper, r.estimate
    status = res.status.value if hasattr(res.status, "value") else str(res.status)
    cex = res.counterexample
    sets = unsafe_sets(prop)
    case.info["status"] = status
    case.info["rate"] = (lower, upper)
    # invariants
    if not (np.isfinite(lower) and np.isfinite(upper)):
        case.unsound(f"{tag}: violation rate not finite: lower={lower!r} upper={upper!r} (status {status})")
        return res
    if not (0 <= lower <= upper <= 1):
        case.unsound(f"{tag}: rate bracket broken: lower={lower!r} upper={upper!r}")
    if not (lower <= est <= upper) and np.isfinite(est):
        case.add("invariant", f"{tag}: estimate {est!r} outside [{lower!r}, {upper!r}]")
    if (status == "verified") != (upper == 0):
        case.unsound(f"{tag}: status {status} with upper={upper!r} (verified iff upper == 0)")
    if (status == "violated") != (cex is not None):
        case.unsound(f"{tag}: status {status} with counterexample {cex is not None}")
    # the counterexample
    if cex is not None:
        x = np.asarray(cex.input, dtype=np.float64)
        if x.shape != (prop.n_inputs,) or not np.all(np.isfinite(x)):
            case.unsound(f"{tag}: counterexample not a finite point of the input space: {x!r}")
        else:
            inside = any(np.all(x >= b.lower) and np.all(x <= b.upper) for b in prop.domain)
            if not inside:
                case.unsound(f"{tag}: counterexample {fmt(x)} lies outside every box of the domain")
            cls = judge_points(enet, sets, x[None, :])[0]
            if cls == -1:
                yv = enet.forward(x[None, :]).fractions()[0]
                case.unsound(f"{tag}: counterexample x={fmt(x)} does not violate: exact output "
                             f"{[ff(v) for v in yv]} (reported {fmt(cex.output)})")
            elif cls == 0:
                case.add("inconclusive", f"{tag}: counterexample enclosure too wide to judge")
    # verified: no violating point
    if status == "verified":
        if truth is not None and truth[1] is not None:
            w = truth[1]
            case.unsound(f"{tag}: verified, but x={_fmt_witness(w)} violates exactly (share {float(truth[0])!r})")
        elif known_violations is not None and known_violations.shape[0]:
            cls = judge_points(enet, sets, known_violations)
            hit = np.flatnonzero(cls == 1)
            if hit.size:
                case.unsound(f"{tag}: verified, but x={fmt(known_violations[hit[0]])} violates exactly")
        if extra_points is not None and extra_points.shape[0]:
            cls = judge_points(enet, sets, extra_points)
            hit = np.flatnonzero(cls == 1)
            if hit.size:
                y = enet.forward(extra_points[hit[:1]]).fractions()[0]
                case.unsound(f"{tag}: verified, but x={fmt(extra_points[hit[0]])} violates exactly "
                             f"(exact output {[ff(v) for v in y]})")
    # the rate bracket
    if truth is not None:
        share = truth[0]
        if not (f2q(lower) <= share <= f2q(upper)):
            case.unsound(f"{tag}: bracket [{lower!r}, {upper!r}] excludes the exact share {float(share)!r} "
                         f"(= {_short_fraction(share)}); status {status}")
    elif check_rate_mc and not kw.get("decide"):
        judge_rate_mc(case, enet, prop, sets, lower, upper, tag)
    if getattr(res, "regions", None):
        judge_regions(case, enet, prop, sets, res, tag)
    return res


def _short_fraction(f):
    if f.numerator.bit_length() + f.denominator.bit_length() > 200:
        return f"{ff(f)!r} (a fraction of {f.denominator.bit_length()}-bit denominator)"
    return str(f)


def _fmt_witness(w):
    return f"{float(w)!r}" if isinstance(w, Fraction) else fmt(w)


def _mc_ok(prop, dims):
    """Whether float samples approximate the real volume: every side wide against its ulps."""
    for b in prop.domain:
        w = b.upper[dims] - b.lower[dims]
        ulp = np.spacing(np.maximum(np.abs(b.lower[dims]), np.abs(b.upper[dims])))
        if np.any(w < ulp * 2.0 ** 24) or not np.all(np.isfinite(w)):
            return False
    return True


def judge_rate_mc(case, enet, prop, sets, lower, upper, tag):
    los = np.array([b.lower for b in prop.domain])
    his = np.array([b.upper for b in prop.domain])
    dims = np.flatnonzero(np.any(his - los > 0, axis=0))
    if dims.size == 0 or not _mc_ok(prop, dims):
        return
    n = case.opts["mc"] if not enet.smooth else case.opts["mc_smooth"]
    X = sample_union(case.rng, los, his, n, dims)
    cls = judge_points(enet, sets, X)
    k_lo, k_hi = int(np.sum(cls == 1)), int(np.sum(cls >= 0))
    msg = binom_reject(k_lo, k_hi, X.shape[0], lower, upper)
    if msg:
        case.unsound(f"{tag}: rate bracket vs {X.shape[0]} exact uniform samples of the union of "
                     f"{los.shape[0]} box(es): {msg}")


def judge_regions(case, enet, prop, sets, res, tag):
    """Boxes kept as safe must have no violating sampled point; boxes kept as violated no safe one;
    and for a single box (or disjoint boxes) the bracket must be backed by the boxes' exact volumes."""
    rng = case.rng
    regions = res.regions
    for kind, want in (("safe", 1), ("violated", -1)):
        lo, hi = regions.get(kind, (np.empty((0, prop.n_inputs)),) * 2)
        if lo.shape[0] == 0:
            continue
        pick = rng.choice(lo.shape[0], size=min(lo.shape[0], case.opts["region_boxes"]), replace=False)
        pts = []
        owner = []
        for i in pick:
            P = corners_faces(rng, lo[i], hi[i], k_random=2, k_faces=2, max_corners=4)[:6]
            pts.append(P)
            owner += [i] * P.shape[0]
        X = np.concatenate(pts)
        cls = judge_points(enet, sets, X)
        bad = np.flatnonzero(cls == want)
        if bad.size:
            i = owner[bad[0]]
            what = "violates" if kind == "safe" else "satisfies the property"
            case.unsound(f"{tag}: a box kept as {kind} [{fmt(lo[i])}, {fmt(hi[i])}] has x={fmt(X[bad[0]])} "
                         f"that {what} exactly")
    # volume accounting, exact: the kept boxes are disjoint pieces of the union of the domain's boxes
    los = np.array([b.lower for b in prop.domain])
    his = np.array([b.upper for b in prop.domain])
    dims = np.flatnonzero(np.any(his - los > 0, axis=0))
    if dims.size == 0 or los.shape[0] > 6:
        return
    n_reg = sum(regions[k][0].shape[0] for k in ("safe", "violated", "unknown") if k in regions)
    if n_reg > 20000:
        return
    D = union_volume(los, his, dims)
    if D == 0:
        return
    V = sum(box_volumes(*regions["violated"], dims)) if "violated" in regions else Fraction(0)
    S = sum(box_volumes(*regions["safe"], dims)) if "safe" in regions else Fraction(0)
    U = sum(box_volumes(*regions["unknown"], dims)) if "unknown" in regions else Fraction(0)
    r = res.violation_rate
    # proved parts of undecided boxes (partial volumes) are in the rates but not in the kept boxes: the
    # boxes must back the rest (the parts themselves are judged against the truth and Monte Carlo)
    V += Fraction(res.volumes.get("partial_violated", 0.0)) * D
    S += Fraction(res.volumes.get("partial_safe", 0.0)) * D
    if V + S + U != D and "partial_safe" not in res.volumes:
        case.add("invariant", f"{tag}: kept boxes' volumes (safe+violated+unknown) = {float((V + S + U) / D)!r} "
                              f"of the domain, not 1")
    if f2q(r.lower) > V / D:
        case.unsound(f"{tag}: lower {r.lower!r} exceeds the exact volume share of the violated boxes "
                     f"{float(V / D)!r}")
    if f2q(r.upper) < 1 - S / D:
        case.unsound(f"{tag}: upper {r.upper!r} below 1 - exact safe share {float(1 - S / D)!r}")


def _disjoint(los, his, dims):
    k = los.shape[0]
    for i in range(k):
        for j in range(i + 1, k):
            if np.all(np.maximum(los[i, dims], los[j, dims]) < np.minimum(his[i, dims], his[j, dims])):
                return False
    return True


# ---------------------------------------------------------------------------------------------------
# categories
# ---------------------------------------------------------------------------------------------------


def _sample_outputs(enet_layers, los, his, rng, n=64):
    X = np.concatenate([np.clip(lo + rng.random((n // los.shape[0] + 1, lo.size)) * (hi - lo), lo, hi)
                        for lo, hi in zip(los, his)])
    with np.errstate(all="ignore"):
        return Network(enet_layers)(X), X


def _domain(rng, d, regime, multi_p=0.2):
    lo, hi = random_box(rng, d, regime)
    boxes = [(lo, hi)]
    if regime in ("ordinary", "degenerate") and rng.random() < multi_p:
        fixed = hi - lo == 0
        for _ in range(int(rng.integers(1, 4))):
            if rng.random() < 0.5:  # overlapping the first box
                c = lo + rng.random(d) * (hi - lo)
                r = rng.uniform(0.05, 1.0, size=d) * (hi - lo + 1e-3)
            else:
                c = rng.normal(size=d) * 3
                r = rng.uniform(0.01, 1.5, size=d)
            blo, bhi = c - r, c + r
            if rng.random() < 0.15 and d >= 2:  # far away and thin: a share below the smallest normal
                blo, bhi = np.zeros(d), np.full(d, 2.0 ** -1000)
                blo[0] = hi[0] + 1.0 + rng.random()
                bhi[0] = blo[0] + 0.1
            blo[fixed], bhi[fixed] = lo[fixed], hi[fixed]
            boxes.append((blo, bhi))
    return boxes


def case_mlp(case, fused=False, regime=None, box_regime=None):
    rng = case.rng
    d = int(rng.integers(1, 6))
    n_out = int(rng.integers(1, 5))
    regime = str(rng.choice(WEIGHT_REGIMES)) if regime is None else regime
    if regime == "ties":
        n_out = max(n_out, 2)
    specs = random_mlp(rng, d, n_out, regime)
    if fused:
        specs = _insert_affine_runs(rng, specs, regime)
    case.info.update(d=d, outputs=n_out, weights=regime, layers=[s[0] for s in specs])
    enet = ExactNet(specs)
    layers = to_layers(specs)
    if fused:
        net = case.call("Network(simplify(layers))", lambda: Network(simplify(layers)))
        net_plain = case.call("Network(layers)", Network, layers)
    else:
        net = case.call("Network(layers)", Network, layers)
        net_plain = None
    if net is None:
        return
    box_regime = str(rng.choice(BOX_REGIMES)) if box_regime is None else box_regime
    case.info["box"] = box_regime
    boxes = _domain(rng, d, box_regime)
    for bi, (lo, hi) in enumerate(boxes[:2]):
        judge_bounds(case, net, enet, lo, hi, f"box {bi} ({box_regime})")
        if net_plain is not None:
            judge_bounds(case, net_plain, enet, lo, hi, f"box {bi} unfused ({box_regime})")
        # a random sub-box and a point box
        a = lo + rng.random(d) * (hi - lo)
        b = lo + rng.random(d) * (hi - lo)
        slo, shi = np.clip(np.minimum(a, b), lo, hi), np.clip(np.maximum(a, b), lo, hi)
        judge_bounds(case, net, enet, slo, shi, "sub-box")
        judge_bounds(case, net, enet, a, a, "point box", points=a[None, :])
    # a property and one verification
    los = np.array([b[0] for b in boxes])
    his = np.array([b[1] for b in boxes])
    ys, _ = _sample_outputs(layers, los, his, rng)
    cond, ckind = combine_condition(rng, n_out, ys)
    case.info["condition"] = ckind
    prop = case.call("Property.of", Property.of, "p", tuple(Box(lo, hi) for lo, hi in boxes), cond, n_out)
    if prop is None:
        return
    if rng.random() < 0.3:
        judge_margins(case, net, enet, prop, boxes[0][0], boxes[0][1])
    kw = verify_options(case, relu_only=False)
    if case.opts["decide_p"] > rng.random():
        kw["decide"] = True
    extra = sample_union(rng, los, his, case.opts["verified_pts"], np.flatnonzero(np.any(his - los > 0, axis=0))) \
        if np.any(his - los > 0) else los.copy()
    extra = np.concatenate([extra] + [corners_faces(rng, lo, hi, 2, 4, 8) for lo, hi in boxes])
    judge_verify(case, net, enet, prop, kw, extra_points=extra)


def _insert_affine_runs(rng, specs, regime):
    """Replace some Dense layers by runs of 2-4 Dense layers whose product is of the same size."""
    out = []
    for s in specs:
        if s[0] != "dense" or rng.random() < 0.3:
            out.append(s)
            continue
        W = s[1]
        m, k = W.shape
        run = int(rng.integers(2, 5))
        sizes = [k] + [int(rng.integers(1, 9)) for _ in range(run - 1)] + [m]
        for i in range(run):
            kk, mm = sizes[i], sizes[i + 1]
            if regime in ("extreme", "chain", "subnormal"):
                Wi, bi = random_weights(rng, regime, mm, kk, i, run)
            else:
                Wi = rng.normal(size=(mm, kk))
                bi = 0.5 * rng.normal(size=mm)
                if rng.random() < 0.3:  # rounding-prone values: thirds, tenths
                    Wi = np.round(Wi * 3) / 3 + 0.1
                if rng.random() < 0.2 and mm == kk:
                    Wi = np.eye(mm)
            out.append(("dense", Wi, bi))
    return out


def case_margin(case):
    """Properties with extreme coefficients on small nets; judged on the margins directly and by verify."""
    rng = case.rng
    d = int(rng.integers(1, 4))
    n_out = int(rng.integers(2, 5))
    regime = str(rng.choice(["normal", "normal", "extreme", "cancel", "ties", "integer"]))
    specs = random_mlp(rng, d, n_out, regime, max_width=8, max_depth=3)
    if rng.random() < 0.4:
        specs = _insert_affine_runs(rng, specs, regime)
    enet = ExactNet(specs)
    layers = to_layers(specs)
    net = case.call("Network(simplify(layers))", lambda: Network(simplify(layers)))
    if net is None:
        return
    lo, hi = random_box(rng, d, str(rng.choice(["ordinary", "ordinary", "tiny", "degenerate", "huge"])))
    ys, _ = _sample_outputs(layers, lo[None], hi[None], rng)
    a = rng.normal(size=n_out) * 10.0 ** rng.uniform(-300, 300, size=n_out)
    if rng.random() < 0.3:
        a = rng.normal(size=n_out) * float(rng.choice([1e-300, 1e300, 5e-324, 1e-310]))
    with np.errstate(all="ignore"):
        v = ys @ a
    b = _quantile(v, float(rng.uniform(0, 1))) if rng.random() < 0.8 else 0.0
    cond = Linear(tuple(float(x) for x in a), b)
    case.info.update(d=d, weights=regime, a=[float(x) for x in a], b=b)
    prop = case.call("Property.of", Property.of, "p", Box(lo, hi), cond, n_out)
    if prop is None:
        return
    judge_margins(case, net, enet, prop, lo, hi)
    kw = verify_options(case, relu_only=False)
    extra = corners_faces(rng, lo, hi, case.opts["verified_pts"], 8)
    judge_verify(case, net, enet, prop, kw, extra_points=extra)


def _interval_boxes(rng, k):
    """``k`` one-input boxes about a common centre (often overlapping, now and then 1e-9 or 1e-6 wide),
    as (lower, upper) arrays, drawn in a fixed order from ``rng``."""
    boxes = []
    c0 = rng.normal()
    for i in range(k):
        c = c0 + rng.normal() * (0.5 if i else 0.0)
        r = float(rng.uniform(0.05, 2.0))
        if rng.random() < 0.15:
            r = float(rng.choice([1e-9, 1e-6]))
        boxes.append((np.array([c - r]), np.array([c + r])))
    return boxes


def case_rate1d(case):
    """One-input ReLU / LeakyReLU nets over unions of intervals (often overlapping): exact share."""
    rng = case.rng
    n_out = int(rng.integers(1, 4))
    regime = str(rng.choice(["normal", "normal", "integer", "ties", "cancel", "extreme"]))
    acts = [str(rng.choice(["relu", "leaky"]))]
    specs = random_mlp(rng, 1, n_out, regime, acts=acts, max_width=6, max_depth=3)
    enet = ExactNet(specs)
    layers = to_layers(specs)
    net = case.call("Network(layers)", Network, layers)
    if net is None:
        return
    k = int(rng.integers(1, 4))
    boxes = _interval_boxes(rng, k)
    if k >= 2 and rng.random() < 0.3:  # a box inside another one: the overlap of the union
        lo, hi = boxes[0]
        boxes[1] = (lo + 0.25 * (hi - lo), lo + 0.75 * (hi - lo))
    los = np.array([b[0] for b in boxes])
    his = np.array([b[1] for b in boxes])
    ys, _ = _sample_outputs(layers, los, his, rng)
    cond, ckind = random_condition(rng, n_out, ys)
    case.info.update(weights=regime, boxes=k, condition=ckind)
    prop = case.call("Property.of", Property.of, "p", tuple(Box(lo, hi) for lo, hi in boxes), cond, n_out)
    if prop is None:
        return
    sets = unsafe_sets(prop)
    truth = pwl_share(enet, sets, [(f2q(lo[0]), f2q(hi[0])) for lo, hi in boxes])
    if truth is None:
        case.add("inconclusive", "too many linear pieces for the exact share")
    judge_bounds(case, net, enet, boxes[0][0], boxes[0][1], "box 0", methods=("interval", "crown"))
    kw = verify_options(case, relu_only=True)
    res = judge_verify(case, net, enet, prop, kw, truth=truth, check_rate_mc=truth is None)
    if res is not None and truth is not None and kw.get("decide") is not True:
        case.info["share"] = float(truth[0])


def planted_net(rng, d, lo, hi, share_kind):
    """A ReLU net with outputs y0 = K relu(s (x0 - t)) + g(x), y1 = c + g(x) (the same g: an exact tie
    of the noise in reals) and the property y1 > y0: violated iff x0 >= t + c / (K s).
    Returns (specs, exact share, witness point or None)."""
    w0 = hi[0] - lo[0]
    noise = int(rng.integers(0, 6))
    s = float(rng.choice([1.0, 1.0, 3.0, 1e-3, 1e30]))
    K = float(rng.choice([1.0, 2.0, 1e-3, 1e20]))
    if share_kind == "point":  # the threshold exactly on the upper face: one violating face, share 0
        t = float(lo[0] + 0.5 * w0)
        c = float(hi[0] - t)
        s, K = 1.0, 1.0
        if f2q(t) + f2q(c) != f2q(hi[0]):
            share_kind = "tiny"
    if share_kind in ("tiny", "mid", "none", "all"):
        frac = {"tiny": 1e-6, "mid": float(rng.uniform(0.05, 0.6)), "none": -0.01, "all": 1.5}[share_kind]
        t = float(hi[0] - frac * w0) if share_kind != "all" else float(lo[0] - 1.0)
        prod = f2q(s) * f2q(t)
        if not math.isfinite(s * t) or f2q(s * t) != prod:  # -s t must be exact: fold t in with s = 1
            s = 1.0
        u = float(rng.uniform(0.0, 0.5)) * frac  # violated on x0 >= t + u w0: a share in [frac/2, frac]
        if not math.isfinite(u * w0 * K * s):
            K, s = 1.0, 1.0
        c = float(u * w0 * K * s) if share_kind in ("tiny", "mid") else 0.0
        if share_kind == "none":
            t = float(hi[0] + 0.01 * w0 + 1e-300)
            c = float(abs(rng.normal()) + 1e-3)
        if share_kind == "all":
            c = -1.0
    W1 = np.zeros((1 + noise, d))
    b1 = np.zeros(1 + noise)
    W1[0, 0] = s
    b1[0] = -s * t
    if not np.isfinite(b1[0]) or f2q(b1[0]) != -f2q(s) * f2q(t):  # keep the planted unit exact: fold t into the input scale
        s = 1.0
        W1[0, 0] = 1.0
        b1[0] = -t
    W1[1:] = rng.normal(size=(noise, d))
    b1[1:] = rng.normal(size=noise)
    v = rng.normal(size=noise)
    W2 = np.zeros((2, 1 + noise))
    W2[0, 0] = K
    W2[0, 1:] = v
    W2[1, 1:] = v
    beta = float(rng.normal())
    b2 = np.array([beta, 0.0])
    specs = [("dense", W1, b1), ("relu",)]
    if rng.random() < 0.3:  # an extra ReLU layer, identity on the planted unit
        W = np.eye(1 + noise)
        W[1:, 1:] = rng.normal(size=(noise, noise)) if noise else W[1:, 1:]
        specs += [("dense", W, np.zeros(1 + noise)), ("relu",)]
        W2[0, 1:] = v @ np.eye(noise) if noise else W2[0, 1:]
    # y1 = c + g(x) + beta must be exact: bias c + beta rounded -> use y1 bias = beta + c only when exact
    cb = f2q(c) + f2q(beta)
    if f2q(float(cb)) != cb:
        beta = 0.0
    b2 = np.array([beta, c + beta])
    specs.append(("dense", W2, b2))
    # exact share: the unsafe set of Greater(1, 0) is y1 - y0 <= 0, i.e. c - K relu(s (x0 - t)) <= 0
    qc, qK, qs, qt = f2q(c), f2q(K), f2q(W1[0, 0]), -f2q(b1[0]) / f2q(W1[0, 0])
    thr = None if qc <= 0 else qt + qc / (qK * qs)  # violated iff x0 >= thr (everywhere when None)
    return specs, thr


def union_volume_q(boxes):
    """Exact volume of the union of a few boxes given as (lo, hi) lists of Fractions."""
    from itertools import combinations

    total = Fraction(0)
    for r in range(1, len(boxes) + 1):
        for combo in combinations(boxes, r):
            v = Fraction(1)
            for i in range(len(combo[0][0])):
                a = max(b[0][i] for b in combo)
                z = min(b[1][i] for b in combo)
                if z <= a:
                    v = Fraction(0)
                    break
                v *= z - a
            total += v if r % 2 else -v
    return total


def planted_share(thr, boxes):
    """(exact share, a violating point or None) of {x0 >= thr} in the union of the boxes (floats)."""
    qb = [([f2q(v) for v in lo], [f2q(v) for v in hi]) for lo, hi in boxes]
    if thr is None:
        return Fraction(1), 0.5 * boxes[0][0] + 0.5 * boxes[0][1]
    clipped = []
    witness = None
    for (lo, hi), (qlo, qhi) in zip(boxes, qb):
        if qhi[0] >= thr:
            clipped.append(([max(qlo[0], thr)] + qlo[1:], qhi))
            if witness is None:
                witness = np.clip(0.5 * lo + 0.5 * hi, lo, hi)
                witness[0] = hi[0]
    total = union_volume_q(qb)
    share = union_volume_q(clipped) / total if clipped else Fraction(0)
    return share, witness


def planted_extra_boxes(rng, lo, hi, thr, k):
    """Boxes added to a planted domain: overlapping the first, or far away and so thin in every other
    input (sides of 2^-1000) that their share of the domain is below the smallest normal float."""
    boxes = [(lo, hi)]
    d = lo.size
    w = hi - lo
    kinds = []
    for _ in range(k):
        kind = str(rng.choice(["overlap", "overlap", "thin-violated", "thin-safe", "apart"]))
        if kind == "overlap":
            c = lo + rng.random(d) * w
            r = rng.uniform(0.05, 0.8, size=d) * w
            b = (c - r, c + r)
        elif kind == "apart":
            c = lo + (2.5 + rng.random(d)) * w
            b = (c - 0.3 * w, c + 0.3 * w)
        else:
            if d < 2:
                kind = "overlap"
                b = (lo + 0.25 * w, hi - 0.25 * w)
            else:
                x0 = hi[0] + (0.2 + rng.random()) * w[0] if kind == "thin-violated" else lo[0] - (1.2 + rng.random()) * w[0]
                if thr is not None and kind == "thin-violated":
                    x0 = max(x0, float(thr) + abs(float(thr)) * 1e-6 + 1e-300 + 0.2 * w[0])
                blo = np.zeros(d)
                bhi = np.full(d, 2.0 ** -1000)
                blo[0], bhi[0] = x0, x0 + 0.1 * w[0]
                if not bhi[0] > blo[0]:
                    bhi[0] = np.nextafter(blo[0], np.inf) if np.isfinite(blo[0]) else blo[0]
                b = (blo, bhi)
        kinds.append(kind)
        boxes.append((np.minimum(b[0], b[1]), np.maximum(b[0], b[1])))
    return boxes, kinds


def case_planted(case):
    rng = case.rng
    shape = str(rng.choice(["small", "small", "small", "35x1e-9", "300x0.01", "120x500", "huge"]))
    if shape == "small":
        d = int(rng.integers(1, 6))
        lo, hi = random_box(rng, d, "ordinary")
    elif shape == "35x1e-9":
        d = 35
        c = rng.normal(size=d)
        lo, hi = c - 0.5e-9, c + 0.5e-9
    elif shape == "300x0.01":
        d = 300
        lo, hi = np.full(d, -0.01), np.full(d, 0.01)
    elif shape == "120x500":
        d = 120
        lo, hi = np.full(d, -500.0), np.full(d, 500.0)
    else:
        d = int(rng.integers(1, 4))
        s = float(rng.choice([1e200, 1e300]))
        lo, hi = np.full(d, -s), np.full(d, s)
    share_kind = str(rng.choice(["tiny", "tiny", "mid", "none", "all", "point"]))
    specs, thr = planted_net(rng, d, lo, hi, share_kind)
    boxes, kinds = [(lo, hi)], []
    if share_kind != "point" and shape != "huge" and rng.random() < 0.35:
        boxes, kinds = planted_extra_boxes(rng, lo, hi, thr, int(rng.integers(1, 4)))
    share, witness = planted_share(thr, boxes)
    case.info.update(shape=shape, d=d, share_kind=share_kind, share=float(share), extra_boxes=kinds)
    enet = ExactNet(specs)
    layers = to_layers(specs)
    net = case.call("Network(layers)", Network, layers)
    if net is None:
        return
    prop = case.call("Property.of", Property.of, "planted", tuple(Box(a, b) for a, b in boxes), Greater(1, 0), 2)
    if prop is None:
        return
    sets = unsafe_sets(prop)
    if witness is not None:  # check the judge's own closed form on the witness
        cls = judge_points(enet, sets, witness[None, :])[0]
        if cls != 1:
            case.add("harness", f"planted witness {fmt(witness)} does not violate in the exact judge ({cls})")
            return
    if d <= 5:
        judge_bounds(case, net, enet, lo, hi, f"planted box ({shape})")
    kw = verify_options(case, relu_only=True)
    kw["timeout"] = case.opts["timeout"] * (2 if d > 5 else 1)
    judge_verify(case, net, enet, prop, kw, truth=(share, witness))


def case_deceptive(case):
    """Outputs whose float forward pass is wrong: y0 = relu(a x0 + b) - relu(a x0) - b + delta is
    exactly delta on x0 >= 0, while in float64 a x0 + b - a x0 is 0 or 2b for large a. Thresholds sit
    exactly at 0 (ties: closed rows violate, strict ones hold) or a hair away: the share is 0 or 1."""
    rng = case.rng
    d = int(rng.integers(1, 4))
    a = float(rng.choice([1e16, 2.0 ** 53, 1e20, 3.0 ** 35, 1e300]))
    b = float(rng.choice([1.0, 0.5, 3.0, 1e-3]))
    delta = float(rng.choice([0.0, 0.0, 2.0 ** -60, -(2.0 ** -60), 1e-300, -1e-300, 5e-324, -5e-324]))
    bias = -b + delta
    if f2q(bias) != f2q(delta) - f2q(b):
        delta = 0.0
        bias = -b
    W1 = np.zeros((2, d))
    W1[:, 0] = a
    if d > 1 and rng.random() < 0.5:  # other inputs enter both units equally: they cancel exactly
        W1[:, 1:] = rng.normal(size=d - 1)
    specs = [("dense", W1, np.array([b, 0.0])), ("relu",), ("dense", np.array([[1.0, -1.0], [0.0, 0.0]]),
                                                               np.array([bias, 0.0]))]
    enet = ExactNet(specs)
    layers = to_layers(specs)
    net = case.call("Network(layers)", Network, layers)
    if net is None:
        return
    lo = np.zeros(d)
    hi = np.ones(d)
    if rng.random() < 0.5:
        hi = hi * float(rng.choice([1e-9, 1e3, 1.0]))
    if d > 1 and W1[0, 1] != 0:  # keep both pre-activations >= 0: the other inputs in [0, 1e-30]
        hi[1:] = 1e-30 * (W1[0, 1:] > 0)
    kind = str(rng.choice(["lo0", "hi0", "greater", "linear"]))
    cond = {"lo0": InRange(0, 0.0, None), "hi0": InRange(0, None, 0.0), "greater": Greater(1, 0),
            "linear": Linear((1.0, 0.0), 0.0)}[kind]
    case.info.update(a=a, b=b, delta=delta, condition=kind, d=d)
    prop = case.call("Property.of", Property.of, "deceptive", Box(lo, hi), cond, 2)
    if prop is None:
        return
    sets = unsafe_sets(prop)
    centre = (0.5 * (lo + hi))[None, :]
    cls = judge_points(enet, sets, centre)[0]
    share = Fraction(1) if cls == 1 else Fraction(0)
    judge_bounds(case, net, enet, lo, hi, "deceptive box")
    kw = verify_options(case, relu_only=True)
    judge_verify(case, net, enet, prop, kw, truth=(share, centre[0] if cls == 1 else None),
                 extra_points=corners_faces(rng, lo, hi, 8, 8))


def case_rate(case):
    """Multi-box domains in 2-5 dimensions with a Monte-Carlo share, boxes kept and checked."""
    rng = case.rng
    d = int(rng.integers(2, 6))
    n_out = int(rng.integers(1, 4))
    regime = str(rng.choice(["normal", "normal", "integer", "ties"]))
    specs = random_mlp(rng, d, n_out, regime, acts=[str(rng.choice(["relu", "leaky", "relu", "tanh"]))],
                       max_width=8, max_depth=2)
    enet = ExactNet(specs)
    layers = to_layers(specs)
    net = case.call("Network(layers)", Network, layers)
    if net is None:
        return
    boxes = _domain(rng, d, "ordinary", multi_p=0.9)
    los = np.array([b[0] for b in boxes])
    his = np.array([b[1] for b in boxes])
    ys, _ = _sample_outputs(layers, los, his, rng)
    cond, ckind = random_condition(rng, n_out, ys)
    case.info.update(d=d, boxes=len(boxes), weights=regime, condition=ckind,
                     overlapping=not _disjoint(los, his, np.arange(d)))
    prop = case.call("Property.of", Property.of, "p", tuple(Box(lo, hi) for lo, hi in boxes), cond, n_out)
    if prop is None:
        return
    kw = verify_options(case, relu_only=False)
    kw.pop("decide", None)
    kw["keep_boxes"] = True
    judge_verify(case, net, enet, prop, kw)


def case_complete(case):
    rng = case.rng
    d = int(rng.integers(1, 4))
    n_out = int(rng.integers(2, 4))
    regime = str(rng.choice(["normal", "normal", "integer", "ties", "extreme", "subnormal"]))
    specs = random_mlp(rng, d, n_out, regime, acts=["relu"], max_width=6, max_depth=2, final_act=False)
    enet = ExactNet(specs)
    layers = to_layers(specs)
    net = case.call("Network(layers)", Network, layers)
    if net is None:
        return
    lo, hi = random_box(rng, d, str(rng.choice(["ordinary", "ordinary", "tiny", "degenerate"])))
    ys, _ = _sample_outputs(layers, lo[None], hi[None], rng)
    cond, ckind = random_condition(rng, n_out, ys)
    case.info.update(d=d, weights=regime, condition=ckind)
    prop = case.call("Property.of", Property.of, "p", Box(lo, hi), cond, n_out)
    if prop is None:
        return
    kw = dict(method=str(rng.choice(["interval", "crown"])), timeout=max(case.opts["timeout"] * 5, 0.5), jobs=1,
              complete=True, max_depth=int(rng.integers(0, 4)), samples=int(case.opts["samples"]),
              keep_boxes=True, decide=bool(rng.random() < 0.5))
    truth = None
    if d == 1:
        truth = pwl_share(enet, unsafe_sets(prop), [(f2q(lo[0]), f2q(hi[0]))])
    extra = corners_faces(rng, lo, hi, case.opts["verified_pts"], 16)
    judge_verify(case, net, enet, prop, kw, truth=truth, extra_points=extra)


# ---------------------------------------------------------------------------------------------------
# ONNX: random graphs, onnxruntime, and an exact evaluator of the ONNX semantics
# ---------------------------------------------------------------------------------------------------


class RI:
    """A tensor of rational intervals: object arrays ``lo``, ``hi`` of Fractions (equal when exact)."""

    def __init__(self, lo, hi=None):
        self.lo = lo
        self.hi = lo if hi is None else hi

    @property
    def shape(self):
        return self.lo.shape

    def reshape(self, shape):
        return RI(self.lo.reshape(shape), self.hi.reshape(shape))


def _fr(a):
    a = np.asarray(a)
    out = np.empty(a.shape, dtype=object)
    flat = a.reshape(-1)
    out.reshape(-1)[:] = [Fraction(float(v)) if a.dtype.kind == "f" else Fraction(int(v)) for v in flat]
    return out


def _ri_matmul_const_right(x: RI, W):
    """x (…, k) @ W (k, m), W exact Fractions."""
    Wp = np.where(W > 0, W, Fraction(0))
    Wn = W - Wp
    return RI(x.lo @ Wp + x.hi @ Wn, x.hi @ Wp + x.lo @ Wn)


def _ri_matmul_const_left(W, x: RI):
    Wp = np.where(W > 0, W, Fraction(0))
    Wn = W - Wp
    return RI(Wp @ x.lo + Wn @ x.hi, Wp @ x.hi + Wn @ x.lo)


def _ri_scale(x: RI, c):
    """x * c elementwise (broadcast), c exact."""
    a, b = x.lo * c, x.hi * c
    pos = np.broadcast_to(c, a.shape) >= 0 if np.ndim(c) else np.full(a.shape, c >= 0)
    return RI(np.where(pos, a, b), np.where(pos, b, a))


def _ri_scale_interval(x: RI, clo, chi):
    cands = [x.lo * clo, x.lo * chi, x.hi * clo, x.hi * chi]
    lo = cands[0]
    hi = cands[0]
    for c in cands[1:]:
        lo = np.where(c < lo, c, lo)
        hi = np.where(c > hi, c, hi)
    return RI(lo, hi)


def _sqrt_bracket(v: Fraction, bits=300):
    """Fractions lo <= sqrt(v) <= hi, |hi - lo| ~ 2^-bits relative."""
    p, q = v.numerator, v.denominator
    s = 2 * bits + max(0, q.bit_length() - p.bit_length())
    s += s % 2
    n = (p << s) // q  # floor(v 2^s)
    r = math.isqrt(n)
    lo = Fraction(r, 1 << (s // 2))
    hi = Fraction(math.isqrt(n + 1) + 1, 1 << (s // 2))
    return lo, hi


def _fraction_of_end(tup, lower):
    m, e = _endpoint(tup, lower)
    if m == 0:
        return Fraction(0)
    return Fraction(m << e) if e >= 0 else Fraction(m, 1 << -e)


def _ri_smooth(x: RI, kind, prec):
    """tanh / sigmoid of rational intervals: the ends rounded outward to mpf, then :func:`_f_bounds`."""
    kind = "tanh" if kind == "Tanh" else "sigmoid"
    lo = np.empty(x.shape, dtype=object)
    hi = np.empty(x.shape, dtype=object)
    for idx in np.ndindex(x.shape):
        a, b = x.lo[idx], x.hi[idx]
        xa = from_rational(a.numerator, a.denominator, prec, round_floor)
        xb = from_rational(b.numerator, b.denominator, prec, round_ceiling)
        lo[idx] = _fraction_of_end(_f_bounds(kind, xa, prec)[0], True)
        hi[idx] = _fraction_of_end(_f_bounds(kind, xb, prec)[1], False)
    return RI(lo, hi)


def onnx_exact(model, x_flat, prec=PREC):
    """Exact (interval-enclosed) outputs of an ONNX model at a point, by the ONNX semantics, and the
    largest magnitude of any value computed (for the float32 tolerance)."""
    import onnx
    from onnx import numpy_helper

    g = model.graph
    consts = {t.name: numpy_helper.to_array(t) for t in g.initializer}
    inp = [i for i in g.input if i.name not in consts][0]
    shape = [d.dim_value for d in inp.type.tensor_type.shape.dim]
    env = {inp.name: RI(_fr(np.asarray(x_flat, dtype=np.float64)).reshape(shape))}
    mag = [0.0]

    def track(t):
        for a in (t.lo.reshape(-1), t.hi.reshape(-1)):
            for v in a:
                mag[0] = max(mag[0], abs(ff(v)))
        return t

    def const(name):
        return consts[name] if name in consts else None

    for node in g.node:
        op = node.op_type
        at = {a.name: onnx.helper.get_attribute_value(a) for a in node.attribute}
        ins = list(node.input)
        if op == "Constant":
            consts[node.output[0]] = numpy_helper.to_array(at["value"])
            continue
        xs = [env.get(i) for i in ins]
        if op == "Gemm":
            alpha = Fraction(float(np.float32(at.get("alpha", 1.0))))
            beta = Fraction(float(np.float32(at.get("beta", 1.0))))
            ta, tb = at.get("transA", 0), at.get("transB", 0)
            if xs[0] is not None:
                A = xs[0]
                A = RI(A.lo.T, A.hi.T) if ta else A
                B = _fr(const(ins[1]))
                B = B.T if tb else B
                Y = _ri_matmul_const_right(A, B * alpha)
            else:
                A = _fr(const(ins[0]))
                A = A.T if ta else A
                B = xs[1]
                B = RI(B.lo.T, B.hi.T) if tb else B
                Y = _ri_matmul_const_left(A * alpha, B)
            if len(ins) > 2 and ins[2]:
                C = _fr(const(ins[2])) * beta
                Y = RI(Y.lo + C, Y.hi + C)
            out = Y
        elif op == "MatMul":
            if xs[0] is not None:
                X = xs[0]
                W = _fr(const(ins[1]))
                if X.lo.ndim == 1:
                    out = _ri_matmul_const_right(RI(X.lo[None, :], X.hi[None, :]), W).reshape((W.shape[1],))
                else:
                    out = _ri_matmul_const_right(X, W)
            else:
                X = xs[1]
                W = _fr(const(ins[0]))
                if X.lo.ndim == 1:
                    out = _ri_matmul_const_left(W, RI(X.lo[:, None], X.hi[:, None])).reshape((W.shape[0],))
                else:
                    out = _ri_matmul_const_left(W, X)
        elif op in ("Add", "Sub", "Mul", "Div"):
            pos = 0 if xs[0] is not None else 1
            X = xs[pos]
            c = _fr(const(ins[1 - pos]))
            if op == "Add":
                out = RI(X.lo + c, X.hi + c)
            elif op == "Sub":
                out = RI(X.lo - c, X.hi - c) if pos == 0 else RI(c - X.hi, c - X.lo)
            elif op == "Mul":
                out = _ri_scale(X, c)
            else:
                inv = np.vectorize(lambda v: Fraction(1) / v, otypes=[object])(c)
                out = _ri_scale(X, inv)
        elif op == "BatchNormalization":
            X = xs[0]
            scale, bias, mean, var = (_fr(const(i)).reshape(-1) for i in ins[1:5])
            eps = Fraction(float(np.float32(at.get("epsilon", 1e-5))))
            C = X.shape[1]
            bshape = [1, C] + [1] * (X.lo.ndim - 2)
            xl = X.lo - mean.reshape(bshape)
            xh = X.hi - mean.reshape(bshape)
            slo, shi = [], []
            for c in range(C):
                rl, rh = _sqrt_bracket(var[c] + eps)
                a, b = scale[c] / rh, scale[c] / rl
                slo.append(min(a, b))
                shi.append(max(a, b))
            slo = np.array(slo, dtype=object).reshape(bshape)
            shi = np.array(shi, dtype=object).reshape(bshape)
            Y = _ri_scale_interval(RI(xl, xh), slo, shi)
            out = RI(Y.lo + bias.reshape(bshape), Y.hi + bias.reshape(bshape))
        elif op == "Relu":
            X = xs[0]
            z = Fraction(0)
            out = RI(np.where(X.lo > 0, X.lo, z), np.where(X.hi > 0, X.hi, z))
        elif op == "LeakyRelu":
            X = xs[0]
            a = Fraction(float(np.float32(at.get("alpha", 0.01))))
            out = RI(np.where(X.lo >= 0, X.lo, X.lo * a), np.where(X.hi >= 0, X.hi, X.hi * a))
        elif op in ("Tanh", "Sigmoid"):
            X = xs[0]
            out = _ri_smooth(X, op, prec)
        elif op == "Flatten":
            X = xs[0]
            axis = at.get("axis", 1)
            axis = axis if axis >= 0 else X.lo.ndim + axis
            out = X.reshape((int(np.prod(X.shape[:axis])), int(np.prod(X.shape[axis:]))))
        elif op == "Reshape":
            X = xs[0]
            target = [int(t) for t in const(ins[1])]
            allowzero = at.get("allowzero", 0)
            if not allowzero:
                target = [X.shape[i] if t == 0 else t for i, t in enumerate(target)]
            out = X.reshape(target)
        elif op in ("Squeeze", "Unsqueeze"):
            X = xs[0]
            axes = at.get("axes", None)
            if axes is None and len(ins) > 1 and ins[1]:
                axes = [int(a) for a in const(ins[1])]
            if op == "Squeeze":
                if axes is None:
                    out = X.reshape(tuple(s for s in X.shape if s != 1))
                else:
                    axes = [a if a >= 0 else a + X.lo.ndim for a in axes]
                    out = X.reshape(tuple(s for i, s in enumerate(X.shape) if i not in axes))
            else:
                r = X.lo.ndim + len(axes)
                axes = sorted(a if a >= 0 else a + r for a in axes)
                shp = list(X.shape)
                for a in axes:
                    shp.insert(a, 1)
                out = X.reshape(tuple(shp))
        elif op in ("Identity", "Dropout"):
            out = xs[0]
        else:
            raise ValueError(f"judge: unsupported op {op}")
        env[node.output[0]] = track(out)
    res = env[g.output[0].name]
    return res, mag[0]


def random_onnx(rng, opset, tmpdir, cid):
    """A random chain graph; returns (path, model, input shape, description) or None."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    r = rng.random()
    f64 = r < 0.25
    f16 = 0.25 <= r < 0.32
    dt = np.float64 if f64 else (np.float16 if f16 else np.float32)
    TP = TensorProto.DOUBLE if f64 else (TensorProto.FLOAT16 if f16 else TensorProto.FLOAT)
    d = int(rng.integers(1, 6))
    in_shape = [1, d] if rng.random() < 0.8 else [d]
    shape = list(in_shape)
    nodes, inits = [], []
    cur = "x"
    counter = [0]
    desc = []

    def fresh(p="t"):
        counter[0] += 1
        return f"{p}{counter[0]}"

    def init(arr, p="c"):
        n = fresh(p)
        if rng.random() < 0.2:  # a Constant node instead of an initializer
            nodes.append(helper.make_node("Constant", [], [n], name=f"k{len(nodes)}",
                                          value=numpy_helper.from_array(np.asarray(arr), n + "_v")))
        else:
            inits.append(numpy_helper.from_array(np.asarray(arr), n))
        return n

    def weight(m, k):
        W = rng.normal(size=(m, k))
        if f64 and rng.random() < 0.3:
            W = W * 10.0 ** rng.uniform(-150, 150)
        if rng.random() < 0.2:
            W = np.round(W * 3) / 3
        return W.astype(dt)

    def emit(op, ins, **attrs):
        nonlocal cur
        out = fresh()
        nodes.append(helper.make_node(op, ins, [out], name=f"n{len(nodes)}", **attrs))
        cur = out
        desc.append(op + ("" if not attrs else str({k: v for k, v in attrs.items() if k != "value"})))
        return out

    def to_row():
        """Make the running tensor [1, size]."""
        nonlocal shape
        size = int(np.prod(shape))
        if shape != [1, size]:
            emit("Reshape", [cur, init(np.array([1, size], dtype=np.int64), "s")])
            shape = [1, size]

    n_ops = int(rng.integers(1, 9))
    for _ in range(n_ops):
        size = int(np.prod(shape))
        op = str(rng.choice(["Gemm", "Gemm", "MatMul", "MatMulL", "GemmL", "Add", "Sub", "Mul", "Div", "BN",
                             "Relu", "LeakyRelu", "Tanh", "Sigmoid", "Flatten", "Reshape", "Squeeze",
                             "Identity", "Dropout"]))
        if op == "Gemm" and rng.random() < 0.2:  # x as A with transA: x of shape [k, 1]
            if shape != [size, 1]:
                emit("Reshape", [cur, init(np.array([size, 1], dtype=np.int64), "s")])
            m = int(rng.integers(1, 7))
            ins = [cur, init(weight(m, size).T.copy(), "W")]
            if opset < 11 or rng.random() < 0.5:
                ins.append(init(rng.normal(size=(m,)).astype(dt), "C"))
            emit("Gemm", ins, transA=1)
            shape = [1, m]
        elif op == "Gemm":
            to_row()
            m = int(rng.integers(1, 7))
            tb = int(rng.random() < 0.5)
            W = weight(m, size)
            B = W if tb else W.T
            attrs = {}
            if rng.random() < 0.4:
                attrs["alpha"] = float(rng.choice([0.5, -1.5, 1.7, 0.1]))
            if rng.random() < 0.3:
                attrs["beta"] = float(rng.choice([0.5, -2.0, 0.3]))
            if tb:
                attrs["transB"] = 1
            ins = [cur, init(B, "W")]
            cshape = rng.choice(["m", "1m", "1", "none"])
            if cshape == "none" and opset < 11:
                cshape = "m"
            if cshape != "none":
                C = rng.normal(size={"m": (m,), "1m": (1, m), "1": (1,)}[str(cshape)]).astype(dt)
                ins.append(init(C, "C"))
            emit("Gemm", ins, **attrs)
            shape = [1, m]
        elif op == "GemmL":  # Gemm(A, x): x as the B operand, [k, 1] (or [1, k] with transB)
            m = int(rng.integers(1, 7))
            tb = int(rng.random() < 0.5)
            target = [1, size] if tb else [size, 1]
            if shape != target:
                emit("Reshape", [cur, init(np.array(target, dtype=np.int64), "s")])
            ta = int(rng.random() < 0.5)
            A = weight(m, size)
            attrs = {"transA": ta} if ta else {}
            if tb:
                attrs["transB"] = 1
            if rng.random() < 0.3:
                attrs["alpha"] = 0.5
            ins = [init(A.T.copy() if ta else A, "A"), cur]
            if opset < 11 or rng.random() < 0.5:
                ins.append(init(rng.normal(size=(m, 1)).astype(dt), "C"))
            emit("Gemm", ins, **attrs)
            shape = [m, 1]
        elif op == "MatMul":
            if len(shape) == 1 or shape[0] != 1:
                to_row()
            m = int(rng.integers(1, 7))
            emit("MatMul", [cur, init(weight(size, m).reshape(size, m), "W")])
            shape = shape[:-1] + [m]
        elif op == "MatMulL":  # W @ x with x [k, 1] or [k]
            target = [size, 1] if rng.random() < 0.6 else [size]
            if shape != target:
                emit("Reshape", [cur, init(np.array(target, dtype=np.int64), "s")])
            m = int(rng.integers(1, 7))
            emit("MatMul", [init(weight(m, size), "W"), cur])
            shape = [m, 1] if len(target) == 2 else [m]
        elif op in ("Add", "Sub", "Mul", "Div"):
            choice = rng.random()
            if choice < 0.5:
                cs = list(shape)
            elif choice < 0.8:
                cs = [shape[-1]]
            else:
                cs = [1]
            c = rng.normal(size=cs).astype(dt)
            if op == "Div":
                c = np.where(np.abs(c) < 0.1, 3.0, c).astype(dt)
                if rng.random() < 0.5:
                    c = np.full(cs, 3.0, dtype=dt)
            if op == "Mul" and rng.random() < 0.2:
                c = np.full(cs, 0.1, dtype=dt)
            cname = init(c)
            ins = [cur, cname] if (op == "Div" or rng.random() < 0.5) else [cname, cur]
            emit(op, ins)
        elif op == "BN":
            layout = str(rng.choice(["1C", "NC", "1CH", "NCH"]))
            if layout == "1C":
                target = [1, size]
            elif layout == "NC":
                divs = [n for n in range(2, size + 1) if size % n == 0]
                if not divs:
                    target = [1, size]
                else:
                    nb = int(rng.choice(divs))
                    target = [nb, size // nb]
            elif layout == "1CH":
                divs = [n for n in range(1, size + 1) if size % n == 0]
                c = int(rng.choice(divs))
                target = [1, c, size // c]
            else:
                divs = [(n, c) for n in range(1, size + 1) for c in range(1, size + 1) if size % (n * c) == 0]
                n_, c = divs[int(rng.integers(len(divs)))]
                target = [n_, c, size // (n_ * c)]
            if shape != target:
                emit("Reshape", [cur, init(np.array(target, dtype=np.int64), "s")])
                shape = target
            C = shape[1]
            ins = [cur, init(rng.normal(size=C).astype(dt), "sc"), init(rng.normal(size=C).astype(dt), "bi"),
                   init(rng.normal(size=C).astype(dt), "mu"), init(rng.uniform(0.1, 3, size=C).astype(dt), "var")]
            attrs = {} if rng.random() < 0.5 else {"epsilon": float(rng.choice([1e-3, 1e-5, 0.1]))}
            emit("BatchNormalization", ins, **attrs)
        elif op == "Relu" or op == "Tanh" or op == "Sigmoid":
            emit(op, [cur])
        elif op == "LeakyRelu":
            attrs = {} if rng.random() < 0.4 else {"alpha": float(rng.choice([0.1, 0.2, 0.01, 0.5, 1.5]))}
            emit("LeakyRelu", [cur], **attrs)
        elif op == "Flatten":
            axis = int(rng.integers(0, len(shape) + 1)) if len(shape) else 0
            if 0 < axis < len(shape) and rng.random() < 0.3 and opset >= 11:
                emit("Flatten", [cur], axis=axis - len(shape))  # a negative axis
            else:
                emit("Flatten", [cur], axis=axis)
            shape = [int(np.prod(shape[:axis])), int(np.prod(shape[axis:]))]
        elif op == "Reshape":
            opts = [[size], [1, size], [size, 1], [1, 1, size], [-1], [1, -1]]
            if len(shape) >= 1 and opset >= 5:
                opts.append([0] + [-1] if len(shape) >= 2 else [-1])
            target = opts[int(rng.integers(len(opts)))]
            emit("Reshape", [cur, init(np.array(target, dtype=np.int64), "s")])
            t = [shape[i] if v == 0 else v for i, v in enumerate(target)]
            shape = list(np.empty(shape).reshape(t).shape)
        elif op == "Squeeze":
            ones = [i for i, s in enumerate(shape) if s == 1]
            if not ones:
                if len(shape) < 4:  # unsqueeze instead
                    ax = int(rng.integers(0, len(shape) + 1))
                    if opset >= 13:
                        emit("Unsqueeze", [cur, init(np.array([ax], dtype=np.int64), "ax")])
                    else:
                        emit("Unsqueeze", [cur], axes=[ax])
                    shape = shape[:ax] + [1] + shape[ax:]
                continue
            ax = int(rng.choice(ones))
            if len(shape) == 1:
                continue
            if len(ones) < len(shape) and rng.random() < 0.3:  # no axes: every dimension of size 1
                emit("Squeeze", [cur])
                shape = [s_ for s_ in shape if s_ != 1]
                continue
            if rng.random() < 0.3:
                ax_arg = ax - len(shape)  # a negative axis
            else:
                ax_arg = ax
            if opset >= 13:
                emit("Squeeze", [cur, init(np.array([ax_arg], dtype=np.int64), "ax")])
            else:
                emit("Squeeze", [cur], axes=[ax_arg])
            shape = shape[:ax] + shape[ax + 1:]
        elif op == "Identity":
            emit("Identity", [cur])
        elif op == "Dropout":
            if opset >= 12 and rng.random() < 0.5:
                emit("Dropout", [cur, init(np.array(0.3, dtype=dt), "r")])
            elif opset < 12 and rng.random() < 0.5:
                emit("Dropout", [cur], ratio=0.3)
            else:
                emit("Dropout", [cur])
    if not nodes:
        emit("Identity", [cur])
    out_shape = shape
    graph = helper.make_graph(
        nodes, "g", [helper.make_tensor_value_info("x", TP, in_shape)],
        [helper.make_tensor_value_info(cur, TP, out_shape)], initializer=inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", opset)])
    model.ir_version = min(model.ir_version, 8)
    try:
        onnx.checker.check_model(model, full_check=True)
    except Exception:
        return None
    path = os.path.join(tmpdir, f"{cid}.onnx")
    onnx.save(model, path)
    return path, model, in_shape, desc, dt


def _onnx_fused_model(rng, tmpdir, cid):
    """Several Gemm / MatMul / Add nodes in a row (fused by the loader), float64, extreme magnitudes."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    d = int(rng.integers(1, 5))
    nodes, inits = [], []
    cur, size = "x", d
    regime = str(rng.choice(["extreme", "chain", "normal", "subnormal"]))
    run = int(rng.integers(2, 6))
    for i in range(run):
        m = int(rng.integers(1, 6))
        if regime == "normal":
            W = rng.normal(size=(m, size))
            W = np.round(W * 3) / 3 if rng.random() < 0.5 else W
            b = rng.normal(size=m)
        else:
            W, b = random_weights(rng, regime, m, size, i, run)
        kind = rng.choice(["Gemm", "MatMul+Add", "MatMul"])
        out = f"h{i}"
        if kind == "Gemm":
            inits += [numpy_helper.from_array(W, f"W{i}"), numpy_helper.from_array(b, f"b{i}")]
            nodes.append(helper.make_node("Gemm", [cur, f"W{i}", f"b{i}"], [out], transB=1))
        else:
            inits.append(numpy_helper.from_array(np.ascontiguousarray(W.T), f"W{i}"))
            if kind == "MatMul":
                nodes.append(helper.make_node("MatMul", [cur, f"W{i}"], [out]))
            else:
                inits.append(numpy_helper.from_array(b, f"b{i}"))
                nodes.append(helper.make_node("MatMul", [cur, f"W{i}"], [f"m{i}"]))
                nodes.append(helper.make_node("Add", [f"m{i}", f"b{i}"], [out]))
        cur, size = out, m
        if rng.random() < 0.25 and i < run - 1:
            nodes.append(helper.make_node(str(rng.choice(["Relu", "Tanh"])), [cur], [f"a{i}"]))
            cur = f"a{i}"
    graph = helper.make_graph(nodes, "g", [helper.make_tensor_value_info("x", TensorProto.DOUBLE, [1, d])],
                              [helper.make_tensor_value_info(cur, TensorProto.DOUBLE, [1, size])],
                              initializer=inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = min(model.ir_version, 8)
    path = os.path.join(tmpdir, f"{cid}.onnx")
    onnx.save(model, path)
    return path, model, [1, d], [n.op_type for n in nodes], np.float64


def case_onnx(case):
    import onnxruntime as ort

    rng = case.rng
    tmpdir = case.opts["tmpdir"]
    opset = int(rng.choice([9, 11, 13, 17]))
    fused = rng.random() < 0.25
    built = _onnx_fused_model(rng, tmpdir, case.id) if fused else None
    tries = 0
    while built is None and tries < 20:
        built = random_onnx(rng, opset, tmpdir, case.id)
        tries += 1
    if built is None:
        case.add("skipped", "could not generate a valid graph")
        return
    path, model, in_shape, desc, dt = built
    case.info.update(opset=13 if fused else opset, ops=desc, dtype=np.dtype(dt).name)
    try:
        so = ort.SessionOptions()
        so.log_severity_level = 4
        so.intra_op_num_threads = 1
        so.inter_op_num_threads = 1
        sess = ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])
    except Exception as e:  # an op or type onnxruntime lacks (LeakyRelu in double): exact judge only
        case.add("skipped", f"onnxruntime cannot run it (exact judge only): {str(e)[:100]}")
        sess = None
    if sess is not None:
        try:
            sess.run(None, {"x": np.zeros(in_shape, dtype=dt)})
        except Exception as e:
            case.add("skipped", f"invalid graph (onnxruntime rejects it): {str(e)[:100]}")
            return
    try:
        from nnverify.errors import ModelError
    except ImportError:  # pragma: no cover
        ModelError = NNVerifyError
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            net = nnverify.load_model(path)
    except ModelError as e:
        case.add("refused", f"load_model: ModelError: {str(e)[:200]}")
        return
    except NNVerifyError as e:
        case.add("refused", f"load_model: {type(e).__name__}: {str(e)[:200]}")
        return
    except Exception as e:
        case.add("crash", f"load_model: {type(e).__name__}: {str(e)[:200]}")
        return
    d = int(np.prod(in_shape))
    # weights far from 1: float evaluations underflow / overflow where the exact one does not, so the
    # float parity checks are skipped and only the exact bounds are judged
    from onnx import numpy_helper

    mags = [np.abs(numpy_helper.to_array(t).astype(np.float64)) for t in model.graph.initializer
            if numpy_helper.to_array(t).dtype.kind == "f"]
    extreme = any(np.any((m > 1e30) | ((m < 1e-30) & (m > 0))) for m in mags)
    n_pts = case.opts["onnx_pts"]
    scale = float(rng.choice([1.0, 1.0, 5.0, 0.01]))
    X = (rng.normal(size=(n_pts, d)) * scale).astype(dt).astype(np.float64)
    X[0] = 0.0
    if net.n_inputs != d:
        case.unsound(f"loaded net takes {net.n_inputs} inputs, the graph {d} ({desc})")
        return
    for i in range(n_pts):
        x = X[i]
        exact, mag = onnx_exact(model, x)
        try:
            if sess is None:
                raise RuntimeError("no session")
            y_ort = sess.run(None, {"x": x.astype(dt).reshape(in_shape)})[0].astype(np.float64).reshape(-1)
        except Exception as e:
            if sess is not None:
                case.add("skipped", f"onnxruntime failed: {str(e)[:100]}")
            y_ort = np.array([ff((a + b) / 2) for a, b in zip(exact.lo.reshape(-1), exact.hi.reshape(-1))])
        if net.n_outputs != y_ort.size:
            case.unsound(f"loaded net has {net.n_outputs} outputs, onnxruntime gives {y_ort.size} ({desc})")
            return
        ex_mid = np.array([ff((a + b) / 2) for a, b in zip(exact.lo.reshape(-1), exact.hi.reshape(-1))])
        y_nv = case.call("net(x)", net, x)
        if y_nv is None:
            return
        y_nv = np.asarray(y_nv, dtype=np.float64).reshape(-1)
        finite = np.isfinite(y_ort) & np.isfinite(ex_mid) & (np.abs(ex_mid) < 1e30) & (mag < 1e30) & (not extreme)
        if dt == np.float16:
            tol = 4e-3 * np.abs(y_ort) + 8e-3 * max(1.0, mag)
        elif dt == np.float32:
            tol = 1e-5 * np.abs(y_ort) + 2e-5 * max(1.0, mag)
        else:
            tol = 1e-9 * np.abs(y_ort) + 1e-9 * max(1e-300, mag)
        judge_ok = np.all(np.abs(y_ort - ex_mid)[finite] <= tol[finite])
        bad = finite & (np.abs(y_nv - y_ort) > tol)
        if np.any(bad):
            j = int(np.flatnonzero(bad)[0])
            note = "" if judge_ok else " (the exact judge disagrees with onnxruntime too)"
            case.unsound(f"forward differs from onnxruntime at output {j}: nnverify {y_nv[j]!r}, onnxruntime "
                         f"{y_ort[j]!r}, exact ~{ex_mid[j]!r}; x={fmt(x)} ops={desc}{note}")
            return
        if not judge_ok:
            j = int(np.flatnonzero(finite & (np.abs(y_ort - ex_mid) > tol))[0])
            case.add("harness", f"exact ONNX judge differs from onnxruntime at output {j}: judge {ex_mid[j]!r}, "
                                f"onnxruntime {y_ort[j]!r} ops={desc}")
            return
        for m in ("interval", "linear", "crown"):
            res = case.call(f"bounds[{m}] point", nnverify.compute_bounds, net, x, x, method=m)
            if res is None:
                continue
            blo, bhi = np.asarray(res.lower).reshape(-1), np.asarray(res.upper).reshape(-1)
            if np.any(np.isnan(blo)) or np.any(np.isnan(bhi)):
                case.unsound(f"bounds[{m}] of a point: NaN; x={fmt(x)} ops={desc}")
                break
            for j in range(blo.size):
                lo_e, hi_e = exact.lo.reshape(-1)[j], exact.hi.reshape(-1)[j]
                if (blo[j] == math.inf or (blo[j] != -math.inf and f2q(blo[j]) > hi_e)) or \
                        (bhi[j] == -math.inf or (bhi[j] != math.inf and f2q(bhi[j]) < lo_e)):
                    case.unsound(f"bounds[{m}] of the point x={fmt(x)}: output {j} in [{blo[j]!r}, {bhi[j]!r}] "
                                 f"but the exact ONNX value is ~{ff(lo_e)!r}; ops={desc}")
                    return
                if (blo[j] != -math.inf and f2q(blo[j]) > lo_e) or (bhi[j] != math.inf and f2q(bhi[j]) < hi_e):
                    exact2, _ = onnx_exact(model, x, prec=1000)
                    lo2, hi2 = exact2.lo.reshape(-1)[j], exact2.hi.reshape(-1)[j]
                    if f2q(blo[j]) > hi2 or f2q(bhi[j]) < lo2:
                        case.unsound(f"bounds[{m}] of the point x={fmt(x)}: output {j} in [{blo[j]!r}, "
                                     f"{bhi[j]!r}] but the exact ONNX value is ~{ff(lo2)!r}; ops={desc}")
                        return
                    if f2q(blo[j]) > lo2 or f2q(bhi[j]) < hi2:
                        case.add("inconclusive", f"bounds[{m}] point: the enclosure of the exact value is too wide")


# ---------------------------------------------------------------------------------------------------
# a trailing tanh / sigmoid folded into the property (nnverify.search.fold)
# ---------------------------------------------------------------------------------------------------

_IMAGE = {"tanh": (Fraction(-1), Fraction(1)), "sigmoid": (Fraction(0), Fraction(1))}
# coefficients of one-output thresholds a y_j <= b: signs, non-powers of two, extreme magnitudes
_FOLD_COEFS = (1.0, 1.0, -1.0, -1.0, 3.0, -3.0, 0.1, -7.0, 1e300, -1e300, 1e-300, -1e-300, 5e-324, -1e-310,
               2.0 ** -1060, 1.7976931348623157e308)


def _mpf_q(tup) -> Fraction:
    sign, man, exp, _ = tup
    v = Fraction(man) * Fraction(2) ** exp
    return -v if sign else v


def _f_at(kind, q: Fraction):
    """Fractions ``(lo, hi)`` enclosing tanh(q) / sigmoid(q) for a dyadic rational ``q`` (a float or
    a sum of floats), rigorously (:func:`_smooth_point`)."""
    den = q.denominator
    if den & (den - 1):
        raise ValueError("not dyadic")
    lo, hi = _smooth_point(kind, q.numerator, -(den.bit_length() - 1), PREC)
    return _mpf_q(lo), _mpf_q(hi)


def _edge_threshold(rng, kind):
    """A threshold at or next to the ends of the activation's image, at its centre, or subnormal."""
    if kind == "tanh":
        cands = [1 - 2.0 ** -53, 1 - 2.0 ** -52, 1 - 2.0 ** -45, 1 - 1e-12, -1 + 2.0 ** -53, -1 + 2.0 ** -45,
                 -1 + 1e-12, 0.0, -0.0, 5e-324, -5e-324, 1e-310, 2.0 ** -1022, 1e-300, -1e-300, 1.0, -1.0, 1.5]
    else:
        cands = [1 - 2.0 ** -53, 1 - 2.0 ** -52, 1 - 2.0 ** -45, 1 - 1e-12, 5e-324, 1e-310, 2.0 ** -1022,
                 2.0 ** -1021, 1e-300, 1e-200, 0.5, 0.0, 1.0, -0.5]
    return float(rng.choice(cands))


def fold_condition(rng, n_out, ys, kind, foldable_only=False):
    """A condition on the outputs of a network ending in ``kind``: thresholds (one-sided, ranges, one
    output with any coefficient, at the image's ends, at a float output), comparisons (also scaled),
    and, unless ``foldable_only``, rows the fold must leave alone. Sometimes two of them combined."""
    def one():
        kinds = ["below", "above", "range", "linear1", "linear1", "edge"]
        kinds += ["greater", "argmax", "notargmax", "cmp"] if n_out >= 2 else []
        kinds += ["other"] if not foldable_only and n_out >= 2 else []
        k = str(rng.choice(kinds))
        j = int(rng.integers(n_out))
        col = ys[:, j]
        if k == "below":
            return InRange(j, None, _quantile(col, float(rng.uniform(0.2, 0.95)))), k
        if k == "above":
            return InRange(j, _quantile(col, float(rng.uniform(0.05, 0.8))), None), k
        if k == "range":
            return InRange(j, _quantile(col, 0.1), _quantile(col, 0.9)), k
        if k == "edge":
            t = _edge_threshold(rng, kind)
            return (InRange(j, None, t) if rng.random() < 0.5 else InRange(j, t, None)), k
        if k == "linear1":
            c = float(rng.choice(_FOLD_COEFS))
            t = _quantile(col, float(rng.uniform(0.0, 1.0))) if rng.random() < 0.8 else _edge_threshold(rng, kind)
            with np.errstate(all="ignore"):
                b = c * t
            if not np.isfinite(b):
                c, b = 1.0, t
            a = np.zeros(n_out)
            a[j] = c
            return Linear(tuple(float(x) for x in a), float(b)), k
        i = int(rng.choice([x for x in range(n_out) if x != j])) if n_out >= 2 else j
        if k == "greater":
            return Greater(j, i), k
        if k == "argmax":
            return Argmax(j), k
        if k == "notargmax":
            return NotArgmax(j), k
        a = np.zeros(n_out)
        if k == "cmp":  # c (y_j - y_i) > 0, unsafe c y_j - c y_i <= 0
            c = float(rng.choice(_FOLD_COEFS))
            a[j], a[i] = c, -c
            return Linear(tuple(float(x) for x in a), 0.0), k
        # other: unequal weights or a nonzero right-hand side (left to the relaxation)
        a[j], a[i] = 1.0, -float(rng.choice([1.0, 2.0, 0.5]))
        return Linear(tuple(float(x) for x in a), 0.0 if a[i] != -1.0 else 1e-3), k
    c, k = one()
    r = rng.random()
    if r < 0.2:
        c2, k2 = one()
        return All((c, c2)), f"{k}+all+{k2}"
    if r < 0.35:
        c2, k2 = one()
        return Any((c, c2)), f"{k}+any+{k2}"
    return c, k


def _inverse_bracket(kind, T: Fraction):
    """Floats ``lo < f^-1(T) < hi`` (T inside the image), from 80-digit arithmetic, two ulps outward."""
    import mpmath

    with mpmath.workdps(80):
        t = mpmath.mpf(T.numerator) / T.denominator
        th = mpmath.atanh(t) if kind == "tanh" else mpmath.log(t / (1 - t))
        f = float(th)
    lo, hi = f, f
    for _ in range(2):
        lo, hi = float(np.nextafter(lo, -np.inf)), float(np.nextafter(hi, np.inf))
    return lo, hi


def z_sets(prop, kind, m, tight):
    """The unsafe set of ``prop`` restated exactly on the pre-activations of the trailing ``kind``, as
    [(A, b, strict)] with float right-hand sides: ``tight`` inside the true unsafe set, else around it.
    None when a row has another shape (two outputs with other weights, three outputs ...)."""
    low, high = _IMAGE[kind]
    out = []
    for A, b, strict in unsafe_sets(prop):
        rows, rhs, stricts, keep = [], [], [], True
        for a, bv, s in zip(A, b, strict):
            nz = np.flatnonzero(a)
            if nz.size == 0:
                continue  # constant rows are decided by the property itself
            if nz.size == 2 and bv == 0 and a[nz[0]] == -a[nz[1]]:  # exact on z, strict or not
                rows.append(a.copy())
                rhs.append(0.0)
                stricts.append(bool(s))
                continue
            if nz.size != 1:
                return None
            j, c = int(nz[0]), float(a[nz[0]])
            T = f2q(bv) / f2q(c)
            row = np.zeros(m)
            if c > 0:  # unsafe f(z_j) <= T (or <)
                if T >= high:
                    continue  # always
                if T <= low:
                    keep = False  # never
                    break
                lo, hi = _inverse_bracket(kind, T)
                row[j] = 1.0
                rows.append(row)
                rhs.append(lo if tight else hi)  # strictly inside / outside: closed either way
                stricts.append(False)
            else:  # unsafe f(z_j) >= T (or >)
                if T <= low:
                    continue
                if T >= high:
                    keep = False
                    break
                lo, hi = _inverse_bracket(kind, T)
                row[j] = -1.0
                rows.append(row)
                rhs.append(-hi if tight else -lo)
                stricts.append(False)
        if keep:
            A2 = np.array(rows, dtype=np.float64).reshape(-1, m)
            out.append((A2, np.array(rhs, dtype=np.float64), np.array(stricts, dtype=bool)))
    return out


def judge_fold_rows(case, net, prop, kind):
    """The rows ``nnverify.search.fold`` writes: where a threshold row's margin is <= 0 the original row
    holds, where it exceeds its slack the original row fails, exactly (enclosures at 200 bits)."""
    try:
        from nnverify.search.fold import fold
    except ImportError:
        return None
    folded = case.call("fold", fold, net, prop)
    if folded is None:
        return None
    case.info["folded"] = folded.activation
    k = 0
    for p, q in zip(prop.unsafe, folded.unsafe):
        if q.A.shape != p.A.shape:
            case.unsound(f"fold: an alternative of {p.A.shape[0]} rows became {q.A.shape[0]}")
            return folded
        for a, bv, a2, b2 in zip(p.A, p.b, q.A, q.b):
            slack = float(folded.slack[k])
            k += 1
            nz = np.flatnonzero(a)
            if not (slack >= 0 and np.isfinite(slack)):
                case.unsound(f"fold: slack {slack!r} for row {fmt(a)} <= {bv!r}")
                continue
            if nz.size != 1:
                if not (np.array_equal(a, a2) and bv == b2 and slack == 0.0):
                    case.unsound(f"fold: row {fmt(a)} <= {bv!r} became {fmt(a2)} <= {b2!r} (slack {slack!r})")
                continue
            j, c = int(nz[0]), float(a[nz[0]])
            T = f2q(bv) / f2q(c)
            if np.flatnonzero(a2).tolist() != [j] or abs(float(a2[j])) != 1.0 or np.sign(a2[j]) != np.sign(c):
                case.unsound(f"fold: threshold row {fmt(a)} <= {bv!r} became {fmt(a2)} <= {b2!r}")
                continue
            # margin m = a2_j z - b2; unsafe side m <= 0, excluded side m > slack
            if a2[j] > 0:  # f(z) <= T unsafe: f(b2) <= T, f(b2 + slack) >= T
                edge_in, edge_out = f2q(b2), f2q(b2) + f2q(slack)
                hold_in = _f_at(kind, edge_in)[1] <= T if abs(edge_in) < 2 ** 40 else None
                hold_out = _f_at(kind, edge_out)[0] >= T if abs(edge_out) < 2 ** 40 else None
            else:  # -z - b2 <= 0 i.e. z >= -b2 unsafe (f(z) >= T): f(-b2) >= T, f(-b2 - slack) <= T
                edge_in, edge_out = -f2q(b2), -f2q(b2) - f2q(slack)
                hold_in = _f_at(kind, edge_in)[0] >= T if abs(edge_in) < 2 ** 40 else None
                hold_out = _f_at(kind, edge_out)[1] <= T if abs(edge_out) < 2 ** 40 else None
            if hold_in is False or hold_out is False:
                case.unsound(f"fold: threshold row {fmt(a)} <= {bv!r} (t = {float(T)!r}) became {fmt(a2)} <= "
                             f"{b2!r} with slack {slack!r}: {'the violation side' if hold_in is False else 'the safe side'}"
                             f" is not certified ({kind})")
    return folded


def judge_fold_boxes(case, net, enet, prop, los, his, n_boxes=6):
    """Verdicts of ``CompiledProperty.classify`` (every method) and the parts ``proved_fractions`` gives
    (crown's affine bounds, less the slack) on random sub-boxes, against exact points."""
    try:
        from nnverify.search.compiled import CompiledProperty
        from nnverify.search.partial import proved_fractions
    except ImportError:
        return
    B = _bounds_module()
    cp = case.call("CompiledProperty.of", CompiledProperty.of, net, prop)
    if cp is None or cp.layers is None or cp.trivial is not None:
        return
    rng = case.rng
    sets = unsafe_sets(prop)
    for _ in range(n_boxes):
        bi = int(rng.integers(los.shape[0]))
        lo, hi = los[bi], his[bi]
        a = lo + rng.random(lo.size) * (hi - lo)
        b = lo + rng.random(lo.size) * (hi - lo)
        if rng.random() < 0.3:  # a small box around a point
            r = (hi - lo) * float(rng.choice([1e-3, 1e-8, 0.0]))
            slo, shi = np.clip(a - r, lo, hi), np.clip(a + r, lo, hi)
        else:
            slo, shi = np.clip(np.minimum(a, b), lo, hi), np.clip(np.maximum(a, b), lo, hi)
        X = corners_faces(rng, slo, shi, k_random=case.opts["pts"] * 2, k_faces=case.opts["pts"])
        cls = None
        for name, fn in B.METHODS.items():
            res = case.call(f"bounds[{name}] of the folded margins", fn, cp.layers, slo[None], shi[None], keep=True)
            if res is None:
                continue
            safe, viol = cp.classify(res.lower, res.upper)
            if safe[0] or viol[0]:
                cls = judge_points(enet, sets, X) if cls is None else cls
                want = 1 if safe[0] else -1
                bad = np.flatnonzero(cls == want)
                if bad.size:
                    case.unsound(f"folded classify[{name}] ({cp.folded}): box [{fmt(slo)}, {fmt(shi)}] proved "
                                 f"{'safe' if safe[0] else 'violated'}, but x={fmt(X[bad[0]])} "
                                 f"{'violates' if safe[0] else 'satisfies the property'} exactly")
            if res.affine_lower is not None and np.any(shi > slo):
                ps, pv = proved_fractions(cp.excluding(res.affine_lower), res.affine_upper, cp.groups,
                                          slo[None], shi[None])
                if ps[0] > 0 or pv[0] > 0:
                    dims = np.flatnonzero(shi > slo)
                    if not _mc_ok(Property("s", (Box(slo, shi),), prop.unsafe), dims):
                        continue
                    n = case.opts["mc_smooth"]
                    U = slo + rng.random((n, slo.size)) * (shi - slo)
                    U = np.clip(U, slo, shi)
                    c2 = judge_points(enet, sets, U)
                    msg = binom_reject(int(np.sum(c2 == 1)), int(np.sum(c2 >= 0)), n, float(pv[0]), 1 - float(ps[0]))
                    if msg:
                        case.unsound(f"folded proved parts[{name}] ({cp.folded}) of [{fmt(slo)}, {fmt(shi)}]: "
                                     f"safe {ps[0]!r}, violated {pv[0]!r}: {msg}")


def _fold_net(rng, d, n_out, kind, regime, hidden):
    if rng.random() < 0.15:  # Dense + activation only
        W, b = random_weights(rng, "normal" if regime in ("cancel", "ties", "overflow") else regime, n_out, d, 0, 1)
        return [("dense", W, b), (kind,)]
    acts = None if hidden == "mixed" else [hidden]
    specs = random_mlp(rng, d, n_out, regime, acts=acts, max_width=10, max_depth=3, final_act=False)
    if hidden == "mixed":
        specs = [s if s[0] not in ("leaky",) else ("relu",) for s in specs]
    return specs + [(kind,)]


def _restrict(rng, prop):
    """Sometimes the same rows with strictness drawn at random (as VNN-LIB's ``<`` and ``<=`` give)."""
    if rng.random() >= 0.2:
        return prop, False
    from nnverify.spec import Polytope

    polys = tuple(Polytope(p.A, p.b, rng.random(p.b.size) < 0.5) for p in prop.unsafe)
    return Property(prop.name, prop.domain, polys), True


def case_fold(case):
    """Networks ending in tanh / sigmoid with thresholds, comparisons and both: the fold's rows judged
    exactly, verdicts and proved parts of sub-boxes against exact points, and one verification."""
    rng = case.rng
    kind = str(rng.choice(["tanh", "sigmoid"]))
    d = int(rng.integers(1, 5))
    n_out = int(rng.integers(1, 4))
    regime = str(rng.choice(["normal", "normal", "normal", "integer", "ties", "cancel", "extreme"]))
    if regime == "ties":
        n_out = max(n_out, 2)
    hidden = str(rng.choice(["relu", "relu", "leaky", "tanh", "sigmoid", "mixed"]))
    specs = _fold_net(rng, d, n_out, kind, regime, hidden)
    enet = ExactNet(specs)
    layers = to_layers(specs)
    net = case.call("Network(layers)", Network, layers)
    if net is None:
        return
    box_regime = str(rng.choice(["ordinary", "ordinary", "ordinary", "tiny", "degenerate", "point", "huge"]))
    boxes = _domain(rng, d, box_regime)
    los = np.array([b[0] for b in boxes])
    his = np.array([b[1] for b in boxes])
    ys, X = _sample_outputs(layers, los, his, rng)
    cond, ckind = fold_condition(rng, n_out, ys, kind)
    if rng.random() < 0.15:  # a threshold at the float output of a point, over a tiny box or the point
        i = int(rng.integers(X.shape[0]))
        x0 = np.clip(X[i], los.min(axis=0), his.max(axis=0))
        j = int(rng.integers(n_out))
        t = float(net(x0[None])[0, j])
        t = t if np.isfinite(t) else 0.5
        cond, ckind = (InRange(j, None, t) if rng.random() < 0.5 else InRange(j, t, None)), "tie"
        r = np.abs(x0) * float(rng.choice([0.0, 1e-15, 1e-9]))
        boxes = [(x0 - r, x0 + r)]
        los, his = x0[None] - r, x0[None] + r
    case.info.update(d=d, outputs=n_out, weights=regime, hidden=hidden, act=kind, box=box_regime, condition=ckind,
                     layers=[s[0] for s in specs])
    prop = case.call("Property.of", Property.of, "p", tuple(Box(lo, hi) for lo, hi in boxes), cond, n_out)
    if prop is None:
        return
    prop, case.info["strictness"] = _restrict(rng, prop)
    smooth_inside = any(s[0] in ("tanh", "sigmoid") for s in specs[:-1])
    if not smooth_inside:  # one smooth unit per output: exact samples are cheap enough for a real test
        case.opts = dict(case.opts, mc_smooth=case.opts["mc"])
    folded = judge_fold_rows(case, net, prop, kind)
    judge_fold_boxes(case, net, enet, prop, los, his)
    kw = verify_options(case, relu_only=False)
    relu_inner = all(s[0] in ("dense", "relu") for s in specs[:-1])
    if folded is not None and not np.any(folded.slack) and relu_inner and d <= 3 and rng.random() < 0.3:
        # comparisons only: folded exactly, the MILP decides the boxes left at max_depth
        kw.update(complete=True, max_depth=int(rng.integers(0, 4)), method=str(rng.choice(["interval", "crown"])))
    elif rng.random() < 0.1:
        kw["fold"] = False
    extra = sample_union(rng, los, his, case.opts["verified_pts"], np.flatnonzero(np.any(his - los > 0, axis=0))) \
        if np.any(his - los > 0) else los.copy()
    extra = np.concatenate([extra] + [corners_faces(rng, lo, hi, 2, 4, 8) for lo, hi in boxes])
    judge_verify(case, net, enet, prop, kw, extra_points=extra)


def case_foldexact(case):
    """One-input ReLU / LeakyReLU networks ending in tanh / sigmoid, over unions of intervals, with
    thresholds and comparisons: the exact share of the pre-activations' piecewise-linear analysis,
    the threshold rows at floats just inside and just outside f^-1(t), brackets the true share."""
    rng = case.rng
    kind = str(rng.choice(["tanh", "sigmoid"]))
    n_out = int(rng.integers(1, 4))
    regime = str(rng.choice(["normal", "normal", "integer", "ties", "cancel", "extreme"]))
    if regime == "ties":
        n_out = max(n_out, 2)
    specs = _fold_net(rng, 1, n_out, kind, regime, str(rng.choice(["relu", "leaky"])))
    inner = ExactNet(specs[:-1])
    enet = ExactNet(specs)
    layers = to_layers(specs)
    net = case.call("Network(layers)", Network, layers)
    if net is None:
        return
    k = int(rng.integers(1, 4))
    boxes = _interval_boxes(rng, k)
    los = np.array([b[0] for b in boxes])
    his = np.array([b[1] for b in boxes])
    ys, _ = _sample_outputs(layers, los, his, rng, n=128)
    cond, ckind = fold_condition(rng, n_out, ys, kind, foldable_only=True)
    case.info.update(outputs=n_out, weights=regime, act=kind, boxes=k, condition=ckind)
    prop = case.call("Property.of", Property.of, "p", tuple(Box(lo, hi) for lo, hi in boxes), cond, n_out)
    if prop is None:
        return
    prop, case.info["strictness"] = _restrict(rng, prop)
    folded = judge_fold_rows(case, net, prop, kind)
    ivs = [(f2q(lo[0]), f2q(hi[0])) for lo, hi in boxes]
    tight, loose = z_sets(prop, kind, n_out, True), z_sets(prop, kind, n_out, False)
    truth_in = pwl_share(inner, tight, ivs) if tight is not None else None
    truth_out = pwl_share(inner, loose, ivs) if loose is not None else None
    kw = verify_options(case, relu_only=False)
    relu_inner = all(s[0] in ("dense", "relu") for s in specs[:-1])
    if folded is not None and not np.any(folded.slack) and relu_inner and rng.random() < 0.3:
        kw.update(complete=True, max_depth=int(rng.integers(0, 4)), method=str(rng.choice(["interval", "crown"])))
    elif rng.random() < 0.1:
        kw["fold"] = False
    extra = corners_faces(rng, los[0], his[0], case.opts["verified_pts"], 4)
    res = judge_verify(case, net, enet, prop, kw, extra_points=extra, check_rate_mc=truth_in is None)
    if res is None or truth_in is None or truth_out is None:
        if res is not None:
            case.add("inconclusive", "no exact share (too many pieces)")
        return
    r = res.violation_rate
    tag = (f"verify[{kw.get('method')}{', decide' if kw.get('decide') else ''}{', complete' if kw.get('complete') else ''}"
           f"{', fold=False' if kw.get('fold') is False else ''}]")
    case.info["share"] = (float(truth_in[0]), float(truth_out[0]))
    if f2q(r.lower) > truth_out[0]:
        case.unsound(f"{tag}: lower {r.lower!r} above the exact share, at most {float(truth_out[0])!r}")
    if f2q(r.upper) < truth_in[0]:
        case.unsound(f"{tag}: upper {r.upper!r} below the exact share, at least {float(truth_in[0])!r}")
    if res.status.value == "verified" and truth_in[1] is not None:
        case.unsound(f"{tag}: verified, but x={_fmt_witness(truth_in[1])} violates exactly")
    if res.status.value == "violated" and truth_out[1] is None:
        case.unsound(f"{tag}: violated, but no point of the domain violates")


# ---------------------------------------------------------------------------------------------------
# driver
# ---------------------------------------------------------------------------------------------------

CATEGORIES = {
    "mlp": (lambda c: case_mlp(c), 26),
    "fused": (lambda c: case_mlp(c, fused=True), 9),
    "margin": (case_margin, 8),
    "overflow": (lambda c: case_mlp(c, regime="overflow", box_regime="large"), 3),
    "rate1d": (case_rate1d, 14),
    "planted": (case_planted, 10),
    "rate": (case_rate, 6),
    "deceptive": (case_deceptive, 4),
    "complete": (case_complete, 2),
    "onnx": (case_onnx, 18),
    "fold": (case_fold, 8),
    "foldexact": (case_foldexact, 5),
}
_SLOTS = [name for name, (_, w) in CATEGORIES.items() for _ in range(w)]
_CAT_CODE = {name: i for i, name in enumerate(CATEGORIES)}


def case_ids(n, seed):
    """Case ids of a run: categories interleaved in fixed proportions, deterministic in ``seed``."""
    perm = np.random.default_rng(seed).permutation(len(_SLOTS))
    return [f"{_SLOTS[perm[i % len(_SLOTS)]]}-{seed}-{i}" for i in range(n)]


def options(quick: bool, test: bool = False):
    if test:
        return dict(timeout=0.05, samples=64, pts=2, mc=120, mc_smooth=24, verified_pts=24, region_boxes=6,
                    onnx_pts=2, decide_p=0.1, case_seconds=20)
    if quick:
        return dict(timeout=0.1, samples=128, pts=3, mc=200, mc_smooth=40, verified_pts=48, region_boxes=10,
                    onnx_pts=3, decide_p=0.1, case_seconds=30)
    return dict(timeout=0.2, samples=256, pts=4, mc=300, mc_smooth=60, verified_pts=96, region_boxes=16,
                onnx_pts=4, decide_p=0.1, case_seconds=60)


def _alarm(signum, frame):
    raise Timeout()


def run_case(cid, opts):
    """Run one case; returns a plain dict (picklable)."""
    category, seed, index = cid.rsplit("-", 2)
    fn = CATEGORIES[category][0]
    rng = np.random.default_rng([int(seed), int(index), _CAT_CODE[category]])
    case = Case(cid, category, rng, opts)
    t0 = time.perf_counter()
    use_alarm = hasattr(signal, "SIGALRM") and opts.get("case_seconds")
    if use_alarm:
        old = signal.signal(signal.SIGALRM, _alarm)
        signal.alarm(int(opts["case_seconds"]))
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            with np.errstate(all="ignore"):
                fn(case)
    except Timeout:
        case.add("crash", f"hang: the case ran past {opts['case_seconds']} s (last verify took "
                          f"{case.info.get('verify_s', '?')} s)")
    except Exception as e:
        case.add("harness", f"{type(e).__name__}: {e} | {traceback.format_exc()[-700:]}")
    finally:
        if use_alarm:
            signal.alarm(0)
            signal.signal(signal.SIGALRM, old)
    return dict(id=cid, category=category, verdict=case.verdict, findings=case.findings, info=case.info,
                seconds=time.perf_counter() - t0)


def _worker_init():
    warnings.simplefilter("ignore")
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(1)
    except Exception:
        pass


def _run_one(args):
    return run_case(*args)


def campaign(ids, opts, jobs=1, progress=True):
    results = []
    t0 = time.time()
    if jobs > 1:
        import multiprocessing

        ctx = multiprocessing.get_context("fork")
        with ctx.Pool(jobs, initializer=_worker_init, maxtasksperchild=200) as pool:
            for i, r in enumerate(pool.imap_unordered(_run_one, [(c, opts) for c in ids], chunksize=4)):
                results.append(r)
                if progress and (i + 1) % 200 == 0:
                    _progress(results, t0, len(ids))
    else:
        _worker_init()
        for i, c in enumerate(ids):
            results.append(run_case(c, opts))
            if progress and (i + 1) % 200 == 0:
                _progress(results, t0, len(ids))
    return results


def _progress(results, t0, total):
    bad = sum(r["verdict"] in ("unsound", "crash", "harness") for r in results)
    print(f"  {len(results)}/{total} cases, {bad} failing, {time.time() - t0:.0f} s", file=sys.stderr, flush=True)


def summarize(results):
    cats = {}
    for r in results:
        c = cats.setdefault(r["category"], dict(cases=0, unsound=0, crash=0, refused=0, ok=0, harness=0,
                                                  inconclusive=0, skipped=0, slow=0, invariant=0, overflow=0))
        c["cases"] += 1
        v = r["verdict"]
        c[v if v in c else "ok"] += 1
        kinds = {k for k, _ in r["findings"]}
        for k in ("inconclusive", "skipped", "slow", "invariant", "overflow"):
            if k in kinds:
                c[k] += 1
    return cats


def report(results, out=sys.stdout):
    cats = summarize(results)
    cols = ["cases", "unsound", "crash", "refused", "ok", "harness", "inconclusive", "skipped", "slow", "invariant",
            "overflow"]
    w = {c: max(len(c) + 1, 8) for c in cols}
    print(f"{'category':<10}" + "".join(f"{c:>{w[c]}}" for c in cols), file=out)
    total = {c: 0 for c in cols}
    for name in CATEGORIES:
        if name not in cats:
            continue
        row = cats[name]
        print(f"{name:<10}" + "".join(f"{row[c]:>{w[c]}}" for c in cols), file=out)
        for c in cols:
            total[c] += row[c]
    print(f"{'total':<10}" + "".join(f"{total[c]:>{w[c]}}" for c in cols), file=out)
    failing = [r for r in results if r["verdict"] in ("unsound", "crash", "harness")]
    if failing:
        print(f"\nfailing cases ({len(failing)}):", file=out)
        for r in sorted(failing, key=lambda r: (r["category"], int(r["id"].rsplit("-", 1)[1]))):
            k, msg = next((k, m) for k, m in r["findings"] if k in ("harness", "crash", "unsound"))
            print(f"  {r['id']}: {k}: {msg[:300]}", file=out)
    notes = [r for r in results if any(k in ("slow", "invariant", "overflow") for k, _ in r["findings"])]
    if notes:
        print(f"\nnotes ({len(notes)} cases; not counted as failures):", file=out)
        for r in notes[:40]:
            k, msg = next((k, m) for k, m in r["findings"] if k in ("slow", "invariant", "overflow"))
            print(f"  {r['id']}: {k}: {msg[:200]}", file=out)
    return total


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", type=int, default=None, help="number of cases (default 10000; 600 with --quick)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--case", action="append", default=[], help="run only this case id (repeatable)")
    ap.add_argument("--category", action="append", default=[], help="only cases of this category")
    ap.add_argument("--quick", action="store_true", help="600 cases, shorter budgets")
    ap.add_argument("--jobs", type=int, default=None, help="processes (default: every core)")
    ap.add_argument("--json", help="write every case's findings to this file")
    ap.add_argument("-v", "--verbose", action="store_true", help="print every finding of failing cases")
    args = ap.parse_args(argv)
    opts = options(args.quick)
    with tempfile.TemporaryDirectory(prefix="nnverify-fuzz-") as tmp:
        opts["tmpdir"] = tmp
        if args.case:
            ids = args.case
        else:
            n = args.cases if args.cases is not None else (600 if args.quick else 10000)
            ids = case_ids(n, args.seed)
            if args.category:
                ids = [i for i in case_ids(n * len(_SLOTS), args.seed) if i.rsplit("-", 2)[0] in args.category][:n]
        jobs = args.jobs or (len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 1)
        jobs = min(jobs, len(ids))
        t0 = time.time()
        results = campaign(ids, opts, jobs=jobs, progress=not args.case)
        seconds = time.time() - t0
    total = report(results)
    print(f"\n{len(results)} cases in {seconds:.0f} s on {jobs} process(es); seed {args.seed}")
    if args.case or args.verbose:
        for r in results:
            if args.case or r["verdict"] in ("unsound", "crash", "harness"):
                print(f"\n{r['id']} ({r['verdict']}, {r['seconds']:.2f} s) info={r['info']}")
                for k, m in r["findings"]:
                    print(f"  {k}: {m}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=1, default=str)
    return 0 if total["unsound"] == 0 and total["crash"] == 0 and total["harness"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
