"""The exact check of one box: a mixed-integer program of a ReLU network, solved with HiGHS via cvxpy.

**Scaled to the unit box.** HiGHS's tolerances are absolute (1e-9 here): on a box 1e-9 wide, or on
pre-activations of 1e9 that vary by 1e-9, they are larger than the problem itself, and an optimum
can be off by more than any fixed margin. So every quantity enters the program centred and scaled by
its own bounds: an input ``x_i = c_i + r_i s_i`` with ``s_i`` in [-1, 1]; each pre-activation
``z_j = zc_j + zr_j zh_j`` with ``zh_j`` in [-1, 1] (``[zc - zr, zc + zr]`` contains the unit's bounds
``[zl, zu]``, widened by a relative 1e-6); each unstable ReLU output ``h_j = zr_j g_j``. The offsets
``(W v_c + b - zc) / zr`` (``v_c`` the centres of the layer's inputs) are computed exactly in rational
arithmetic and rounded once: the large, cancelling parts never reach the solver. The program then has
coefficients and variables of size about one, where the solver's tolerances mean what they say.

**The encoding** of an unstable ReLU with ``q = zc / zr`` (in (-1, 1)), exact on the box::

    g >= 0,  g >= q + zh,  g <= (q + 1) a,  g <= 1 + zh + (q - 1) a,   a in {0, 1}

stable units are ``h = z`` or ``h = 0``. The outputs are the property margins (folded into the last
layer), centred and scaled the same way; an unsafe alternative is "all its margins <= 0", that is
``mh_j <= -mc_j / mr_j`` for its rows. For each alternative not already proved safe the program
minimises ``t`` subject to ``mh_j + mc_j / mr_j <= t``:

* a solution with ``t <= 0`` gives a candidate counterexample, which the caller confirms with a sound
  point bound (the solver's floating-point answer is never trusted for a violation);
* the box is safe when the solver's dual bound on ``t`` exceeds ``delta`` for every alternative.
  ``delta`` is derived from the tolerances at this scale: every row may be violated by the
  feasibility tolerance, every binary by the integrality tolerance, every coefficient carries its
  rounding (a few units in the last place) and the fused layers their own error terms (scaled by
  ``1 / zr``); each such error is carried to the margins through the absolute values of the scaled
  weights (a ReLU in these units is 1-Lipschitz), plus the dual tolerance for every variable, all
  times a safety factor of 10. Where the box's own bounds are so tight that these errors reach the
  margins, ``delta`` is large and the box stays unknown.

This is still the one place where nnverify trusts another program's floating-point arithmetic (see
docs/soundness.md). Anything else (time limit, numerical trouble, a solver error) leaves the box
unknown.
"""

from __future__ import annotations

import os
import sys
import warnings
from contextlib import contextmanager
from fractions import Fraction

import numpy as np

from nnverify.errors import OptionsError
from nnverify.fparith import U, up
from nnverify.model import exact
from nnverify.model.layers import Dense, ReLU


def _affine_phases(layer, zl, zu):
    """Another affine layer after the affine one: every unit passes as it is (active)."""
    return np.ones(zl.size, dtype=bool), np.zeros(zl.size, dtype=bool)


def _relu_phases(layer, zl, zu):
    """A ReLU after the affine layer: active where ``z >= 0``, inactive where ``z <= 0``, unstable (a
    binary, the encoding above) elsewhere; a unit outside its ``units`` mask passes as it is (active:
    a linear equality, no binary)."""
    on, off = zl >= 0, zu <= 0
    if layer.units is not None:
        on, off = on | ~layer.units, off & layer.units
    return on, off


# what follows an affine layer -> its units' (active, inactive) masks from the layer and the bounds (zl, zu)
# entering it; the layer kinds this program encodes are the keys (a subset of nnverify.model.layers.LAYER_KINDS)
PHASES = {Dense: _affine_phases, ReLU: _relu_phases}
SUPPORTED = tuple(PHASES)
TOL = 1e-9  # HiGHS's feasibility, integrality and dual tolerances
SAFETY = 10.0
WIDEN = 1e-6  # the scaled bounds' room for the rounding of the coefficients
_HIGHS = {"primal_feasibility_tolerance": TOL, "dual_feasibility_tolerance": TOL,
          "mip_feasibility_tolerance": TOL, "mip_rel_gap": 1e-9, "mip_abs_gap": 1e-12,
          "output_flag": False, "log_to_console": False}


