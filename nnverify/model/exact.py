"""Exact evaluation of a piecewise-linear network at a point, in rational arithmetic.

A float weight is a rational number, so a network of affine layers, ReLUs and LeakyReLUs has an exact
rational output at a rational (float) input. The engine uses it to confirm counterexamples that a
floating-point bound cannot: a tie (``y_j == y_i`` violates ``y_j > y_i``) has a point bound of
``[-eps, eps]`` however tight the arithmetic. It applies only where the stored layers are the real
ones (no fused layer with a rounding-error term) and the network is small enough to evaluate with
Python fractions in a few milliseconds.
"""

from __future__ import annotations

from fractions import Fraction

from nnverify.model.layers import Dense, LeakyReLU, ReLU

MAX_PARAMS = 200_000  # larger networks are not evaluated exactly (its cost grows with the parameters)
CONFIRM_PARAMS = 20_000  # up to this size every counterexample is also confirmed exactly


def affine(W, b, v) -> list:
    """``W v + b`` exactly (a list of Fractions), for float ``W``, ``b`` and rational ``v``."""
    return [sum((Fraction(float(w)) * a for w, a in zip(row, v) if w and a), Fraction(float(c)))
            for row, c in zip(W, b)]


def _dense(layer: Dense, v) -> list:
    return affine(layer.W, layer.b, v)


def _acting(layer, v):
    """Per unit: whether ``layer`` acts on it (False where it passes the value through)."""
    return [True] * len(v) if layer.units is None else [bool(on) for on in layer.units]


def _relu(layer: ReLU, v) -> list:
    return [a if a > 0 or not on else Fraction(0) for a, on in zip(v, _acting(layer, v))]


def _leaky_relu(layer: LeakyReLU, v) -> list:
    alpha = Fraction(float(layer.alpha))
    return [a if a >= 0 or not on else alpha * a for a, on in zip(v, _acting(layer, v))]


# the layer kinds with an exact rational semantics (a subset of nnverify.model.layers.LAYER_KINDS)
EXACT = {Dense: _dense, ReLU: _relu, LeakyReLU: _leaky_relu}


def supported(layers, max_params: int = MAX_PARAMS) -> bool:
    """True when :func:`forward` can evaluate ``layers`` exactly: every kind has an exact semantics, the
    affine layers carry no rounding error (not fused), and there are at most ``max_params`` parameters."""
    if any(type(layer) not in EXACT or (layer.is_affine and not layer.exact) for layer in layers):
        return False
    return sum(layer.n_params for layer in layers) <= max_params


def forward(layers, x) -> list:
    """The exact output (a list of Fractions) of ``layers`` at the point ``x``."""
    v = [Fraction(float(a)) for a in x]
    for layer in layers:
        v = EXACT[type(layer)](layer, v)
    return v


def violates(polys, y) -> bool:
    """True when the exact output ``y`` lies in one of the unsafe polytopes (strict rows strictly)."""
    for p in polys:
        margins = affine(p.A, -p.b, y)  # A y - b (negating a float is exact)
        if all(m < 0 if strict else m <= 0 for m, strict in zip(margins, p.strict)):
            return True
    return False
