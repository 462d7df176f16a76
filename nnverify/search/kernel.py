"""The work of a round that each box's own data decides, run on every part of a batch.

A round of the search (:mod:`nnverify.search.engine`) bounds a batch, classifies its boxes, and cuts
the unknown ones. Most of that depends on nothing but the box, its bounds and the property: the
bounds themselves, the verdicts, the network at the box's centre (which alternative it lies in), the
side to cut (the split heuristic), the halves, the bounds each half inherits
(:mod:`nnverify.bounds.prior`) and the parts of each half its parent's affine bounds prove
(:mod:`nnverify.search.partial`). :class:`Kernel` does all of it for any rows of a batch, so the
pools of :mod:`nnverify.search.parallel` and :mod:`nnverify.search.ray_pool` run it on their parts
(it has a bound method's call, plus the boxes' depths) and :meth:`Worked.concat` puts the parts back
together in the order one process would have given. What needs the search's state stays in the
search: the ledger, the frontier, the falsifier's confirmations and attacks, and the boxes that
cannot be cut (settled there, with the bounds :class:`Worked` keeps for them).

Before, only the bounds ran in the pool: measuring a violation rate, the rest (the children's
half-space shares alone are a quarter of a search on the retraction policies) ran in one process
while the workers waited, and two cores bounded hardly more boxes than one (docs/benchmarks.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nnverify.bounds.base import Bounds
from nnverify.bounds.prior import to_float32
from nnverify.model.network import forward
from nnverify.search.partial import proved_fractions
from nnverify.search.split import bisect, target_rows
from nnverify.spec.volume import midpoint


def proved_parts(compiled, affine_lower, affine_upper, lower, upper):
    """(n, 2): lower bounds of the fractions of the boxes proved safe and proved violated by the affine
    bounds of their margin rows (:func:`nnverify.search.partial.proved_fractions`, the rows lowered by
    ``compiled``'s slack)."""
    return np.stack(proved_fractions(compiled.excluding(affine_lower), affine_upper, compiled.groups, lower, upper),
                    axis=1)


def frontier_rows(prior_rows, fractions, partial: bool):
    """The frontier's row per box: the packed bounds it inherits (``prior_rows``), then, measuring a
    rate (``partial``), the fractions of it proved safe and violated (n, 2; None for none yet), rounded
    down to float32."""
    if not partial:
        return prior_rows
    if fractions is None:
        fractions = np.zeros((prior_rows.shape[0], 2))
    return np.concatenate([prior_rows, to_float32(fractions, -1)], axis=1)


def alternative_hit(unsafe, y):
    """Per output row of ``y``: the index of the first unsafe polytope of ``unsafe`` it lies in, or -1."""
    hit = np.full(y.shape[0], -1)
    for k, p in reversed(list(enumerate(unsafe))):
        hit[p.contains(y)] = k
    return hit


def violated_corners(coef, violated, lower, upper, most: int = 8):
    """(j, rows, d): for the first ``most`` boxes with a part proved violated (``violated > 0``), the
    corners that minimise each row's upper affine bound (``coef`` (n, rows, d)); one of them lies in
    that part, for a one-row alternative."""
    i = np.nonzero(violated > 0)[0][:most]
    return np.where(coef[i] > 0, lower[i][:, None, :], upper[i][:, None, :])


@dataclass(frozen=True, eq=False)
class Half:
    """One half of each box that is cut (the lower halves, or the upper ones), in the boxes' order."""

    lower: np.ndarray  #: (k, d)
    upper: np.ndarray  #: (k, d)
    depth: np.ndarray  #: (k,)
    extra: np.ndarray  #: (k, width): the frontier row (the parent's packed bounds, then its proved fractions)
    corners: np.ndarray  #: (j, rows, d): for the first boxes with a part proved violated, the corners to try

    @staticmethod
    def concat(parts) -> Half:
        parts = list(parts)
        return Half(*(np.concatenate([getattr(p, f) for p in parts]) for f in
                      ("lower", "upper", "depth", "extra", "corners")))


@dataclass(frozen=True, eq=False)
class Worked:
    """What :class:`Kernel` found for the boxes of a batch (or of one part of it)."""

    safe: np.ndarray  #: (n,) proved safe
    violated: np.ndarray  #: (n,) proved violated
    outputs: np.ndarray  #: (u, outputs): the network at the centre of each unknown box (float64)
    hit: np.ndarray  #: (u,) the first unsafe alternative that centre lies in, or -1
    leaf: np.ndarray  #: (u,) the unknown boxes that are not cut (see :func:`~nnverify.search.split.bisect`)
    leaf_bounds: Bounds  #: their bounds
    low: Half  #: the lower halves of the others
    high: Half  #: their upper halves

    @staticmethod
    def concat(parts) -> Worked:
        """The results of consecutive parts of a batch, as one: each field in the batch's order, the
        lower halves of all parts before the upper halves, as :func:`~nnverify.search.split.bisect` orders
        them for one batch."""
        parts = list(parts)
        cat = {f: np.concatenate([getattr(p, f) for p in parts]) for f in ("safe", "violated", "outputs", "hit", "leaf")}
        return Worked(**cat, leaf_bounds=Bounds.concat(p.leaf_bounds for p in parts),
                      low=Half.concat(p.low for p in parts), high=Half.concat(p.high for p in parts))

    def children(self):
        """``(lower, upper, depth, extra)`` of the cut boxes' halves: the lower halves, then the upper ones."""
        return tuple(np.concatenate([getattr(self.low, f), getattr(self.high, f)]) for f in
                     ("lower", "upper", "depth", "extra"))

    def corners(self, most: int = 8) -> np.ndarray:
        """(j, d): the corners of the first ``most`` halves with a part proved violated that minimise
        each upper affine bound (one of them lies in that part, for a one-row alternative)."""
        c = np.concatenate([self.low.corners, self.high.corners])[:most]
        return c.reshape(-1, c.shape[2])


@dataclass(frozen=True, eq=False)
class Kernel:
    """The per-box work of a round (see the module docstring), as a function of a batch's rows with
    the call of a bound method (``layers, lower, upper, keep, upper_needed, prior``) plus the boxes'
    ``depth`` (required); ``keep`` has no effect (the work needs the bounds kept). Pickled to the
    workers of a pool: every field is data or a module-level function."""

    bound: object  #: the bound method (a value of nnverify.bounds.METHODS)
    compiled: object  #: the CompiledProperty
    net: object  #: the network, for its outputs at the centres
    unsafe: tuple  #: the property's unsafe polytopes (on ``net``'s outputs)
    heuristic: object  #: the split heuristic (a value of nnverify.search.split.SPLITS)
    scale: np.ndarray  #: the domain's sides, for the heuristics
    prior: object  #: the Prior that packs the bounds a child inherits
    partial: bool  #: compute the proved parts of each half
    max_depth: int

    def __call__(self, layers, lower, upper, keep: bool = True, upper_needed: bool = True, prior=None, *,
                 depth) -> Worked:
        bounds = self.bound(layers, lower, upper, keep=True, upper_needed=upper_needed, prior=prior)
        safe, violated = self.compiled.classify(bounds.lower, bounds.upper)
        unknown = ~(safe | violated)
        rows, d = self.compiled.A.shape[0], lower.shape[1]
        if not unknown.any():
            none = np.zeros(0, dtype=bool)
            half = Half(np.zeros((0, d)), np.zeros((0, d)), np.zeros(0, dtype=depth.dtype),
                        frontier_rows(self.prior.root(0), None, self.partial), np.zeros((0, rows, d)))
            return Worked(safe, violated, np.zeros((0, self.net.n_outputs)), np.zeros(0, dtype=np.int64), none,
                          bounds.select(none), half, half)
        lower, upper, depth = lower[unknown], upper[unknown], depth[unknown]
        if not unknown.all():
            bounds = bounds.select(unknown)
        y = forward(self.net, midpoint(lower, upper))
        hit = alternative_hit(self.unsafe, y)
        targets = target_rows(bounds.lower, bounds.upper, self.compiled.groups, hit)
        dims = self.heuristic(layers, lower, upper, self.scale, targets, bounds)
        halves = bisect(lower, upper, depth, dims, self.max_depth)
        parents = bounds.select(~halves.leaf)
        handed = self.prior.pack(parents.pre)
        k = handed.shape[0]
        sides = (slice(0, k), slice(k, 2 * k))  # the lower halves, then the upper ones: see bisect
        fractions, corners = None, [np.zeros((0, rows, d))] * 2
        if self.partial and parents.affine_lower is not None:  # the parents' affine bounds hold on each half
            twice = [None if a is None else (np.concatenate([a[0], a[0]]), np.concatenate([a[1], a[1]]))
                     for a in (parents.affine_lower, parents.affine_upper)]
            fractions = proved_parts(self.compiled, *twice, halves.lower, halves.upper)
            if twice[1] is not None:
                corners = [violated_corners(twice[1][0][s], fractions[s, 1], halves.lower[s], halves.upper[s])
                           for s in sides]
        low, high = (Half(halves.lower[s], halves.upper[s], halves.depth[s],
                          frontier_rows(handed, None if fractions is None else fractions[s], self.partial), corners[j])
                     for j, s in enumerate(sides))
        return Worked(safe, violated, y, hit, halves.leaf, bounds.select(halves.leaf), low, high)