def require_supported(layers) -> None:
    bad = sorted({type(layer).__name__ for layer in layers if type(layer) not in PHASES})
    if bad:
        raise OptionsError(f"the exact check (complete=True) needs a network of Dense and ReLU layers; "
                           f"this one has {', '.join(bad)}")
    # each ReLU is encoded with the affine layer before it: one that follows another activation (or opens
    # the network) would be skipped, so such a network is refused rather than misread
    if any(not layer.is_affine and (k == 0 or not layers[k - 1].is_affine) for k, layer in enumerate(layers)):
        raise OptionsError("the exact check (complete=True) needs every ReLU layer to follow a Dense layer")
    try:
        import cvxpy  # noqa: F401
    except ImportError:  # pragma: no cover - cvxpy is a dependency
        raise OptionsError("the exact check (complete=True) needs cvxpy: pip install cvxpy") from None


@contextmanager
def _quiet():
    """Python warnings off, and the C-level standard output closed: HiGHS prints its banner on the
    first solve whatever its options say."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            sys.stdout.flush()
            saved = os.dup(1)
        except (OSError, ValueError, AttributeError):  # no file descriptor 1: nothing to silence
            yield
            return
        null = os.open(os.devnull, os.O_WRONLY)
        try:
            os.dup2(null, 1)
            yield
        finally:
            _flush_c_stdio()  # what C's stdio buffered goes to /dev/null, not to the restored stdout
            os.dup2(saved, 1)
            os.close(saved)
            os.close(null)


def _flush_c_stdio():
    try:
        import ctypes

        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError, TypeError):  # no C library to reach: nothing buffered there to flush
        pass


def _centred(lo, hi, extra):
    """Centre and radius with ``[c - r, c + r]`` containing ``[lo - extra, hi + extra]``, widened by
    WIDEN (and never zero)."""
    c = 0.5 * lo + 0.5 * hi
    r = np.maximum(hi - c, c - lo) + extra
    return c, up(r * (1 + WIDEN) + 2.0**-1000)


def _offsets(W, v_c, b, z_c, r):
    """``(W v_c + b - z_c) / r`` per row, the numerator exact (rationals), rounded once, then divided."""
    values = exact.affine(W, b, [Fraction(float(v)) for v in v_c])
    return np.array([float(v - Fraction(float(z))) for v, z in zip(values, z_c)]) / r


class _Untrusted(Exception):
    """The rounding of the scaled program reaches its big-M room: the solver's answer would not hold."""


