"""Folding a trailing increasing activation out of a property, instead of relaxing it.

A network that ends in an element-wise, strictly increasing activation ``y = s(z)`` (tanh, sigmoid)
can be verified on its pre-activations ``z``: the unsafe rows of a property become rows on ``z``,

* a comparison ``c y_j - c y_i <= 0`` (``c > 0``; ``<`` too) is ``c z_j - c z_i <= 0``, exactly, since
  ``s`` is strictly increasing;
* a threshold ``a y_j <= b`` is ``y_j <= t`` with ``t = b / a`` (``a > 0``; ``y_j >= t`` for ``a < 0``),
  and that is ``z_j <= theta`` with ``theta = s^-1(t)``, a real number that floating point does not
  hold. So two floats bracket it, ``theta_lo <= theta <= theta_hi``, each certified by the sound
  interval rule of the activation itself (:data:`nnverify.bounds.interval.IBP`): ``s(theta_lo) <= t``
  and ``s(theta_hi) >= t`` in real arithmetic. The row on ``z`` is written with ``theta_lo``
  (``z_j - theta_lo``, or ``theta_hi - z_j`` for ``y_j >= t``): where it is ``<= 0`` the original row
  holds, so a violation proved on it is one of the network. Where it exceeds ``slack = theta_hi -
  theta_lo`` (rounded up) the original row is excluded, so a proof of safety asks for that much more;
  :class:`~nnverify.search.compiled.CompiledProperty` charges it.

Rows of any other shape (two outputs with other weights, three outputs), a threshold at or outside
the ends of the activation's open image (``±1`` for tanh, ``0`` and ``1`` for sigmoid) and a threshold
that cannot be bracketed leave the property as it is: the activation is then relaxed like any other
layer. (A sigmoid threshold below the smallest normal, ``2.2e-308``, cannot be: the sound rule widens
by that much. Near the image's ends the bracket is sound but wide, about ``16u / s'(theta)``.) Counterexamples
are still confirmed on the whole network and the original property.

A **softmax** (or log-softmax) head keeps the order of its inputs, though it is not element-wise:
``y_j / y_i = exp(x_j - x_i)``, so a comparison ``c y_j - c y_i <= 0`` is ``c x_j - c x_i <= 0``
exactly (argmax properties of a policy's probabilities are those of its logits), and through a
log-softmax every row whose weights sum to zero is the same row of the logits. A threshold on a
probability is not restated: the softmax is then bounded by its own sound interval rule
(:data:`nnverify.bounds.interval.IBP`).

A layer acting on some units only (its ``units`` mask) passes the others through: a row reading
passed units only is kept as it is, one mixing passed and acted-on units is not restated.

:data:`FOLDS` maps the layer kinds that can be folded to their rule.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from nnverify.bounds.interval import IBP
from nnverify.fparith import up
from nnverify.model.layers import Sigmoid, Softmax, Tanh
from nnverify.model.network import Network
from nnverify.spec.property import Polytope, Property

STEPS = 400  # nudges tried to certify a bracket end (each step 8 times the last: from 2**-1074 past 1)


@dataclass(frozen=True, eq=False)
class Folded:
    """``prop`` on ``net``, restated on the pre-activations of its last layer."""

    net: Network  #: the network without its last layer
    unsafe: tuple  #: the unsafe polytopes on ``net``'s outputs (thresholds at their lower bracket end)
    slack: np.ndarray  #: per row (stacked as the polytopes are), what a proof of safety must add
    activation: str  #: the name of the folded layer ("Tanh"; several: "Softmax, Tanh", the last layer first)


def fold(net: Network, prop: Property) -> Folded | None:
    """``prop`` restated on the inputs of ``net``'s last layer, when that is a layer of :data:`FOLDS`
    and every row of the property can be restated; else None (the layer is relaxed). Then the same
    for the layer before, as long as the last one is foldable (a network ending in one activation layer
    per kind, as a graph's heads become: see ``units`` in :mod:`nnverify.model.layers`), except that a
    row already carrying a slack is not restated twice."""
    layers, polys, slack, names = net.layers, prop.unsafe, None, []
    while len(layers) >= 2 and type(layers[-1]) in FOLDS and polys:
        restated = _restate(layers[-1], polys, slack)
        if restated is None:
            break
        polys, slack = restated
        names.append(layers[-1].name)
        layers = layers[:-1]
    if not names:
        return None
    inner = Network(layers, net.input_shape, net.input_name, net.output_name, net.source)
    return Folded(inner, polys, slack, ", ".join(names))


def _restate(last, polys, slack):
    """Every row of ``polys`` restated on the inputs of ``last`` (``slack``: per stacked row, what the
    rows carry already, or None), with the new slacks; or None."""
    rule = FOLDS[type(last)]
    size = polys[0].A.shape[1]
    acting = np.ones(size, dtype=bool) if last.units is None else last.units
    out, slacks, at = [], [], 0
    for poly in polys:
        rows = []
        for a, b in zip(poly.A, poly.b):
            nz = np.flatnonzero(a)
            carried = 0.0 if slack is None else float(slack[at])
            at += 1
            if not np.any(acting[nz]):  # a row of passed units only (or a constant row): as it is
                rows.append((a, b, carried))
            elif carried or not np.all(acting[nz]):  # a slack already, or passed and acted-on units mixed
                return None
            else:
                rows.append(rule(last, a, b))
            if rows[-1] is None:
                return None
        out.append(Polytope(np.array([r[0] for r in rows]).reshape(-1, size), np.array([r[1] for r in rows]),
                            poly.strict))
        slacks.extend(r[2] for r in rows)
    return tuple(out), np.array(slacks, dtype=np.float64)


def _fold_order(layer, a, b):
    """One row ``a · y <= b`` through a Softmax (all of whose units the row reads): a comparison ``c
    y_j - c y_i`` against 0 is the same comparison of the inputs, exactly (``y_j / y_i = exp(x_j -
    x_i)``); through a LogSoftmax so is any row whose weights sum to zero (``a · y = a · x - (sum a)
    logsumexp(x)``), computed exactly. Any other row (a threshold on a probability) is not restated."""
    nz = np.flatnonzero(a)
    if nz.size == 2 and b == 0 and a[nz[0]] == -a[nz[1]]:
        return a, b, 0.0
    if layer.log and sum(Fraction(float(v)) for v in a[nz]) == 0:
        return a, b, 0.0
    return None


def _fold_increasing(layer, a, b):
    """One row ``a · y <= b`` through a strictly increasing element-wise ``layer``: ``(a', b', slack)``
    on its inputs, or None."""
    nz = np.flatnonzero(a)
    if nz.size == 0:  # a constant row: decided the same way on either side of the layer
        return a, b, 0.0
    if nz.size == 2 and b == 0 and a[nz[0]] == -a[nz[1]]:  # a comparison: exact
        return a, b, 0.0
    if nz.size != 1:
        return None
    j = nz[0]
    coef = a[j]
    t = b / coef
    if not np.isfinite(t):
        return None
    t_lo = t_hi = t
    if Fraction(float(t)) != Fraction(float(b)) / Fraction(float(coef)):  # the division rounded
        t_lo, t_hi = np.nextafter(t, -np.inf), np.nextafter(t, np.inf)
    low, high = layer.image
    if not (low < t_lo and t_hi < high):  # at or beyond the image's ends: left to the relaxation
        return None
    theta_lo, theta_hi = _below(layer, t_lo), _above(layer, t_hi)
    if theta_lo is None or theta_hi is None:
        return None
    slack = up(theta_hi - theta_lo)
    row = np.zeros_like(a)
    if coef > 0:  # unsafe y_j <= t: z_j - theta <= 0
        row[j] = 1.0
        return row, theta_lo, slack
    row[j] = -1.0  # unsafe y_j >= t: theta - z_j <= 0, written -z_j - (-theta_hi)
    return row, -theta_hi, slack


def _certified(layer, theta):
    """A sound interval ``[lo, hi]`` of the real ``layer(theta)``: the function itself, whatever units the
    layer acts on (with a ``units`` mask its rule would pass a one-unit input through)."""
    whole = dataclasses.replace(layer, units=None)
    lo, hi = IBP[type(whole)](whole, np.array([[theta]]), np.array([[theta]]))
    return float(lo[0, 0]), float(hi[0, 0])


def _below(layer, t):
    """A float ``theta`` with ``layer(theta) <= t`` in real arithmetic, close to the inverse, or None."""
    return _bracket_end(layer, t, -1)


def _above(layer, t):
    """A float ``theta`` with ``layer(theta) >= t`` in real arithmetic, close to the inverse, or None."""
    return _bracket_end(layer, t, +1)


def _bracket_end(layer, t, side: int):
    """From the float inverse of ``t``, step ``theta`` towards ``side`` (-1: down, +1: up) until the
    sound interval of ``layer(theta)`` lies on that side of ``t``; None if it never does."""
    theta = float(layer.inverse(np.float64(t)))
    step = max(abs(theta) * 2.0**-52, 2.0**-1074)
    for _ in range(STEPS):
        if not np.isfinite(theta):
            return None
        lo, hi = _certified(layer, theta)
        if (hi <= t) if side < 0 else (lo >= t):
            return theta
        theta += side * step
        step *= 8
    return None


FOLDS = {
    Tanh: _fold_increasing,
    Sigmoid: _fold_increasing,
    Softmax: _fold_order,
}
