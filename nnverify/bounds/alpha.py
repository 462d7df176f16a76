"""Optimised ReLU lower slopes for the output bounds (alpha-CROWN), sound under rounding.

crown's lower line for an unstable ReLU unit is ``0`` or ``z``, whichever the adaptive rule picks. Any
slope ``alpha`` in ``[0, 1]`` gives a valid lower line ``alpha z``, and the best one depends on the
bound being computed. ``alpha`` chooses, for each output row (a property margin) separately, the
slopes of every ReLU layer that make that row's backward bound largest. The units before each ReLU
are refined as crown refines them, with crown's slopes: optimising those too (as alpha-CROWN does)
made fewer boxes but a slower search on every ACAS Xu instance measured (docs/benchmarks.md).

The choice is plain float arithmetic and needs no soundness of its own (it runs in float32 where
every number it starts from is at most :data:`SMALL` in size, which made the ACAS Xu benchmark 12 %
faster with the same boxes on every instance; in float64 otherwise): projected gradient ascent
(Adam steps, the step size decaying) on the backward bound as a function of the slopes, started at
crown's slopes, keeping each row's best. The gradient is the relaxed network evaluated forwards at
the box corner the bound picks (the adjoint of the backward pass). The slopes it returns are only
numbers in ``[0, 1]``. The bound is then computed with them by crown's own backward pass, where every
rounding is charged (:func:`nnverify.bounds.crown._back_relu`), and intersected with the forward
bounds as crown's is.

Cost: ``STEPS`` backward and forward passes of the output rows, on top of crown's work. It pays on
the hardest decision problems of deep networks (ACAS Xu 4_2 property 2), not on the others measured,
nor for violation rates (docs/benchmarks.md).
"""

from __future__ import annotations

import numpy as np

from nnverify.bounds.crown import crown_bounds
from nnverify.model.layers import ReLU

STEPS = 6  #: gradient steps per bound
RATE = 0.25  #: Adam's first step size, in slope units
DECAY = 0.85  #: of the step size, per step (settles the slopes near a kink of the bound)
_B1, _B2 = 0.9, 0.999


def optimise_slopes(layers, data, lam, lower, upper, steps: int = STEPS, rate: float = RATE):
    """Lower slopes ``{k: (n, r, m_k)}`` for the ReLU layers ``k`` of ``layers`` that have unstable
    units, chosen to make the backward lower bounds of the rows ``lam`` (n, r, outputs) over the boxes
    largest; None when there is nothing to choose. ``data`` is crown's per-layer data."""
    relus = [k for k, layer in enumerate(layers) if type(layer) is ReLU and data[k][6].any()]
    if not relus or steps <= 0:
        return None
    n, r = lam.shape[:2]
    affine = [(layer.W, layer.b) if layer.is_affine else None for layer in layers]
    with np.errstate(over="ignore", invalid="ignore", under="ignore"):
        if _small(data, affine, lower, upper):  # the search in float32 (see the module docstring)
            data = [tuple(_single(a) for a in d) for d in data]
            lam, lower, upper = _single(lam), _single(lower), _single(upper)
            affine = [None if a is None else (_single(a[0]), _single(a[1])) for a in affine]
        alpha = {k: np.broadcast_to(data[k][0][:, None, :], (n, r, data[k][0].shape[1])).copy() for k in relus}
        mid = {k: data[k][6][:, None, :] for k in relus}
        best = {k: a.copy() for k, a in alpha.items()}
        best_val = np.full((n, r), -np.inf)
        m1 = {k: np.zeros_like(a) for k, a in alpha.items()}
        m2 = {k: np.zeros_like(a) for k, a in alpha.items()}
        for t in range(1, steps + 1):
            val, grad = _value_and_gradient(layers, data, lam, alpha, lower, upper, affine=affine)
            better = val > best_val
            best_val = np.where(better, val, best_val)
            for k in relus:
                best[k][better] = alpha[k][better]
                g = np.where(mid[k] & np.isfinite(grad[k]), grad[k], 0.0)
                m1[k] = _B1 * m1[k] + (1 - _B1) * g
                m2[k] = _B2 * m2[k] + (1 - _B2) * g * g
                step = rate * DECAY ** (t - 1) * (m1[k] / (1 - _B1**t)) / (np.sqrt(m2[k] / (1 - _B2**t)) + 1e-12)
                alpha[k] = np.clip(alpha[k] + step, 0.0, 1.0)
        val, _ = _value_and_gradient(layers, data, lam, alpha, lower, upper, gradient=False, affine=affine)
        better = val > best_val
        for k in relus:
            best[k][better] = alpha[k][better]
    return best