class _Scaled:
    """The network over one box, centred and scaled (see the module docstring), as cvxpy rows."""

    def __init__(self, layers, lower, upper, pre, margins):
        import cvxpy as cp

        c, r = _centred(lower, upper, 0.0)  # [c - r, c + r] contains the box: no point of it is missed
        free = np.flatnonzero(upper > lower)
        self.c, self.r, self.free, self.box = c, r, free, (lower, upper)
        self.s = cp.Variable(free.size) if free.size else None
        self.cons = [self.s >= -1, self.s <= 1] if free.size else []
        # the current layer's values: v = v_c + v_r * g over the kept units (g a cvxpy expression),
        # v = v_c elsewhere; v_max >= |v| on the box
        v_c, v_r, g, keep = np.where(upper > lower, c, lower), r[free], self.s, free
        v_max = np.maximum(np.abs(lower), np.abs(upper))
        err = np.full(free.size, TOL)  # per kept unit: how far g may be from the exact scaled value
        rerr = np.zeros(free.size)  # the part of err that is our own rounding (not the solver's)
        self.n_vars = free.size
        bounds = list(pre[1:]) + [margins]  # bounds[k]: the bounds of layer k's output
        for k, layer in enumerate(layers):
            if not layer.is_affine:  # an activation is encoded with the affine layer before it
                continue
            zl, zu = bounds[k]
            own = layer.w_err * float(v_max.max(initial=0.0)) + layer.b_err  # fused-weight errors, original units
            z_c, z_r = _centred(zl, zu, own)
            offset = _offsets(layer.W, v_c, layer.b, z_c, z_r)
            Wk = layer.W[:, keep] * v_r / z_r[:, None] if keep.size else np.zeros((layer.out_size, 0))
            zh = Wk @ g + offset if keep.size else offset
            abs_W = np.abs(Wk)
            # the rounding of the scaled weights and offsets (few u each), the layer's own errors, and
            # the errors of its inputs carried through
            z_rerr = abs_W @ rerr + 4 * U * (abs_W.sum(axis=1) * 2 + np.abs(offset)) + own / z_r + 2.0**-1000
            z_err = abs_W @ (err - rerr) + z_rerr
            if k + 1 == len(layers):  # the margins
                self.out, self.out_err, self.theta = zh, z_err, -z_c / z_r
                self.theta_err = 2 * U * np.abs(self.theta)
                break
            on, off = PHASES[type(layers[k + 1])](layers[k + 1], zl, zu)
            mid = np.flatnonzero(~(on | off))
            act = np.flatnonzero(on)
            if mid.size and np.max(z_rerr[mid]) > WIDEN / 4:
                raise _Untrusted  # the encoded pre-activation may leave its big-M bounds at a real point
            parts, new_err, new_rerr = [], [], []
            if act.size:  # h = z: the same scaled variable
                parts.append(zh[act])
                new_err.append(z_err[act])
                new_rerr.append(z_rerr[act])
            if mid.size:
                q = z_c[mid] / z_r[mid]
                h = cp.Variable(mid.size)
                a = cp.Variable(mid.size, boolean=True)
                zm = zh[mid]
                self.cons += [h >= 0, h >= q + zm, h <= cp.multiply(q + 1, a),
                              h <= 1 + zm + cp.multiply(q - 1, a)]
                self.n_vars += 2 * mid.size
                parts.append(h)
                new_err.append(z_err[mid] + 4 * TOL + 4 * U)  # rows, binary and q's rounding
                new_rerr.append(z_rerr[mid] + 4 * U)
            units = np.concatenate([act, mid]).astype(int)
            v_c = np.zeros(layer.out_size)
            v_c[act] = z_c[act]
            v_max = np.zeros(layer.out_size)
            v_max[act] = np.abs(z_c[act]) + z_r[act]
            v_max[mid] = np.maximum(z_c[mid] + z_r[mid], 0.0)  # h in [0, zc + zr]
            keep = units
            v_r = z_r[units]  # an unstable unit's h is z_r times its g
            g = cp.hstack(parts) if parts else None
            err = np.concatenate(new_err) if new_err else np.zeros(0)
            rerr = np.concatenate(new_rerr) if new_rerr else np.zeros(0)

    def point(self):
        """The input of the solver's solution, clipped to the box."""
        x = self.c.copy()
        if self.s is not None and self.s.value is not None:
            x[self.free] = self.c[self.free] + self.r[self.free] * np.asarray(self.s.value, float)
        return np.clip(x, *self.box)


def decide_box(layers, lower, upper, pre, groups, margins, time_limit=None):
    """Decide one box: ``("safe", None)``, ``("violated", x)`` with a candidate input, or
    ``("unknown", None)``. ``pre`` holds the (zl, zu) bounds entering each layer for this box,
    ``groups`` the margin rows of each unsafe alternative, ``margins`` the (lower, upper) bounds of the
    margins on the box."""
    import cvxpy as cp

    m_lo, m_hi = (np.asarray(a, dtype=np.float64) for a in margins)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            scaled = _Scaled(layers, np.asarray(lower, float), np.asarray(upper, float), pre, (m_lo, m_hi))
    except (ValueError, OverflowError, ZeroDivisionError, _Untrusted):  # bounds not finite, or too tight
        return "unknown", None
    options = dict(_HIGHS)
    if time_limit is not None:
        options["time_limit"] = max(float(time_limit), 0.01)
    for rows in groups:
        if np.any(m_lo[rows] > 0):  # a row proved positive: this alternative is already excluded
            continue
        t = cp.Variable()
        gap = scaled.out[rows] - scaled.theta[rows]
        problem = cp.Problem(cp.Minimize(t), scaled.cons + [gap <= t])
        delta = SAFETY * (float(np.max(scaled.out_err[rows] + scaled.theta_err[rows])) + TOL
                          + TOL * 4 * (scaled.n_vars + 1))
        try:
            with _quiet():  # an inaccurate solve is reported by its status, handled below
                problem.solve(solver=cp.HIGHS, **options)
        except Exception:
            return "unknown", None
        if problem.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
            return "unknown", None
        if t.value is not None and t.value <= 0:
            return "violated", scaled.point()
        if problem.is_mixed_integer():  # the solver's proved lower bound, not its best solution
            stats = problem.solver_stats.extra_stats
            dual = getattr(stats, "mip_dual_bound", None) if stats is not None else None
            dual = float(dual) if dual is not None and np.isfinite(dual) else -np.inf
        else:  # an LP (every ReLU stable): its optimum is the bound
            dual = problem.value
        if problem.status != cp.OPTIMAL or not dual > delta:
            return "unknown", None
    return "safe", None
