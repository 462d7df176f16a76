"""A property compiled against a network: the form the search, the falsifier and the exact check use.

The unsafe set ``OR_k {y : A_k y <= b_k}`` of a :class:`~nnverify.spec.property.Property` becomes one
stack of margin rows ``m = A y - b`` (every alternative's rows, in order), with

* ``strict``: the rows that are ``A y < b`` (unsafe only where ``m < 0``),
* ``layers``: the network with ``A`` and ``b`` folded into its last affine layer
  (:func:`~nnverify.bounds.margin_layers`), whose outputs are the margins,
* ``groups``: the rows of each alternative, and ``member`` the same as a 0/1 matrix (rows by
  alternatives), so that a count of rows per alternative is one matrix product.

A box is **safe** when every alternative has a row proved to exclude it (``lower > 0``; ``lower >= 0``
for a strict row) and **violated** when some alternative has every row proved to hold on it
(``upper <= 0``; ``upper < 0`` for a strict row): :meth:`CompiledProperty.classify`.

**Folded outputs.** When the network ends in an increasing activation (tanh, sigmoid) and every row of
the property can be restated on its inputs (:mod:`nnverify.search.fold`), the rows and ``layers`` are
those of the network without that layer, and ``folded`` names it. A threshold's row is then written
with the lower end of its bracket, and ``slack`` (per row, >= 0; zero otherwise) is what a proof of
safety must add: a row is excluded by ``lower > slack`` (``>= slack`` for a strict one), and the
affine lower bounds that prove parts safe are lowered by it (:meth:`CompiledProperty.excluding`).

Some properties are decided without any bound (``trivial``): with no unsafe alternative the property
holds everywhere (verified), and an alternative with no rows contains every output (violated).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nnverify.bounds import margin_layers
from nnverify.model.network import forward_layers
from nnverify.report.result import Status
from nnverify.search.fold import fold
from nnverify.spec.property import Property


@dataclass(frozen=True, eq=False)
class CompiledProperty:
    A: np.ndarray  #: (r, m) the margin rows of every alternative, stacked
    b: np.ndarray  #: (r,) their right-hand sides: the margins are ``A y - b``
    strict: np.ndarray  #: (r,) True for a row that is unsafe only where its margin is < 0
    layers: tuple | None  #: the margin layers (outputs ``A y - b``); None when there are no rows
    groups: tuple  #: per alternative, the indices of its rows
    member: np.ndarray  #: (r, k) 1.0 where row i belongs to alternative k
    trivial: Status | None  #: VERIFIED or VIOLATED when decided without bounds, else None
    slack: np.ndarray = None  #: (r,) what a proof of safety adds to each row (folded thresholds), else 0
    folded: str = ""  #: the name of the output activation folded into the rows, or ""
    inner: object = None  #: with ``folded``, the network the rows are on (the given one without its last layer)
    unsafe: tuple = ()  #: with ``folded``, the unsafe polytopes on ``inner``'s outputs

    @classmethod
    def of(cls, net, prop: Property, folding: bool = True, exact_safety: bool = False) -> CompiledProperty:
        """``prop``'s unsafe set as margin rows of ``net``'s outputs; with ``folding``, of the inputs of
        its last layer where that is exact (:mod:`nnverify.search.fold`), unless ``exact_safety`` asks
        for rows whose safety needs no slack (the MILP's) and a threshold would need one."""
        polys, slack, folded, inner = prop.unsafe, None, "", None
        restated = fold(net, prop) if folding else None
        if restated is not None and not (exact_safety and np.any(restated.slack)):
            net, polys, slack, folded = restated.net, restated.unsafe, restated.slack, restated.activation
            inner = net
        m = net.n_outputs
        A = np.vstack([p.A for p in polys]) if polys else np.zeros((0, m))
        b = np.concatenate([p.b for p in polys]) if polys else np.zeros(0)
        strict = np.concatenate([p.strict for p in polys]) if polys else np.zeros(0, dtype=bool)
        sizes = [p.A.shape[0] for p in polys]
        starts = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
        groups = tuple(np.arange(starts[k], starts[k + 1]) for k in range(len(polys)))
        member = np.zeros((A.shape[0], len(polys)))
        for k, idx in enumerate(groups):
            member[idx, k] = 1.0
        trivial = Status.VERIFIED if not polys else Status.VIOLATED if min(sizes) == 0 else None
        layers = margin_layers(net, A, b) if A.shape[0] else None
        slack = np.zeros(A.shape[0]) if slack is None else slack
        return cls(A, b, strict, layers, groups, member, trivial, slack, folded, inner, polys if folded else ())

    def classify(self, margin_lower, margin_upper):
        """Per box: (safe, violated) masks from the margin bounds (n, r). A closed row (``m <= 0``
        unsafe) is excluded by ``lower > 0`` and holds by ``upper <= 0``; a strict one (``m < 0``
        unsafe) by ``lower >= 0`` and ``upper < 0``."""
        n = margin_lower.shape[0]
        if not self.groups:
            return np.ones(n, dtype=bool), np.zeros(n, dtype=bool)
        s, c = self.strict, self.slack
        proved = np.where(s, margin_lower >= c, margin_lower > c).astype(float) @ self.member  # rows excluded
        open_ = np.where(s, margin_upper >= 0, margin_upper > 0).astype(float) @ self.member  # rows not proved
        safe = np.all(proved > 0, axis=1)
        violated = np.any(open_ == 0, axis=1) & ~safe
        return safe, violated

    def excluding(self, affine_lower):
        """Affine lower bounds ``(coef, const)`` of the margins, lowered by ``slack`` (rounded down):
        where the result is > 0 the row is excluded."""
        if affine_lower is None or not np.any(self.slack):
            return affine_lower
        coef, const = affine_lower
        return coef, np.where(self.slack > 0, np.nextafter(const - self.slack, -np.inf), const)

    def margins(self, x, y):
        """The margins at the inputs ``x`` (n, d) whose network outputs are ``y``, in float64, for ranking
        points: ``A y - b``, or with a folded output activation (rows on its inputs) the margin layers'
        pass at ``x``. NaN reads as +inf (no violation), an infinity as the largest float of its sign."""
        with np.errstate(invalid="ignore", over="ignore"):
            m = forward_layers(self.layers, x)[-1] if self.folded else y @ self.A.T - self.b
            return np.nan_to_num(m, nan=np.inf)
