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
    """An element-wise activation (the base of every layer kind but :class:`Dense`)."""

    is_affine = False
    n_params = 0

    @property
    def name(self) -> str:
        return type(self).__name__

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
        return np.minimum.reduce(cands), np.maximum.reduce(cands)

    def describe(self, size: int) -> str:
        return f"{self.name:<10} {size:>5}"


@dataclass(frozen=True)
class ReLU(Activation):
    """``max(x, 0)``, element-wise (derivative 1 where ``x > 0``, else 0)."""

    def forward(self, x):
        return np.maximum(x, 0.0)

    def backward(self, g, x, y):
        return g * (x > 0)

    def derivative(self, lo, hi):
        return np.where(lo > 0, 1.0, 0.0), np.where(hi > 0, 1.0, 0.0)

    def backward_interval(self, g_lo, g_hi, lo, hi):
        """``[g]`` where active (``lo > 0``), 0 where inactive (``hi <= 0``), ``[g] [0, 1]`` where
        unstable: the product of intervals, with exact zeros (also where ``g`` is infinite)."""
        on, off = lo > 0, hi <= 0
        g_lo = np.where(on, g_lo, np.where(off, 0.0, np.minimum(g_lo, 0.0)))
        g_hi = np.where(on, g_hi, np.where(off, 0.0, np.maximum(g_hi, 0.0)))
        return g_lo, g_hi


@dataclass(frozen=True)
class LeakyReLU(Activation):
    """``x`` if ``x >= 0`` else ``alpha * x``; ``alpha >= 0`` keeps it monotone."""

    alpha: float = 0.01

    def __post_init__(self):
        if not (np.isfinite(self.alpha) and self.alpha >= 0):
            raise ModelError(f"LeakyReLU needs a slope alpha >= 0, got {self.alpha}")

    @property
    def name(self) -> str:
        return f"LeakyReLU(alpha={self.alpha})"

    def forward(self, x):
        return np.where(x >= 0, x, self.alpha * x)

    def backward(self, g, x, y):
        return g * np.where(x >= 0, 1.0, self.alpha)

    def derivative(self, lo, hi):
        a = self.alpha
        return np.where(lo > 0, 1.0, min(a, 1.0)), np.where(hi > 0, max(1.0, a), a)


def _unimodal_derivative(fprime, lo, hi):
    """``[f'(far), f'(near)]`` for a derivative that peaks at 0 and falls off on both sides: the
    point of ``[lo, hi]`` nearest 0 and the end furthest from it."""
    near = np.clip(0.0, lo, hi)
    far = np.where(np.abs(lo) > np.abs(hi), lo, hi)
    return fprime(far), fprime(near)


@dataclass(frozen=True)
class Tanh(Activation):
    """``tanh(x)``, element-wise: strictly increasing onto ``image`` (open), with a float ``inverse``."""

    image = (-1.0, 1.0)

    def forward(self, x):
        return np.tanh(x)

    def backward(self, g, x, y):
        return g * (1.0 - y * y)

    def derivative(self, lo, hi):
        return _unimodal_derivative(tanh_derivative, lo, hi)

    def inverse(self, y):
        """``atanh(y)`` in float64, a few ulps from the exact value (not rounded outward)."""
        return np.arctanh(y)


@dataclass(frozen=True)
class Sigmoid(Activation):
    """``1 / (1 + exp(-x))``, element-wise: strictly increasing onto ``image`` (open), with a float
    ``inverse``."""

    image = (0.0, 1.0)

    def forward(self, x):
        return sigmoid(x)

    def backward(self, g, x, y):
        return g * y * (1.0 - y)

    def derivative(self, lo, hi):
        return _unimodal_derivative(sigmoid_derivative, lo, hi)

    def inverse(self, y):
        """``log(y / (1 - y))`` in float64, close to the exact value (not rounded outward)."""
        return np.log(y) - np.log1p(-y)


ACTIVATIONS = (ReLU, LeakyReLU, Tanh, Sigmoid)
LAYER_KINDS = (Dense, *ACTIVATIONS)
