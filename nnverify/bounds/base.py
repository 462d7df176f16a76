"""The value every bound method returns, :class:`Bounds`, and the layer loop of the forward methods,
:func:`propagate`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nnverify.fparith import valid


@dataclass(frozen=True, eq=False)
class Bounds:
    """Sound bounds of a batch of ``n`` boxes through some layers.

    * ``lower``, ``upper`` (n, outputs): every output of every point of box ``i`` lies in
      ``[lower[i], upper[i]]``, for the real-number semantics of the stored weights;
    * ``pre`` (with ``keep=True``): per layer, the ``(lower, upper)`` bounds entering it, each (n, units):
      what the split heuristics, the bounds handed to child boxes (:mod:`nnverify.bounds.prior`) and
      the exact check (:mod:`nnverify.search.milp`) use;
    * ``coef`` (with ``keep=True``, linear and crown): (n, inputs, outputs), the input coefficients of
      the outputs' lower linear bounds (a split heuristic's input; never evidence);
    * ``affine_lower``, ``affine_upper`` (with ``keep=True``, crown; the upper one only with
      ``upper_needed``): ``(coef (n, outputs, inputs), const (n, outputs))``, affine functions with
      ``coef[i, k] · x + const[i, k] <= output_k(x)`` (resp. ``>=``) at **every** point ``x`` of box
      ``i``, for the real-number value of ``coef · x`` (every rounding error of the backward pass is
      already charged to ``const``): evidence for the proved parts of a box
      (:mod:`nnverify.search.partial`).

    It unpacks as ``lower, upper``.
    """

    lower: np.ndarray
    upper: np.ndarray
    pre: tuple | None = None
    coef: np.ndarray | None = None
    affine_lower: tuple | None = None
    affine_upper: tuple | None = None

    def __iter__(self):
        return iter((self.lower, self.upper))

    def __len__(self) -> int:
        return self.lower.shape[0]

    def select(self, mask) -> Bounds:
        """The bounds of the boxes that ``mask`` (a boolean mask or indices) picks."""
        pre = None if self.pre is None else tuple((a[mask], b[mask]) for a, b in self.pre)
        coef = None if self.coef is None else self.coef[mask]
        return Bounds(self.lower[mask], self.upper[mask], pre, coef, _pick(self.affine_lower, mask),
                      _pick(self.affine_upper, mask))

    @staticmethod
    def concat(parts) -> Bounds:
        """The bounds of consecutive parts of a batch, as one."""
        parts = list(parts)
        first = parts[0]
        pre = None
        if first.pre is not None:
            pre = tuple((np.concatenate([p.pre[k][0] for p in parts]), np.concatenate([p.pre[k][1] for p in parts]))
                        for k in range(len(first.pre)))
        coef = None if first.coef is None else np.concatenate([p.coef for p in parts])
        affine = [None if getattr(first, f) is None else
                  tuple(np.concatenate([getattr(p, f)[j] for p in parts]) for j in (0, 1))
                  for f in ("affine_lower", "affine_upper")]
        return Bounds(np.concatenate([p.lower for p in parts]), np.concatenate([p.upper for p in parts]), pre, coef,
                      *affine)

    def valid(self) -> Bounds:
        """These bounds with every end that cannot bound a real number (NaN, a lower ``+inf``, an upper
        ``-inf``: overflow, see :func:`nnverify.fparith.valid`) replaced by the infinite bound on its
        side, ``pre`` included; NaN or infinite ``coef`` entries become 0 (they only steer). The affine
        bounds pass as they are: a function with a non-finite entry proves nothing where it is used."""
        pre = None if self.pre is None else tuple(valid(a, b) for a, b in self.pre)
        coef = None if self.coef is None else np.nan_to_num(self.coef, nan=0.0, posinf=0.0, neginf=0.0)
        return Bounds(*valid(self.lower, self.upper), pre, coef, self.affine_lower, self.affine_upper)


def _pick(affine, mask):
    return None if affine is None else (affine[0][mask], affine[1][mask])


def meet(bounds, known):
    """``(lower, upper)`` bounds intersected with ``known`` ones (None: as they are); NaN ends give way
    to the other side's (``fmax``/``fmin``)."""
    if known is None:
        return bounds
    return np.fmax(bounds[0], known[0]), np.fmin(bounds[1], known[1])


def propagate(layers, rules, state, apply, keep: bool = False, prior=None):
    """The layer loop of the forward bound methods (``interval``, ``linear``), written once.

    ``state`` is what a method carries from one layer to the next; its attributes ``lo`` and ``hi``
    hold the concrete bounds of the current units, (n, units) each. For each layer ``k`` in turn:

    1. the bounds are intersected with ``prior[k]`` when there is one (bounds known to hold entering
       the layer, see :mod:`nnverify.bounds.prior`);
    2. with ``keep=True`` they are recorded: ``pre[k]``;
    3. the method's rule for the layer's kind is applied: ``state = apply(rules[type(layer)], layer, state)``.

    Returns the last state and ``pre`` (a tuple, or None without ``keep``).
    """
    pre = []
    for k, layer in enumerate(layers):
        if prior is not None:
            state.lo, state.hi = meet((state.lo, state.hi), prior[k])
        if keep:
            pre.append((state.lo, state.hi))
        state = apply(rules[type(layer)], layer, state)
    return state, (tuple(pre) if keep else None)
