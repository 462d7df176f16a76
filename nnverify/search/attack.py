"""Falsification: projected gradient descent on the property margins, to find counterexamples early.

For an unsafe alternative ``{y : A y <= b}`` the margins ``m(x) = A y(x) - b`` are the outputs of the
margin layers (the property folded into the last layer); a point violates when ``max_i m_i(x) <= 0``.
From random starts in a box, signed gradient steps on ``max_i m_i`` (the subgradient of its largest
row, back-propagated through the layers by their ``backward``) are projected back into the box, with
a step that shrinks from a quarter of the box's width. It finds the small violated regions that
uniform sampling misses.

Points found here are only candidates: the engine keeps one as a counterexample after a sound check.
"""

from __future__ import annotations

import time

import numpy as np

from nnverify.model.network import forward_layers
from nnverify.spec.volume import midpoint, sides, uniform


def _backward(layers, acts, g):
    """The gradient ``g`` of the output back-propagated to the input; ``acts`` from
    :func:`~nnverify.model.network.forward_layers` with ``keep=True``."""
    for k in range(len(layers) - 1, -1, -1):
        g = layers[k].backward(g, acts[k], acts[k + 1])
    return g


def descend(layers, rows, x, lower, upper, steps: int, big: float = 0.25, deadline=None):
    """Signed gradient steps on the largest margin of ``rows`` from the points ``x`` (n, d), each kept
    in its own box ``[lower, upper]`` (n, d); returns the best point of each and its largest margin.
    Steps stop early once ``time.perf_counter()`` passes ``deadline``."""
    w, halved = sides(lower, upper)
    width = np.where(halved, np.finfo(np.float64).max, w)  # a step never overflows
    n = x.shape[0]
    best_x, best_v = x.copy(), np.full(n, np.inf)
    for t in range(steps):
        if t and deadline is not None and time.perf_counter() > deadline:
            break
        acts = forward_layers(layers, x, keep=True)
        m = acts[-1][:, rows]
        v = np.nan_to_num(m.max(axis=1), nan=np.inf)
        better = v < best_v
        best_x[better], best_v[better] = x[better], v[better]
        g = np.zeros_like(acts[-1])
        g[np.arange(n), rows[np.argmax(m, axis=1)]] = 1.0
        step = big * (1.0 - t / steps) + 0.01
        with np.errstate(over="ignore", invalid="ignore"):
            moved = x - step * width * np.sign(np.nan_to_num(_backward(layers, acts, g)))
        x = np.clip(moved, lower, upper)
    return best_x, best_v


def starts_in(lower, upper, n, rng):
    """``n`` starting points in the box: the centre, then half uniform points and half points with
    each coordinate put on its lower face, its upper face or uniform between, with equal odds (a
    ReLU network is piecewise linear, so its minima over a box often lie on faces)."""
    x = uniform(lower, upper, rng.random((n, lower.size)))
    half = n // 2
    r = rng.random((n - half, lower.size))
    x[half:] = np.where(r < 1 / 3, lower, np.where(r < 2 / 3, upper, x[half:]))
    x[0] = midpoint(lower, upper)
    return x


def pgd(layers, groups, lower, upper, rng, starts: int = 64, steps: int = 40, deadline=None):
    """Candidate violating points of the box ``[lower, upper]`` (1-D arrays) from the starts of
    :func:`starts_in`, sorted by their largest margin (most violating first)."""
    found, score = [], []
    for rows in groups:
        x = starts_in(lower, upper, starts, rng)
        lo, hi = np.broadcast_to(lower, x.shape), np.broadcast_to(upper, x.shape)
        bx, bv = descend(layers, rows, x, lo, hi, steps, deadline=deadline)
        found.append(bx)
        score.append(bv)
    x, v = np.concatenate(found), np.concatenate(score)
    order = np.argsort(v)
    return x[order], v[order]
