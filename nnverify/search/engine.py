"""The verification engine: batched bisection of the input domain and the violation rate.

Each round takes a batch of boxes from the frontier and bounds the property margins ``A y - b`` on
them. A box is

* **safe** when every unsafe alternative has a margin row proved positive on all of the box
  (``>= 0`` for a strict row, see :mod:`nnverify.spec`),
* **violated** when some alternative has every margin row proved ``<= 0`` on all of the box
  (``< 0`` for a strict row),
* **unknown** otherwise: its centre and a random point are evaluated (a violating point, confirmed
  by a sound point evaluation, is a counterexample), then it is bisected along the dimension the split
  heuristic picks, unless it is at ``max_depth``.

Batches are sized to about a second of work (up to ``batch_size``) and bounded on every core
(:mod:`nnverify.search.parallel`); each child box carries the bounds its parent proved (:mod:`nnverify.bounds.prior`).

Volumes are shares of the domain (:mod:`nnverify.spec.volume`: the union of the property's boxes, cut into
disjoint pieces, over its non-degenerate inputs), kept by the :class:`~nnverify.search.ledger.Ledger`:
``lower`` is the share proved violated and ``upper`` one minus the share proved safe, both rounded
outward. What is left when the budget runs out (depth, boxes, time, Ctrl-C) counts on the unsafe
side of ``upper``, never as safe. Bounds that are not finite (huge boxes) prove nothing: such a box
stays unknown and is split.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from nnverify.bounds import get_method, margin_layers
from nnverify.bounds.prior import Prior
from nnverify.errors import OptionsError, PropertyError
from nnverify.model import exact
from nnverify.model.load import load_model
from nnverify.model.network import Dense, forward
from nnverify.report.result import Counterexample, Result
from nnverify.search.attack import descend, pgd
from nnverify.search.frontier import Frontier
from nnverify.search.ledger import Ledger
from nnverify.search.milp import decide_box, require_supported
from nnverify.search.parallel import ParallelBound, default_jobs
from nnverify.search.split import SPLITS, target_rows
from nnverify.spec.property import Property
from nnverify.spec.volume import Domain, disjoint, midpoint, sides, uniform

PRIOR_BYTES = 512 << 20  # memory for the bounds the waiting boxes carry; beyond it the search goes depth first
BATCH_BYTES = 512 << 20  # about the most memory one batch's bounds may take


@dataclass(frozen=True)
class VerifyOptions:
    """The long tail of options of :func:`verify`; every field has a working default."""

    method: str = "crown"  #: bound method, a key of nnverify.bounds.METHODS (interval, linear, crown)
    split: str = "smear"  #: split heuristic, a key of nnverify.search.split.SPLITS (smear, coef, widest)
    timeout: float | None = 60.0  #: seconds for this property; None for no limit
    max_depth: int = 64  #: a box bisected this many times is left unknown
    max_boxes: int | None = None  #: stop after bounding this many boxes; None for no limit
    precision: float = 1e-3  #: stop once upper - lower <= precision (0: run until decided)
    decide: bool = False  #: stop at the first confirmed counterexample or the proof
    batch_size: int = 4096  #: the most boxes bounded together (batches are sized to about a second of work)
    samples: int = 4096  #: uniform samples for the statistical estimate of the unknown part
    seed: int = 0  #: seed of the sampling
    max_frontier: int = 1 << 20  #: above this many waiting boxes (fewer if their bounds pass PRIOR_BYTES) the search goes depth first
    keep_boxes: bool = False  #: keep the safe, violated and unknown boxes in Result.regions
    complete: bool = False  #: decide boxes left at max_depth exactly (MILP, ReLU networks; see nnverify.search.milp)
    jobs: int | None = None  #: processes that bound each batch (nnverify.search.parallel); None: every core (Linux)

    def validated(self) -> VerifyOptions:
        """These options, once every field is checked (an OptionsError names the first bad one)."""
        get_method(self.method)
        if self.split not in SPLITS:
            raise OptionsError(f"unknown split heuristic {self.split!r}; choose one of {', '.join(sorted(SPLITS))}")
        if self.timeout is not None and not (isinstance(self.timeout, (int, float)) and self.timeout > 0):
            raise OptionsError(f"timeout must be a positive number of seconds, got {self.timeout}")
        if not (isinstance(self.max_depth, int) and self.max_depth >= 0):
            raise OptionsError(f"max_depth must be a whole number >= 0, got {self.max_depth}")
        if not (0 <= self.precision <= 1):
            raise OptionsError(f"precision must lie in [0, 1], got {self.precision}")
        if self.jobs is not None and not (isinstance(self.jobs, int) and self.jobs >= 1):
            raise OptionsError(f"jobs must be a whole number >= 1 (or None for every core), got {self.jobs}")
        for name, least in (("batch_size", 1), ("samples", 0), ("seed", 0), ("max_frontier", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < least:
                raise OptionsError(f"{name} must be a whole number >= {least}, got {value!r}")
        if self.max_boxes is not None and (isinstance(self.max_boxes, bool) or
                                           not isinstance(self.max_boxes, (int, np.integer)) or self.max_boxes < 1):
            raise OptionsError(f"max_boxes must be a whole number >= 1 (or None for no limit), got {self.max_boxes!r}")
        return self


class _Spec:
    """A property compiled against a network: stacked margin rows and their grouping."""

    def __init__(self, net, prop: Property):
        m = net.n_outputs
        polys = prop.unsafe
        A = np.vstack([p.A for p in polys]) if polys else np.zeros((0, m))
        b = np.concatenate([p.b for p in polys]) if polys else np.zeros(0)
        self.A, self.b = A, b
        self.strict = np.concatenate([p.strict for p in polys]) if polys else np.zeros(0, dtype=bool)
        self.layers = margin_layers(net, A, b) if A.shape[0] else None
        sizes = [p.A.shape[0] for p in polys]
        starts = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
        self.groups = [np.arange(starts[k], starts[k + 1]) for k in range(len(polys))]
        self.member = np.zeros((A.shape[0], len(polys)))
        for k, idx in enumerate(self.groups):
            self.member[idx, k] = 1.0
        # Decided without bounds: nothing is unsafe, or an alternative constrains no output at all.
        self.trivial = "safe" if not polys else "violated" if min(sizes) == 0 else None

    def classify(self, margin_lower, margin_upper):
        """Per box: (safe, violated) masks from the margin bounds. A closed row (``m <= 0`` unsafe) is
        excluded by ``lower > 0`` and holds by ``upper <= 0``; a strict one (``m < 0`` unsafe) by
        ``lower >= 0`` and ``upper < 0``."""
        n = margin_lower.shape[0]
        if not self.groups:
            return np.ones(n, dtype=bool), np.zeros(n, dtype=bool)
        s = self.strict
        proved = np.where(s, margin_lower >= 0, margin_lower > 0).astype(float) @ self.member  # rows excluded
        open_ = np.where(s, margin_upper >= 0, margin_upper > 0).astype(float) @ self.member  # rows not proved
        safe = np.all(proved > 0, axis=1)
        violated = np.any(open_ == 0, axis=1) & ~safe
        return safe, violated


def verify(net, prop: Property, options: VerifyOptions | None = None, progress=None, **overrides) -> Result:
    """Verify ``prop`` on ``net`` by bisection; see :class:`VerifyOptions` for the budget.

    ``verify(net, prop, method="interval", timeout=10)`` works as a shorthand for options. ``progress``,
    if given, is called as ``progress(resolved_fraction, boxes, seconds)`` after every batch.
    """
    opts = replace(options or VerifyOptions(), **overrides).validated()
    net = load_model(net)
    prop.check_model(net)
    return _Search(net, prop, opts, progress).run()


class _Search:
    def __init__(self, net, prop, opts, progress):
        self.net, self.prop, self.opts, self.progress = net, prop, opts, progress
        self.spec = _Spec(net, prop)
        jobs = default_jobs() if opts.jobs is None else opts.jobs
        self.bound = ParallelBound(get_method(opts.method), jobs)
        self.split = SPLITS[opts.split]
        self.rng = np.random.default_rng(opts.seed)
        los = np.array([b.lower for b in prop.domain])
        his = np.array([b.upper for b in prop.domain])
        with np.errstate(over="ignore"):
            widths = his - los
        dims = np.flatnonzero(np.any(widths > 0, axis=0))
        if np.any(widths[:, dims] == 0):
            fixed = sorted({int(i) for i in dims if np.any(widths[:, i] == 0)})
            raise PropertyError(f"property {prop.name!r}: its input boxes fix different inputs ({fixed} are "
                                "fixed in some boxes only); give every box the same fixed inputs")
        los, his = disjoint(los, his, dims, f"property {prop.name!r}")
        self.domain = (los, his)  # disjoint pieces of the union of the property's boxes
        volume = Domain(los, his)
        span, _ = sides(los.min(axis=0), his.max(axis=0))  # the bounding box's sides, for split heuristics
        self.scale = np.where(span > 0, span, 1.0)
        self.ledger = Ledger(volume, net.n_inputs, self.rng, opts.keep_boxes, opts.complete)
        if opts.complete and self.spec.layers is not None:
            require_supported(self.spec.layers)
        # each waiting box carries the bounds its parent proved (nnverify.bounds.prior), within a memory budget
        self.prior = Prior(self.spec.layers, net.n_inputs) if self.spec.layers is not None else None
        width = self.prior.width if self.prior is not None else 0
        cap = opts.max_frontier if width == 0 else min(opts.max_frontier, max(PRIOR_BYTES // (4 * width), 1024))
        self.frontier = Frontier(net.n_inputs, cap, width)
        self.frontier.push(los, his, 0, None if self.prior is None else self.prior.root(los.shape[0]))
        self.box_bytes = _box_bytes(self.spec.layers, net.n_inputs, opts.method) + 16 * net.n_inputs + 4 * width
        self.attack_seconds = 0.0
        self.boxes = 0
        self.cex = None
        # points evaluated in exact rational arithmetic (nnverify.model.exact): where the network allows, and for
        # every counterexample of a small one; up to 16 candidates that floating point cannot confirm
        self.exact_ok = exact.supported(net.layers)
        self.exact_small = exact.supported(net.layers, exact.CONFIRM_PARAMS)
        self.exact_tries = 16
        self.start = time.perf_counter()

    # ---- points ----
    def violates_exactly(self, x) -> bool:
        """The point ``x`` violates, in exact rational arithmetic (only where ``self.exact_ok``)."""
        return exact.violates(self.prop.unsafe, exact.forward(self.net.layers, x))

    def confirm(self, x):
        """Keep the first point of ``x`` (n, d) that provably violates, as the counterexample."""
        if self.cex is not None or x.shape[0] == 0 or self.spec.trivial == "safe":
            return
        x = x[self.prop.in_domain(x)]
        y = forward(self.net, x)
        hit = np.flatnonzero(self.prop.violates(y) & np.all(np.isfinite(y), axis=1))
        if hit.size == 0:
            return
        pts = x[hit[:64]]
        if self.spec.trivial == "violated":
            ok = np.arange(pts.shape[0])
        else:  # the float forward pass is not proof: a sound bound on the point box must agree,
            _, sure = self.spec.classify(*get_method("interval")(self.spec.layers, pts, pts))
            ok = np.flatnonzero(sure)
            if ok.size and self.exact_small:  # and, for a small network, the exact evaluation too
                ok = ok[:1] if self.violates_exactly(pts[ok[0]]) else ok[:0]
            elif not ok.size and self.exact_tries > 0 and self.exact_ok:
                # floating point cannot tell (a tie): decide a few candidates exactly
                for k in range(min(pts.shape[0], 4)):
                    self.exact_tries -= 1
                    if self.violates_exactly(pts[k]):
                        ok = np.array([k])
                        break
        if ok.size:
            i = hit[ok[0]]
            self.cex = Counterexample(x[i].copy(), y[i].copy())

    def falsify(self, lower, upper, margins, k: int = 64, steps: int = 12):
        """A few gradient steps from the centres of the ``k`` most promising unknown boxes of each
        alternative (smallest largest margin at the centre; ``margins`` are the centres' ``A y - b``),
        each kept in its box."""
        for rows in self.spec.groups:
            score = margins[:, rows].max(axis=1)
            pick = np.argsort(score)[:k]
            lo, hi = lower[pick], upper[pick]
            x, v = descend(self.spec.layers, rows, midpoint(lo, hi), lo, hi, steps, deadline=self.deadline(0.05))
            self.confirm(x[v <= 0])
            if self.cex is not None:
                return
        # and fresh random restarts over the whole domain, for tiny violated regions far from any small
        # box, until they have had a twentieth of the time spent so far
        while self.cex is None and self.attack_seconds <= 0.05 * self.elapsed():
            t0 = time.perf_counter()
            j = int(self.rng.integers(len(self.domain[0])))
            self.attack(self.domain[0][j], self.domain[1][j], starts=128)
            self.attack_seconds += time.perf_counter() - t0

    def attack(self, lower, upper, starts: int = 64):
        """Projected gradient descent from ``starts`` points of one box; a violation found is confirmed."""
        x, v = pgd(self.spec.layers, self.spec.groups, lower, upper, self.rng, starts=starts,
                   deadline=self.deadline(0.05))
        self.confirm(x[v <= 0])

    def deadline(self, share, least: float = 0.01):
        """When a falsification step should stop: ``share`` of the timeout from now, at least ``least``
        seconds (None: no timeout)."""
        if self.opts.timeout is None:
            return None
        return time.perf_counter() + max(share * self.opts.timeout, least)

    def evaluate(self, pts, deadline, chunk: int = 256):
        """The points of ``pts`` evaluated before ``deadline`` (at least one chunk), and which violate."""
        hits = []
        for s in range(0, pts.shape[0], chunk):
            if hits and deadline is not None and time.perf_counter() > deadline:
                break
            hits.append(self.prop.violates(forward(self.net, pts[s:s + chunk])))
        hits = np.concatenate(hits) if hits else np.zeros(0, dtype=bool)
        return pts[:hits.size], hits

    def alternative_hit(self, y):
        """Per output row of ``y``: the first unsafe alternative it lies in, or -1."""
        hit = np.full(y.shape[0], -1)
        for k, p in reversed(list(enumerate(self.prop.unsafe))):
            hit[p.contains(y)] = k
        return hit

    def sample_boxes(self, lower, upper, per_box):
        pts = [midpoint(lower, upper)]
        for _ in range(per_box):
            pts.append(uniform(lower, upper, self.rng.random(lower.shape)))
        return np.concatenate(pts)

    # ---- the search ----
    def elapsed(self):
        return time.perf_counter() - self.start

    def stop_reason(self):
        o = self.opts
        if not len(self.frontier):
            return "decided"
        if o.decide and self.cex is not None:
            return "decided"
        if not o.decide and o.precision > 0 and self.ledger.unknown_share() <= o.precision:
            return "precision"
        if o.timeout is not None and self.elapsed() >= o.timeout:
            return "timeout"
        if o.max_boxes is not None and self.boxes >= o.max_boxes:
            return "max_boxes"
        return None

    def run(self) -> Result:
        # inf and NaN are expected at the edges (huge boxes) and handled: they prove nothing
        with self.bound.limits(), np.errstate(over="ignore", invalid="ignore", under="ignore", divide="ignore"):
            return self._run()

    def _run(self) -> Result:
        reason, inflight = None, None
        try:
            dom = self.frontier.arrays()
            self.confirm(self.sample_boxes(dom[0], dom[1], max(1, 256 // dom[0].shape[0])))
            if self.cex is None and self.spec.layers is not None:  # falsify before bisecting
                for lo, hi in zip(*dom):
                    self.attack(lo, hi)
                    if self.cex is not None or self.stop_reason() == "timeout":
                        break
            batch = self.memory_batch(min(self.opts.batch_size, 32))  # then sized by what a box costs
            while (reason := self.stop_reason()) is None:
                inflight = self.frontier.pop(batch)
                t0 = time.perf_counter()
                self.step(*inflight)
                batch = self.next_batch(inflight[0].shape[0], time.perf_counter() - t0)
                inflight = None
                if self.progress is not None:
                    self.progress(1.0 - self.ledger.unknown_share(), self.boxes, self.elapsed())
        except KeyboardInterrupt:
            reason = "interrupted"
            if inflight is not None:  # counted as unknown again: conservative even if half committed
                self.frontier.push(*inflight)
        if reason == "decided" and self.ledger.n_leaves:
            reason = "max_depth"
        pts = self.ledger.estimate_points(self.frontier.arrays(), self.opts.samples)
        hits = None
        if pts is not None:
            pts, hits = self.evaluate(pts, self.deadline(0.05, least=0.25))
            self.confirm(pts[hits])  # a violating sample is a counterexample too, once confirmed
        return self.ledger.finish(self.prop, self.frontier.arrays(), self.cex, self.boxes, self.elapsed(), reason,
                                  self.opts.method, self.opts.split, hits)

    def memory_batch(self, n):
        """At most ``n`` boxes, and no more than BATCH_BYTES of bounds."""
        return int(max(1, min(n, BATCH_BYTES // max(self.box_bytes, 1))))

    def next_batch(self, n, seconds, target: float = 1.0):
        """The next batch size: about ``target`` seconds of work (the cost per box varies with the boxes
        by orders of magnitude), at most ``batch_size``, and no more than the time left allows."""
        per_box = max(seconds, 1e-6) / max(n, 1)
        allowed = target
        if self.opts.timeout is not None:
            allowed = min(allowed, max(self.opts.timeout - self.elapsed(), 0.0))
        least = 16 if allowed >= target else 1  # near the timeout, as few boxes as the time left allows
        return self.memory_batch(min(self.opts.batch_size, max(least, allowed / per_box)))

    def step(self, lower, upper, depth, known):
        spec, opts = self.spec, self.opts
        self.boxes += lower.shape[0]
        if spec.trivial is not None:
            if spec.trivial == "safe":
                self.ledger.add_safe(lower, upper)
            else:
                self.confirm(midpoint(lower[:1], upper[:1]))
                self.ledger.add_violated(lower, upper)
            return
        # in decide mode only proofs of safety need tight bounds: a violation is decided by a point
        bounds = self.bound(spec.layers, lower, upper, keep=True, upper_needed=not opts.decide,
                            prior=self.prior.unpack(known))
        m_lo, m_hi = bounds.lower, bounds.upper
        safe, violated = spec.classify(m_lo, m_hi)
        unknown = ~(safe | violated)
        if self.cex is None and violated.any():
            self.confirm(midpoint(lower[violated][:1], upper[violated][:1]))
        u_lo, u_hi, u_depth = lower[unknown], upper[unknown], depth[unknown]
        children = None
        if u_lo.shape[0]:
            centres = midpoint(u_lo, u_hi)
            y = forward(self.net, centres)
            hit = self.alternative_hit(y)
            if self.cex is None:
                randoms = uniform(u_lo, u_hi, self.rng.random(u_lo.shape))
                self.confirm(np.concatenate([centres[hit >= 0], randoms]))
            if self.cex is None:
                with np.errstate(invalid="ignore", over="ignore"):
                    self.falsify(u_lo, u_hi, np.nan_to_num(y @ spec.A.T - spec.b, nan=np.inf))
            if not unknown.all():
                bounds = bounds.select(unknown)
            targets = target_rows(m_lo[unknown], m_hi[unknown], spec.groups, hit)
            dims = self.split(spec.layers, u_lo, u_hi, self.scale, targets, bounds)
            rows = np.arange(u_lo.shape[0])
            mid = midpoint(u_lo[rows, dims], u_hi[rows, dims])
            can = (u_depth < opts.max_depth) & (mid > u_lo[rows, dims]) & (mid < u_hi[rows, dims])
            leaf = ~can
            if leaf.any() and self.exact_ok:  # a single point is decided exactly
                point = leaf & np.all(u_lo == u_hi, axis=1)
                if point.any():
                    self.decide_points(u_lo[point])
                    leaf &= ~point
            if leaf.any():
                if opts.complete:
                    self.exact(u_lo[leaf], u_hi[leaf], bounds.select(leaf))
                else:
                    self.ledger.add_leaves(u_lo[leaf], u_hi[leaf])
            if can.any():
                r, d, mv = rows[can], dims[can], mid[can]
                left_hi, right_lo = u_hi[can].copy(), u_lo[can].copy()
                left_hi[np.arange(r.size), d] = mv
                right_lo[np.arange(r.size), d] = mv
                handed = self.prior.pack(bounds.select(can).pre)
                children = (np.concatenate([u_lo[can], right_lo]), np.concatenate([left_hi, u_hi[can]]),
                            np.concatenate([u_depth[can] + 1, u_depth[can] + 1]), np.concatenate([handed, handed]))
        # commit
        if children is not None:
            self.frontier.push(*children)
        self.ledger.add_safe(lower[safe], upper[safe])
        self.ledger.add_violated(lower[violated], upper[violated])

    def decide_points(self, x):
        """Boxes that are single points, decided in exact rational arithmetic (:mod:`nnverify.model.exact`)."""
        for k in range(x.shape[0]):
            if self.violates_exactly(x[k]):
                self.ledger.add_violated(x[k:k + 1], x[k:k + 1])
                if self.cex is None:
                    self.cex = Counterexample(x[k].copy(), forward(self.net, x[k]))
            else:
                self.ledger.add_safe(x[k:k + 1], x[k:k + 1])

    def exact(self, lower, upper, bounds):
        """Decide boxes that cannot be split any further with the MILP of :mod:`nnverify.search.milp`: a safe box
        counts as safe, a box with a confirmed counterexample stays unknown in volume (it contains a
        violation, not only violations), anything else stays unknown."""
        left = []
        for i in range(lower.shape[0]):
            remaining = None if self.opts.timeout is None else self.opts.timeout - self.elapsed()
            if remaining is not None and remaining <= 0:
                left.append(i)
                continue
            box = bounds.select(i)
            status, x = decide_box(self.spec.layers, lower[i], upper[i], box.pre, self.spec.groups,
                                   (box.lower, box.upper), remaining)
            self.ledger.exact_boxes += 1
            if status == "safe":
                self.ledger.add_safe(lower[i:i + 1], upper[i:i + 1], exact=True)
                continue
            if status == "violated":
                self.confirm(x[None, :])
            left.append(i)
        if left:
            self.ledger.add_leaves(lower[left], upper[left])


def _box_bytes(layers, d, method):
    """About the memory one box's bounds take in a batch (the method's largest temporaries)."""
    if layers is None:
        return 0
    widest = max(layer.out_size for layer in layers if isinstance(layer, Dense))
    widest = max(widest, d)
    per_unit = 8 * 8 if method == "interval" else 8 * 8 * (d + 1)
    return per_unit * widest * 2
