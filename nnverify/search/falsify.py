"""The falsifier of a search: it looks for a counterexample and keeps one only once it is proved.

Candidates come from sampling (the centres of the boxes and uniform points in them, from the
search's random generator) and from projected gradient descent (:mod:`nnverify.search.attack`): from
the centres of the most promising unknown boxes, and from fresh starts over the whole domain. A
candidate is never trusted as it comes: :meth:`Falsifier.confirm` keeps a point as the
counterexample only when

1. it is a finite point of the property's domain and its float64 output is finite and violates;
2. a **sound** bound (interval arithmetic on the point, as a box of width zero) proves that every
   output the real-number network can give there violates: the float forward pass alone is not
   proof (``1e16 + 1 - 1e16`` is 0 in floating point);
3. for a small network (:data:`nnverify.model.exact.CONFIRM_PARAMS`), the exact evaluation in rational
   arithmetic (:mod:`nnverify.model.exact`) agrees as well.

Where the sound bound cannot tell (a tie: ``y_j == y_i`` violates ``y_j > y_i``, and a point bound is
``[-eps, eps]``), up to 16 candidates of a search are decided by the exact evaluation alone, where the
network allows it. For a property with an alternative that constrains no output, every finite output
violates, so step 1 is the proof.

Boxes that are single points are decided the same exact way (:meth:`Falsifier.decide_points`).
"""

from __future__ import annotations

import time

import numpy as np

from nnverify.bounds import get_method
from nnverify.model import exact
from nnverify.model.network import forward
from nnverify.report.result import Counterexample, Status
from nnverify.search.attack import descend, pgd
from nnverify.search.clock import Clock
from nnverify.search.compiled import CompiledProperty
from nnverify.spec.property import Property
from nnverify.spec.volume import midpoint, uniform

EXACT_TRIES = 16  # candidates per search that floating point cannot confirm, decided exactly
#: without a timeout, one random restart over the domain per this many boxes examined (with one, a
#: twentieth of the time): a search bounded by boxes alone then does the same work on any machine
RESTART_BOXES = 512