#: the search runs in float32 when no number it starts from exceeds this: its values, gradients and
#: Adam's squared gradients (float32 overflows past 3.4e38, so ``g * g`` past ``|g|`` of 1.8e19) then
#: stay in range on any network of a few layers; in float64 otherwise (where a float32 overflow would
#: stop the steps and leave crown's slopes)
SMALL = 1e6


def _small(data, affine, lower, upper) -> bool:
    arrays = [lower, upper] + [a for d in data for a in d] + [a for pair in affine if pair is not None for a in pair]
    return all(not isinstance(a, np.ndarray) or a.dtype.kind != "f" or a.size == 0
               or float(np.max(np.abs(a))) <= SMALL for a in arrays)


def _single(a):
    """A float64 array as float32 (anything else as it is)."""
    return a.astype(np.float32) if isinstance(a, np.ndarray) and a.dtype == np.float64 else a


def _value_and_gradient(layers, data, lam, alpha, lower, upper, gradient: bool = True, affine=None):
    """The backward lower bound of the rows ``lam`` with the slopes ``alpha`` (float, nothing rounded
    outward) and its gradient in each ``alpha[k]``; ``affine[k]`` is ``(W, b)`` of an affine layer
    ``k`` in the arrays' precision (None: the layers' own)."""
    if affine is None:
        affine = [(layer.W, layer.b) if layer.is_affine else None for layer in layers]
    n, r = lam.shape[:2]
    c = np.zeros((n, r), dtype=lam.dtype)
    signs, weights = {}, {}
    for k in range(len(layers) - 1, -1, -1):
        layer = layers[k]
        d = data[k]
        if layer.is_affine:
            W, b = affine[k]
            c = c + lam @ b
            lam = (lam.reshape(n * r, -1) @ W).reshape(n, r, layer.in_size)
        elif k in alpha:
            neg = np.minimum(lam, 0.0)
            pos = lam - neg
            signs[k] = pos > 0
            weights[k] = pos
            c = c + np.einsum("nrm,nm->nr", neg, d[2])
            lam = pos * alpha[k] + neg * d[1][:, None, :]
        elif type(layer) is ReLU:
            neg = np.minimum(lam, 0.0)
            signs[k] = lam > 0
            c = c + np.einsum("nrm,nm->nr", neg, d[2])
            lam = (lam - neg) * d[0][:, None, :] + neg * d[1][:, None, :]
        else:  # general lines (slope, intercept) below and above: data[:4]
            pos = lam >= 0
            signs[k] = pos
            c = c + np.where(pos, lam * d[1][:, None, :], lam * d[3][:, None, :]).sum(axis=2)
            lam = np.where(pos, lam * d[0][:, None, :], lam * d[2][:, None, :])
    corner = np.where(lam > 0, lower[:, None, :], upper[:, None, :])
    val = (lam * corner).sum(axis=2) + c
    if not gradient:
        return val, None
    g = corner  # d val / d lam at each layer: the relaxed network at the corner, forwards
    grad = {}
    for k, layer in enumerate(layers):
        d = data[k]
        if layer.is_affine:  # one 2-D product (a stacked 3-D one runs a small product per box)
            W, b = affine[k]
            g = (g.reshape(n * r, -1) @ W.T).reshape(n, r, layer.out_size) + b
        elif type(layer) is ReLU:
            a = alpha[k] if k in alpha else d[0][:, None, :]
            if k in alpha:
                grad[k] = weights[k] * g  # val = ... + pos · (alpha z), z's adjoint g
            t = d[1][:, None, :] * g
            t += d[2][:, None, :]
            np.copyto(t, a * g, where=signs[k])
            g = t
        else:
            g = np.where(signs[k], d[0][:, None, :] * g + d[1][:, None, :], d[2][:, None, :] * g + d[3][:, None, :])
    return val, grad


def alpha_bounds(layers, lower, upper, keep: bool = False, upper_needed: bool = True, prior=None,
                 lazy: bool = False):
    """crown's bounds with the ReLU lower slopes of the output rows optimised (:func:`optimise_slopes`);
    ``lazy`` as for :func:`~nnverify.bounds.crown.crown_bounds`."""
    return crown_bounds(layers, lower, upper, keep=keep, upper_needed=upper_needed, prior=prior,
                        optimise=optimise_slopes, lazy=lazy)


def alpha_search_bounds(layers, lower, upper, keep: bool = False, upper_needed: bool = True, prior=None):
    """:func:`alpha_bounds` with ``lazy=True``: the variant a search uses."""
    return alpha_bounds(layers, lower, upper, keep=keep, upper_needed=upper_needed, prior=prior, lazy=True)
