"""The layer kinds of the network model, each with its own float semantics.

A layer knows what it computes, in plain float64 (none of it is rounded outward: the bound methods
of :mod:`nnverify.bounds` keep their own rules, one table per method, keyed by these classes):

* ``forward(x)``: its output for a batch ``x`` (n, units);
* ``backward(g, x, y)``: the vector-Jacobian product ``g · f'(x)`` at the input ``x`` with output
  ``y = forward(x)``, for back-propagating a gradient (the falsifier's steps);
* ``backward_interval(g_lo, g_hi, lo, hi)``: an interval of ``g · f'(z)`` over every ``g`` in
  ``[g_lo, g_hi]`` and ``z`` in ``[lo, hi]`` (the split heuristics' smear; not rounded);
* ``derivative(lo, hi)`` (activations): an interval of ``f'`` over ``[lo, hi]`` (not rounded);
* ``describe(size)``: its line in :func:`nnverify.model.network.describe`.

Every activation acts on the units of its ``units`` mask (a read-only boolean vector of the layer's
size; ``None``, the default, is every unit) and passes the others through unchanged: ``f`` on the
mask, the identity elsewhere. A graph loaded into the chain model carries the values it still needs
past an activation that way (:mod:`nnverify.model.onnx_loader`), and every bound method treats a
passed unit exactly (the identity, lines of slope 1 and intercept 0).

:data:`LAYER_KINDS` lists every kind; adding an activation means one class here and one entry in
each bound method's table (``tests/test_layers.py`` checks that every table covers every kind).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from nnverify.errors import ModelError


def sigmoid(x):
    """``1 / (1 + exp(-x))`` in float64 (``exp`` may overflow to inf: then 0, the right limit)."""
    with np.errstate(over="ignore"):
        return 1.0 / (1.0 + np.exp(-x))


def tanh_derivative(x):
    """``1 - tanh(x)^2``, a few ulps from the exact value (the bound methods allow for 128)."""
    t = np.tanh(x)
    return 1.0 - t * t


def sigmoid_derivative(x):
    """``s (1 - s)`` with ``s = sigmoid(x)``, a few ulps from the exact value."""
    s = sigmoid(x)
    return s * (1.0 - s)


@dataclass(frozen=True, eq=False)
class Dense:
    """``y = W x + b``, with ``W`` of shape (out, in).

    ``w_err`` and ``b_err`` (shape (out,), non-negative) bound how far the stored float64 values are
    from the exact real ones when the layer was computed from others (fusion, a division, folded batch
    norm): ``|(W_true - W) x|_j <= w_err_j * max|x|`` and ``|b_true - b|_j <= b_err_j``. They are zero
    for weights read as they are from a file.
    """

    W: np.ndarray
    b: np.ndarray
    w_err: np.ndarray = None
    b_err: np.ndarray = None
    abs_W: np.ndarray = field(init=False, repr=False, default=None)  # |W|, derived
    row_sums: np.ndarray = field(init=False, repr=False, default=None)  # sum_i |W_ji|, derived
    half_W: np.ndarray = field(init=False, repr=False, default=None)  # W / 2, derived (None if inexact)
    half_abs_W: np.ndarray = field(init=False, repr=False, default=None)  # |W| / 2, derived

    is_affine = True

    def __post_init__(self):
        W = np.asarray(self.W, dtype=np.float64)
        b = np.asarray(self.b, dtype=np.float64).reshape(-1)
        if W.ndim != 2 or b.shape != (W.shape[0],):
            raise ModelError(f"Dense layer needs W (out, in) and b (out,), got {W.shape} and {b.shape}")
        if not (np.all(np.isfinite(W)) and np.all(np.isfinite(b))):
            raise ModelError("Dense layer has a weight or bias that is NaN or infinite")
        zeros = np.zeros(W.shape[0])
        w_err = zeros if self.w_err is None else np.asarray(self.w_err, dtype=np.float64)
        b_err = zeros if self.b_err is None else np.asarray(self.b_err, dtype=np.float64)
        abs_W = np.abs(W)
        derived = [("W", W), ("b", b), ("w_err", w_err), ("b_err", b_err), ("abs_W", abs_W),
                   ("row_sums", abs_W.sum(axis=1))]
        # W / 2 is exact unless a weight is so small that halving it drops a bit (subnormal results)
        if np.all((abs_W == 0) | (abs_W >= 2.0**-1021)):
            derived += [("half_W", 0.5 * W), ("half_abs_W", 0.5 * abs_W)]
        for name, value in derived:
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    @property
    def in_size(self) -> int:
        return self.W.shape[1]

    @property
    def out_size(self) -> int:
        return self.W.shape[0]

    @property
    def n_params(self) -> int:
        return self.W.size + self.b.size

    @property
    def exact(self) -> bool:
        """True when the stored weights are the exact ones (no rounding error carried)."""
        return not (np.any(self.w_err) or np.any(self.b_err))

    @property
    def weights_exact(self) -> bool:
        return not np.any(self.w_err)

    def forward(self, x):
        return x @ self.W.T + self.b

    def backward(self, g, x, y):
        return g @ self.W

    def backward_interval(self, g_lo, g_hi, lo, hi):
        """``[g] W`` in centre/radius form: ``c W -+ r |W|``."""
        # each temporary released at once and the last sum in place: fewer big arrays freed together
        # at the return, which glibc would hand back to the system and page-fault in again
        c = (g_lo + g_hi) / 2
        r = (g_hi - g_lo) / 2
        gc = c @ self.W
        del c
        gr = r @ self.abs_W
        del r
        g_lo = gc - gr
        gc += gr
        return g_lo, gc

    def describe(self, size: int) -> str:
        note = "" if self.weights_exact else "  (fused; rounding error tracked)"
        return f"Dense      {self.in_size:>5} -> {self.out_size:<5} {self.n_params:>8} params{note}"


class Activation:
    """An element-wise activation (the base of every layer kind but :class:`Dense`), on the units of
    its ``units`` mask (None: every unit); the other units pass through unchanged."""

    is_affine = False
    n_params = 0
    units = None  # each kind declares it as a field: None, or a read-only boolean mask

    @property
    def name(self) -> str:
        return type(self).__name__

    def _init_units(self):
        """Check ``units`` and store it read-only; a mask of every unit is stored as None (the fast path).
        ``_key`` is what equality and hashing compare (an array field cannot be compared)."""
        u = self.units
        if u is not None:
            u = np.asarray(u)
            if u.dtype != bool or u.ndim != 1:
                raise ModelError(f"{self.name}: units must be a 1-D boolean mask, got {u.dtype} of shape {u.shape}")
            if u.all():
                u = None
            else:
                u = u.copy()
                u.setflags(write=False)
        object.__setattr__(self, "units", u)
        object.__setattr__(self, "_key", None if u is None else (u.size, np.packbits(u).tobytes()))

    def passing(self, new, old):
        """``new`` on the layer's units and ``old`` on the units it passes through."""
        return new if self.units is None else np.where(self.units, new, old)

    def forward(self, x):
        raise NotImplementedError

    def backward(self, g, x, y):
        raise NotImplementedError

    def derivative(self, lo, hi):
        raise NotImplementedError

    def backward_interval(self, g_lo, g_hi, lo, hi):
        """The product of the intervals ``[g]`` and :meth:`derivative` ``(lo, hi)``."""
        d_lo, d_hi = self.derivative(lo, hi)
        cands = (g_lo * d_lo, g_lo * d_hi, g_hi * d_lo, g_hi * d_hi)
        return np.minimum.reduce(cands), np.maximum.reduce(cands)  # [1, 1] on passed units: [g] exactly

    def describe(self, size: int) -> str:
        on = "" if self.units is None else f" (on {int(self.units.sum())})"
        return f"{self.name:<10} {size:>5}{on}"