class Falsifier:
    """Counterexample search for ``prop`` on ``net`` over ``domain`` (disjoint boxes ``(los, his)``),
    drawing from ``rng`` and keeping to ``clock``; ``cex`` is the confirmed counterexample, or None."""

    def __init__(self, net, prop: Property, compiled: CompiledProperty, domain, rng, clock: Clock):
        self.net, self.prop, self.compiled = net, prop, compiled
        self.domain, self.rng, self.clock = domain, rng, clock
        self.cex = None
        self.attack_seconds = 0.0  # spent on random restarts over the domain
        self.restarts = 0  # random restarts over the domain made so far
        self.examined = 0  # unknown boxes examined so far
        # points evaluated in exact rational arithmetic (nnverify.model.exact): where the network allows, and
        # for every counterexample of a small one
        self.exact_ok = exact.supported(net.layers)
        self.exact_small = exact.supported(net.layers, exact.CONFIRM_PARAMS)
        self.exact_tries = EXACT_TRIES
        # with a folded output activation (nnverify.search.fold), a tie on its inputs is decided exactly
        # on the network without it: its violation-side rows imply the original ones (for confirming a
        # violation only; a point that does not violate them may still violate the original property)
        self.exact_folded = bool(compiled.folded) and not self.exact_ok and exact.supported(compiled.inner.layers)

    # ---- the sound check ----
    def violates_exactly(self, x) -> bool:
        """The point ``x`` violates, in exact rational arithmetic (only where ``self.exact_ok``)."""
        return exact.violates(self.prop.unsafe, exact.forward(self.net.layers, x))

    def violates_folded(self, x) -> bool:
        """The point ``x`` violates the folded rows on the network without its output activation, in
        exact rational arithmetic (only where ``self.exact_folded``): then it violates the property."""
        return exact.violates(self.compiled.unsafe, exact.forward(self.compiled.inner.layers, x))

    def confirm(self, x):
        """Keep the first point of ``x`` (n, d) that provably violates, as the counterexample."""
        if self.cex is not None or x.shape[0] == 0 or self.compiled.trivial is Status.VERIFIED:
            return
        x = x[self.prop.in_domain(x)]
        y = forward(self.net, x)
        hit = np.flatnonzero(self.prop.violates(y) & np.all(np.isfinite(y), axis=1))
        if hit.size == 0:
            return
        pts = x[hit[:64]]
        if self.compiled.trivial is Status.VIOLATED:
            ok = np.arange(pts.shape[0])
        else:  # the float forward pass is not proof: a sound bound on the point box must agree,
            _, sure = self.compiled.classify(*get_method("interval")(self.compiled.layers, pts, pts))
            ok = np.flatnonzero(sure)
            if ok.size and self.exact_small:  # and, for a small network, the exact evaluation too
                ok = ok[:1] if self.violates_exactly(pts[ok[0]]) else ok[:0]
            elif not ok.size and self.exact_tries > 0 and (self.exact_ok or self.exact_folded):
                # floating point cannot tell (a tie): decide a few candidates exactly
                for k in range(min(pts.shape[0], 4)):
                    self.exact_tries -= 1
                    if self.violates_exactly(pts[k]) if self.exact_ok else self.violates_folded(pts[k]):
                        ok = np.array([k])
                        break
        if ok.size:
            i = hit[ok[0]]
            self.cex = Counterexample(x[i].copy(), y[i].copy())

    def decide_points(self, x) -> np.ndarray:
        """Per point of ``x`` (n, d), boxes of width zero: True where it violates, in exact rational
        arithmetic (only where ``self.exact_ok``); the first violating one is a counterexample."""
        bad = np.zeros(x.shape[0], dtype=bool)
        for k in range(x.shape[0]):
            bad[k] = self.violates_exactly(x[k])
            if bad[k] and self.cex is None:
                self.cex = Counterexample(x[k].copy(), forward(self.net, x[k]))
        return bad

    # ---- candidates ----
    def start(self):
        """Before any bisection: the centres and uniform points of the domain's boxes, then, unless the
        property is trivial, gradient descent in each box until a counterexample or the timeout."""
        los, his = self.domain
        self.confirm(self.sample(los, his, max(1, 256 // los.shape[0])))
        if self.cex is None and self.compiled.trivial is None:
            for lo, hi in zip(los, his):
                self.attack(lo, hi)
                if self.cex is not None or self.clock.expired():
                    break

    def examine(self, lower, upper, y, hit):
        """The unknown boxes ``[lower, upper]`` of a round, with the network's outputs ``y`` at their
        centres and the first unsafe alternative each centre lies in (``hit``, -1 for none; both from
        :class:`~nnverify.search.kernel.Kernel`). Until a counterexample is found, violating centres and
        a uniform point of each box are confirmed, then :meth:`falsify` runs."""
        self.examined += lower.shape[0]
        centres = midpoint(lower, upper)
        if self.cex is None:
            randoms = uniform(lower, upper, self.rng.random(lower.shape))
            self.confirm(np.concatenate([centres[hit >= 0], randoms]))
        if self.cex is None:
            self.falsify(lower, upper, self.compiled.margins(centres, y))

    def falsify(self, lower, upper, margins, k: int = 64, steps: int = 12):
        """A few gradient steps from the centres of the ``k`` most promising unknown boxes of each
        alternative (smallest largest margin at the centre; ``margins`` are the centres' margins),
        each kept in its box."""
        for rows in self.compiled.groups:
            score = margins[:, rows].max(axis=1)
            pick = np.argsort(score)[:k]
            lo, hi = lower[pick], upper[pick]
            x, v = descend(self.compiled.layers, rows, midpoint(lo, hi), lo, hi, steps,
                           deadline=self.clock.deadline(0.05))
            self.confirm(x[v <= 0])
            if self.cex is not None:
                return
        # and fresh random restarts over the whole domain, for tiny violated regions far from any small
        # box, until they have had a twentieth of the time spent so far (without a timeout: one per
        # RESTART_BOXES boxes examined, so that the search does not depend on the machine's speed)
        while self.cex is None and self.restart_due():
            t0 = time.perf_counter()
            j = int(self.rng.integers(len(self.domain[0])))
            self.attack(self.domain[0][j], self.domain[1][j], starts=128)
            self.attack_seconds += time.perf_counter() - t0
            self.restarts += 1

    def restart_due(self) -> bool:
        """Whether another random restart over the domain is due now."""
        if self.clock.timeout is None:
            return self.restarts * RESTART_BOXES <= self.examined
        return self.attack_seconds <= 0.05 * self.clock.elapsed()

    def attack(self, lower, upper, starts: int = 64):
        """Projected gradient descent from ``starts`` points of one box; a violation found is confirmed."""
        x, v = pgd(self.compiled.layers, self.compiled.groups, lower, upper, self.rng, starts=starts,
                   deadline=self.clock.deadline(0.05))
        self.confirm(x[v <= 0])

    def evaluate(self, pts, deadline, chunk: int = 256):
        """Which points of ``pts`` violate (float64), for those evaluated before ``deadline`` (at least one
        chunk: the hits cover a prefix of ``pts``); a violating one is confirmed as a counterexample."""
        hits = []
        for s in range(0, pts.shape[0], chunk):
            if hits and deadline is not None and time.perf_counter() > deadline:
                break
            hits.append(self.prop.violates(forward(self.net, pts[s:s + chunk])))
        hits = np.concatenate(hits) if hits else np.zeros(0, dtype=bool)
        self.confirm(pts[:hits.size][hits])
        return hits

    def sample(self, lower, upper, per_box: int):
        """The centre of each box, then ``per_box`` rounds of one uniform point in each."""
        pts = [midpoint(lower, upper)]
        for _ in range(per_box):
            pts.append(uniform(lower, upper, self.rng.random(lower.shape)))
        return np.concatenate(pts)