def _units_field():
    return field(default=None, compare=False)


def _key_field():
    return field(init=False, repr=False, default=None)


@dataclass(frozen=True)
class ReLU(Activation):
    """``max(x, 0)``, element-wise (derivative 1 where ``x > 0``, else 0)."""

    units: np.ndarray | None = _units_field()
    _key: tuple = _key_field()

    def __post_init__(self):
        self._init_units()

    def forward(self, x):
        return self.passing(np.maximum(x, 0.0), x)

    def backward(self, g, x, y):
        return self.passing(g * (x > 0), g)

    def derivative(self, lo, hi):
        return self.passing(np.where(lo > 0, 1.0, 0.0), 1.0), self.passing(np.where(hi > 0, 1.0, 0.0), 1.0)

    def backward_interval(self, g_lo, g_hi, lo, hi):
        """``[g]`` where active (``lo > 0``) or passed through, 0 where inactive (``hi <= 0``), ``[g] [0, 1]``
        where unstable: the product of intervals, with exact zeros (also where ``g`` is infinite)."""
        on, off = lo > 0, hi <= 0
        if self.units is not None:
            on, off = on | ~self.units, off & self.units
        g_lo = np.where(on, g_lo, np.where(off, 0.0, np.minimum(g_lo, 0.0)))
        g_hi = np.where(on, g_hi, np.where(off, 0.0, np.maximum(g_hi, 0.0)))
        return g_lo, g_hi


@dataclass(frozen=True)
class LeakyReLU(Activation):
    """``x`` if ``x >= 0`` else ``alpha * x``; ``alpha >= 0`` keeps it monotone."""

    alpha: float = 0.01
    units: np.ndarray | None = _units_field()
    _key: tuple = _key_field()

    def __post_init__(self):
        if not (np.isfinite(self.alpha) and self.alpha >= 0):
            raise ModelError(f"LeakyReLU needs a slope alpha >= 0, got {self.alpha}")
        self._init_units()

    @property
    def name(self) -> str:
        return f"LeakyReLU(alpha={self.alpha})"

    def forward(self, x):
        return self.passing(np.where(x >= 0, x, self.alpha * x), x)

    def backward(self, g, x, y):
        return self.passing(g * np.where(x >= 0, 1.0, self.alpha), g)

    def derivative(self, lo, hi):
        a = self.alpha
        return (self.passing(np.where(lo > 0, 1.0, min(a, 1.0)), 1.0),
                self.passing(np.where(hi > 0, max(1.0, a), a), 1.0))


def _unimodal_derivative(fprime, lo, hi):
    """``[f'(far), f'(near)]`` for a derivative that peaks at 0 and falls off on both sides: the
    point of ``[lo, hi]`` nearest 0 and the end furthest from it."""
    near = np.clip(0.0, lo, hi)
    far = np.where(np.abs(lo) > np.abs(hi), lo, hi)
    return fprime(far), fprime(near)


@dataclass(frozen=True)
class Tanh(Activation):
    """``tanh(x)``, element-wise: strictly increasing onto ``image`` (open), with a float ``inverse``."""

    units: np.ndarray | None = _units_field()
    _key: tuple = _key_field()
    image = (-1.0, 1.0)

    def __post_init__(self):
        self._init_units()

    def forward(self, x):
        return self.passing(np.tanh(x), x)

    def backward(self, g, x, y):
        return self.passing(g * (1.0 - y * y), g)

    def derivative(self, lo, hi):
        d_lo, d_hi = _unimodal_derivative(tanh_derivative, lo, hi)
        return self.passing(d_lo, 1.0), self.passing(d_hi, 1.0)

    def inverse(self, y):
        """``atanh(y)`` in float64, a few ulps from the exact value (not rounded outward)."""
        return np.arctanh(y)


@dataclass(frozen=True)
class Sigmoid(Activation):
    """``1 / (1 + exp(-x))``, element-wise: strictly increasing onto ``image`` (open), with a float
    ``inverse``."""

    units: np.ndarray | None = _units_field()
    _key: tuple = _key_field()
    image = (0.0, 1.0)

    def __post_init__(self):
        self._init_units()

    def forward(self, x):
        return self.passing(sigmoid(x), x)

    def backward(self, g, x, y):
        return self.passing(g * y * (1.0 - y), g)

    def derivative(self, lo, hi):
        d_lo, d_hi = _unimodal_derivative(sigmoid_derivative, lo, hi)
        return self.passing(d_lo, 1.0), self.passing(d_hi, 1.0)

    def inverse(self, y):
        """``log(y / (1 - y))`` in float64, close to the exact value (not rounded outward)."""
        return np.log(y) - np.log1p(-y)


@dataclass(frozen=True)
class Softmax(Activation):
    """``exp(x_i) / sum_j exp(x_j)`` over the units of the mask (all units when ``units`` is None), or
    with ``log`` its logarithm ``x_i - log sum_j exp(x_j)``; the other units pass through. Not
    element-wise: it normalises its units together. It keeps their order (``y_j > y_i`` exactly where
    ``x_j > x_i``), which is what lets :mod:`nnverify.search.fold` verify comparisons of its outputs
    on its inputs."""

    log: bool = False
    units: np.ndarray | None = _units_field()
    _key: tuple = _key_field()

    def __post_init__(self):
        self._init_units()

    @property
    def name(self) -> str:
        return "LogSoftmax" if self.log else "Softmax"

    def _group(self, x):
        return x if self.units is None else x[..., self.units]

    def _put(self, x, v):
        if self.units is None:
            return v
        out = np.array(x, dtype=np.float64, copy=True)
        out[..., self.units] = v
        return out

    def forward(self, x):
        z = self._group(np.asarray(x, dtype=np.float64))
        with np.errstate(over="ignore", invalid="ignore"):
            shift = z - z.max(axis=-1, keepdims=True)
            e = np.exp(shift)
            total = e.sum(axis=-1, keepdims=True)
            v = shift - np.log(total) if self.log else e / total
        return self._put(x, v)

    def backward(self, g, x, y):
        """``g J``: ``(g - g·p) p`` for the softmax, ``g - p sum(g)`` for its logarithm (on the mask)."""
        gz = self._group(g)
        p = self._group(y)
        if self.log:
            p = np.exp(p)
            v = gz - p * gz.sum(axis=-1, keepdims=True)
        else:
            v = (gz - (gz * p).sum(axis=-1, keepdims=True)) * p
        return self._put(g, v)

    def derivative(self, lo, hi):
        """An interval of the diagonal of the Jacobian, ``p (1 - p)`` (``1 - p`` for the logarithm), over
        the box: a heuristic's input (the split smear), not a bound anything relies on."""
        p_lo, p_hi = _softmax_range(self._group(lo), self._group(hi))
        if self.log:
            d = (1.0 - p_hi, 1.0 - p_lo)
        else:
            q_lo, q_hi = p_lo * (1.0 - p_lo), p_hi * (1.0 - p_hi)
            peak = (p_lo <= 0.5) & (p_hi >= 0.5)
            d = (np.minimum(q_lo, q_hi), np.where(peak, 0.25, np.maximum(q_lo, q_hi)))
        one = np.ones_like(lo, dtype=np.float64)
        return self._put(one, d[0]), self._put(one, d[1])

    def backward_interval(self, g_lo, g_hi, lo, hi):
        """An interval of ``g J`` over the box (not rounded; for the split smear). Entry ``j`` is
        ``g_j J_jj`` (``J_jj`` in :meth:`derivative`'s interval) plus ``-p_j sum_{i != j} g_i p_i``
        (``-p_j sum_{i != j} g_i`` for the logarithm), bounded by ``p``'s interval."""
        gl, gh = self._group(g_lo), self._group(g_hi)
        _, p_hi = _softmax_range(self._group(lo), self._group(hi))
        d_lo, d_hi = (self._group(d) for d in self.derivative(lo, hi))
        w = np.maximum(np.abs(gl), np.abs(gh)) * (1.0 if self.log else p_hi)
        with np.errstate(invalid="ignore"):
            spread = np.nan_to_num(p_hi * (w.sum(axis=-1, keepdims=True) - w), nan=np.inf)
        cands = (gl * d_lo, gl * d_hi, gh * d_lo, gh * d_hi)
        return (self._put(g_lo, np.minimum.reduce(cands) - spread),
                self._put(g_hi, np.maximum.reduce(cands) + spread))


SOFTMAX_RANGE_UNITS = 256  # beyond this many units, _softmax_range gives [0, 1] (its cost is units squared)


def _softmax_range(lo, hi):
    """Float (not rounded outward) bounds of the softmax over the last axis of every point of the box
    ``[lo, hi]``, for the heuristics: ``1 / (1 + sum_{j != i} exp(u_j - l_i)) <= p_i <= 1 / (1 +
    sum_{j != i} exp(l_j - u_i))``."""
    m = lo.shape[-1]
    if m > SOFTMAX_RANGE_UNITS:
        return np.zeros_like(lo, dtype=np.float64), np.ones_like(hi, dtype=np.float64)
    eye = np.eye(m, dtype=bool)
    with np.errstate(over="ignore", invalid="ignore"):
        up_sum = np.where(eye, 0.0, np.exp(hi[..., None, :] - lo[..., :, None])).sum(axis=-1)
        low_sum = np.where(eye, 0.0, np.exp(lo[..., None, :] - hi[..., :, None])).sum(axis=-1)
        return np.nan_to_num(1.0 / (1.0 + up_sum)), np.nan_to_num(1.0 / (1.0 + low_sum), nan=1.0)


ACTIVATIONS = (ReLU, LeakyReLU, Tanh, Sigmoid, Softmax)
LAYER_KINDS = (Dense, *ACTIVATIONS)
