"""The verification engine: batched bisection of the input domain and the violation rate.

Each round takes a batch of boxes from the :class:`~nnverify.search.frontier.Frontier` and bounds the
property margins ``A y - b`` on them (the :class:`~nnverify.search.compiled.CompiledProperty`). A box is

* **safe** when every unsafe alternative has a margin row proved positive on all of the box
  (``>= 0`` for a strict row, see :mod:`nnverify.spec`),
* **violated** when some alternative has every margin row proved ``<= 0`` on all of the box
  (``< 0`` for a strict row),
* **unknown** otherwise: the :class:`~nnverify.search.falsify.Falsifier` evaluates its centre and a
  random point (a violating point, confirmed by a sound point evaluation, is a counterexample), then it
  is bisected (:func:`~nnverify.search.split.bisect`) along the dimension the split heuristic picks,
  unless it is at ``max_depth``.

A network that ends in tanh or sigmoid is searched on the inputs of that layer where the property
allows (``fold``; :mod:`nnverify.search.fold`): its rows are restated there, exactly or with a
certified bracket, and counterexamples are still confirmed on the whole network.

A property decided without bounds (nothing unsafe, or an alternative that constrains no output) is
decided before the first round. Memory stays bounded (:mod:`nnverify.search.frontier`): a decision goes
depth first once the frontier is full; a violation rate keeps its last boxes compact and then sets
aside those with the least unknown volume (:meth:`_Search.set_aside`), unknown for good. Batches are
sized to about a second of work (up to ``batch_size``) and worked on every core
(:mod:`nnverify.search.kernel`: bounds, verdicts, cuts and children, in parts by
:mod:`nnverify.search.parallel`); each child box carries the bounds its parent proved
(:mod:`nnverify.bounds.prior`).

Volumes are shares of the domain (:mod:`nnverify.spec.volume`: the union of the property's boxes, cut into
disjoint pieces, over its non-degenerate inputs), kept by the :class:`~nnverify.search.ledger.Ledger`:
``lower`` is the share proved violated and ``upper`` one minus the share proved safe, both rounded
outward. What is left when the budget runs out (depth, boxes, time, Ctrl-C) counts on the unsafe
side of ``upper``, never as safe. Bounds that are not finite (huge boxes) prove nothing: such a box
stays unknown and is split.

**Partial volumes** (``partial=True``, with bounds that carry affine functions: ``crown``, ``alpha``; not in
``decide`` mode, where only the status matters). An unknown box's affine bounds of its margins prove
parts of it safe and parts violated (:mod:`nnverify.search.partial`). Those parts are computed for each
child from its parent's affine bounds when the parent is cut (the functions hold on every sub-box), and
travel with the child in the frontier (as float32 fractions, rounded down); the ledger counts them while
the child waits (a running sum, for the stop rule) and takes them back when it is popped, bounded and
replaced by its own verdict or its own children; the Result recounts the parts of the boxes still
waiting, exactly. A box that cannot be cut keeps the larger of its inherited parts
and the parts its own bounds prove. So the unproved part of the domain shrinks with the square of the
boxes' widths where the affine bounds are tight, not with their widths.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from nnverify.bounds import get_method
from nnverify.bounds.prior import Prior
from nnverify.errors import OptionsError
from nnverify.heap import keep_freed_memory
from nnverify.model.load import load_model
from nnverify.model.network import Dense
from nnverify.report.result import Result, Status, StopReason
from nnverify.search.clock import Clock
from nnverify.search.compiled import CompiledProperty
from nnverify.search.falsify import Falsifier
from nnverify.search.frontier import Frontier
from nnverify.search.kernel import Kernel, frontier_rows, proved_parts, violated_corners
from nnverify.search.ledger import Ledger
from nnverify.search.milp import decide_box, require_supported
from nnverify.search.pools import bound_pool, check_executor
from nnverify.search.split import SPLITS
from nnverify.spec.property import Property
from nnverify.spec.volume import Domain, midpoint, sides, union

PRIOR_BYTES = 512 << 20  # memory for the bounds the waiting boxes carry; beyond it, see max_frontier
SPILL_BYTES = 512 << 20  # memory for the boxes that wait without them, measuring a violation rate (nnverify.search.frontier)
BATCH_BYTES = 512 << 20  # about the most memory one batch's bounds may take
EXACT_ANSWERS = {"safe": Status.VERIFIED, "violated": Status.VIOLATED, "unknown": Status.UNKNOWN}  # decide_box's


@dataclass(frozen=True)
class VerifyOptions:
    """The long tail of options of :func:`verify`; every field has a working default."""

    #: bound method, a key of nnverify.bounds.METHODS (interval, linear, crown, alpha); for crown and alpha
    #: the search takes their variant in nnverify.bounds.SEARCH
    method: str = "crown"
    split: str = "relax"  #: split heuristic, a key of nnverify.search.split.SPLITS (relax, smear, coef, widest)
    timeout: float | None = 60.0  #: seconds for this property; None for no limit
    max_depth: int = 64  #: a box bisected this many times is left unknown
    #: stop after bounding this many boxes; None for no limit (without a timeout, the same work on any machine)
    max_boxes: int | None = None
    precision: float = 1e-3  #: stop once upper - lower <= precision (0: run until decided)
    decide: bool = False  #: stop at the first confirmed counterexample or the proof
    batch_size: int = 4096  #: the most boxes bounded together (batches are sized to about a second of work)
    samples: int = 4096  #: uniform samples for the statistical estimate of the unknown part
    seed: int = 0  #: seed of the sampling
    #: the most boxes waiting with their parents' bounds (fewer if those pass PRIOR_BYTES); beyond it a decision goes
    #: depth first, a violation rate keeps SPILL_BYTES of boxes more without them and then sets the boxes with the
    #: least unknown volume aside, unknown for good (nnverify.search.frontier)
    max_frontier: int = 1 << 20
    keep_boxes: bool = False  #: keep the safe, violated and unknown boxes in Result.regions
    complete: bool = False  #: decide boxes left at max_depth exactly (MILP, ReLU networks; see nnverify.search.milp)
    jobs: int | None = None  #: processes that bound each batch (nnverify.search.parallel); None: every core (Linux)
    partial: bool = True  #: count the proved parts of undecided boxes (crown's affine bounds; nnverify.search.partial)
    fold: bool = True  #: restate the property on the inputs of a trailing tanh/sigmoid (nnverify.search.fold)
    executor: str = "fork"  #: what bounds the batches: "fork" (this machine) or "ray" (a Ray cluster; nnverify.search.pools)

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
        for name in ("decide", "keep_boxes", "complete", "partial", "fold"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise OptionsError(f"{name} must be True or False, got {getattr(self, name)!r}")
        if self.jobs is not None and not (isinstance(self.jobs, int) and self.jobs >= 1):
            raise OptionsError(f"jobs must be a whole number >= 1 (or None for every core), got {self.jobs}")
        check_executor(self.executor)
        for name, least in (("batch_size", 1), ("samples", 0), ("seed", 0), ("max_frontier", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < least:
                raise OptionsError(f"{name} must be a whole number >= {least}, got {value!r}")
        if self.max_boxes is not None and (isinstance(self.max_boxes, bool) or
                                           not isinstance(self.max_boxes, (int, np.integer)) or self.max_boxes < 1):
            raise OptionsError(f"max_boxes must be a whole number >= 1 (or None for no limit), got {self.max_boxes!r}")
        return self


def verify(net, prop: Property, options: VerifyOptions | None = None, progress=None, **overrides) -> Result:
    """Verify ``prop`` on ``net`` by bisection; see :class:`VerifyOptions` for the budget.

    ``verify(net, prop, method="interval", timeout=10)`` works as a shorthand for options. ``progress``,
    if given, is called as ``progress(resolved_fraction, boxes, seconds)`` after every batch.
    """
    opts = replace(options or VerifyOptions(), **overrides).validated()
    net = load_model(net)
    prop.check_model(net)
    keep_freed_memory()  # the batches' temporaries reuse freed memory (nnverify.heap)
    return _Search(net, prop, opts, progress).run()


class _Search:
    """One verification: the boxes waiting (frontier), what is decided (ledger), the counterexample
    search (falsifier) and the loop that bounds, classifies, falsifies, splits and commits."""

    def __init__(self, net, prop, opts, progress):
        self.prop, self.opts, self.progress = prop, opts, progress
        self.compiled = compiled = CompiledProperty.of(net, prop, folding=opts.fold, exact_safety=opts.complete)
        method, heuristic = get_method(opts.method, search=True), SPLITS[opts.split]
        rng = np.random.default_rng(opts.seed)  # one stream: falsifier, leaf reservoir and estimate draw in turn
        los, his = union(np.array([b.lower for b in prop.domain]), np.array([b.upper for b in prop.domain]),
                         f"property {prop.name!r}")  # disjoint pieces of the union of the property's boxes
        span, _ = sides(los.min(axis=0), his.max(axis=0))  # the bounding box's sides, for split heuristics
        self.scale = np.where(span > 0, span, 1.0)
        self.ledger = Ledger(Domain(los, his), net.n_inputs, rng, opts.keep_boxes, opts.complete)
        if opts.complete and compiled.layers is not None:
            require_supported(compiled.layers)
        # each waiting box carries the bounds its parent proved (nnverify.bounds.prior), within a memory budget
        self.prior = Prior(compiled.layers, net.n_inputs) if compiled.layers is not None else None
        width = self.prior.width if self.prior is not None else 0
        # the proved parts of a waiting box, two float32 columns after its prior (see the module docstring)
        self.partial = opts.partial and not opts.decide and compiled.layers is not None
        self.pw = width
        width += 2 if self.partial else 0
        cap = opts.max_frontier if width == 0 else min(opts.max_frontier, max(PRIOR_BYTES // (4 * width), 1024))
        spill, fill = 0, None
        if not opts.decide and self.prior is not None and self.pw:  # beyond cap, boxes wait without their prior
            fill = self.prior.root(1)
            compact = 16 * net.n_inputs + 8 + 4 * (width - self.pw) + 8  # lower, upper, depth, parts; 8 to spare
            spill = SPILL_BYTES // compact
        self.frontier = Frontier(net.n_inputs, cap, width, spill, fill)
        self.frontier.push(los, his, 0, None if self.prior is None else
                           frontier_rows(self.prior.root(los.shape[0]), None, self.partial))
        self.box_bytes = _box_bytes(compiled.layers, net.n_inputs, opts.method) + 16 * net.n_inputs + 4 * width
        self.clock = Clock.started(opts.timeout)
        self.falsifier = Falsifier(net, prop, compiled, (los, his), rng, self.clock)
        # the per-box work of each round, on every core (nnverify.search.kernel, nnverify.search.pools)
        self.work = bound_pool(opts.executor, Kernel(method, compiled, net, prop.unsafe, heuristic, self.scale,
                                                     self.prior, self.partial, opts.max_depth), opts.jobs)

    def run(self) -> Result:
        # inf and NaN are expected at the edges (huge boxes) and handled: they prove nothing
        with self.work.limits(), np.errstate(over="ignore", invalid="ignore", under="ignore", divide="ignore"):
            reason = self.search()
            pts = self.ledger.estimate_points(self.frontier.arrays(), self.opts.samples)
            # a violating sample is a counterexample too, once confirmed
            hits = None if pts is None else self.falsifier.evaluate(pts, self.clock.deadline(0.05, least=0.25))
            waiting = self.frontier.arrays(tail=2 if self.partial else 0)
            parts = waiting[2].astype(np.float64) if self.partial else None
            result = self.ledger.finish(self.prop, waiting[:2], self.falsifier.cex, self.clock.elapsed(),
                                        reason, self.opts.method, self.opts.split, hits, parts)
            return replace(result, folded=self.compiled.folded) if self.compiled.folded else result

    def search(self) -> StopReason:
        """Falsify, then take a batch and step until a stop rule holds; why the search stopped."""
        inflight = None
        try:
            self.falsifier.start()
            if self.compiled.trivial is not None:
                self.decide_trivial()
            batch = self.memory_batch(min(self.opts.batch_size, 32))  # then sized by what a box costs
            while (reason := self.stop_reason()) is None:
                inflight = self.frontier.pop(batch)
                t0 = time.perf_counter()
                self.step(*inflight)
                seconds, n = time.perf_counter() - t0, inflight[0].shape[0]
                inflight = None  # committed: from here on an interrupt loses nothing it could push back
                if not self.opts.decide:
                    self.set_aside()
                    self.ledger.record()
                batch = self.next_batch(n, seconds)
                if self.progress is not None:
                    self.progress(1.0 - self.ledger.unknown_share(), self.ledger.boxes, self.clock.elapsed())
        except KeyboardInterrupt:
            if inflight is not None:  # counted as unknown again, without parts: conservative even if half committed
                lower, upper, depth, extra = inflight
                if self.partial:
                    extra = extra.copy()
                    extra[:, self.pw:] = 0
                self.frontier.push(lower, upper, depth, extra)
            return StopReason.INTERRUPTED
        return reason

    def stop_reason(self) -> StopReason | None:
        """Why the search stops now, or None to go on."""
        o = self.opts
        if not len(self.frontier) or (o.decide and self.falsifier.cex is not None):
            return StopReason.DECIDED
        if not o.decide and o.precision > 0 and self.ledger.gap() <= o.precision:
            return StopReason.PRECISION
        if self.clock.expired():
            return StopReason.TIMEOUT
        if o.max_boxes is not None and self.ledger.boxes >= o.max_boxes:
            return StopReason.MAX_BOXES
        return None

    def memory_batch(self, n):
        """At most ``n`` boxes, and no more than BATCH_BYTES of bounds."""
        return int(max(1, min(n, BATCH_BYTES // max(self.box_bytes, 1))))

    def next_batch(self, n, seconds, target: float = 1.0):
        """The next batch size: about ``target`` seconds of work (the cost per box varies with the boxes
        by orders of magnitude), at most ``batch_size``, and no more than the time left allows. A search
        bounded by boxes alone (``max_boxes``, no timeout) takes ``batch_size`` boxes a batch instead, so
        that it does the same work on any machine."""
        if self.clock.timeout is None and self.opts.max_boxes is not None:
            return self.memory_batch(self.opts.batch_size)
        per_box = max(seconds, 1e-6) / max(n, 1)
        allowed = target
        remaining = self.clock.remaining()
        if remaining is not None:
            allowed = min(allowed, max(remaining, 0.0))
        least = 16 if allowed >= target else 1  # near the timeout, as few boxes as the time left allows
        return self.memory_batch(min(self.opts.batch_size, max(least, allowed / per_box)))

    def decide_trivial(self):
        """A property decided without bounds, before the first round: every box of the domain is safe
        (nothing is unsafe) or violated (an alternative constrains no output; the centre of the first
        box is a counterexample, unless the falsifier's first look found one)."""
        lower, upper, _, _ = self.frontier.pop(len(self.frontier))
        self.ledger.add_bounded(lower.shape[0])
        if self.compiled.trivial is Status.VERIFIED:
            self.ledger.add_safe(lower, upper)
        else:
            self.falsifier.confirm(midpoint(lower[:1], upper[:1]))
            self.ledger.add_violated(lower, upper)

    def step(self, lower, upper, depth, extra):
        """One round on a batch: bound, classify, falsify and split the unknown boxes, commit."""
        self.ledger.add_bounded(lower.shape[0])
        known, parts = extra[:, :self.pw], None
        if self.partial:
            parts = extra[:, self.pw:].astype(np.float64)
            self.ledger.drop_pending(lower, upper, parts)  # replaced by this round's verdicts
        # in decide mode only proofs of safety need tight bounds: a violation is decided by a point
        done = self.work(self.compiled.layers, lower, upper, keep=True, upper_needed=not self.opts.decide,
                         prior=self.prior.unpack(known), depth=depth)
        safe, violated = done.safe, done.violated
        unknown = ~(safe | violated)
        if self.falsifier.cex is None and violated.any():  # a violated box's centre, once confirmed, is one
            self.falsifier.confirm(midpoint(lower[violated][:1], upper[violated][:1]))
        children = None
        if unknown.any():
            children = self.split(lower[unknown], upper[unknown], done, None if parts is None else parts[unknown])
        # commit
        if children is not None:
            key = None
            if self.partial:
                fractions = children[3][:, self.pw:].astype(np.float64)
                key = children[2] + _levels(1.0 - fractions.sum(axis=1))
            self.frontier.push(*children, key=key)
            if self.partial:
                self.ledger.add_pending(children[0], children[1], fractions)
        self.ledger.add_safe(lower[safe], upper[safe])
        self.ledger.add_violated(lower[violated], upper[violated])

    def set_aside(self):
        """Measuring a violation rate, the boxes beyond the frontier's limit with the least unknown
        volume (the largest keys) leave it, unknown for good with their proved parts, as the leaves
        at ``max_depth`` are: memory stays bounded and the next rounds go on where the unknown volume
        is (see :mod:`nnverify.search.frontier`)."""
        over = len(self.frontier) - self.frontier.limit
        if over <= 0:
            return
        lower, upper, _, extra = self.frontier.evict(over)
        self.ledger.add_leaves(lower, upper, set_aside=True)
        if self.partial:
            parts = extra[:, self.pw:].astype(np.float64)
            self.ledger.drop_pending(lower, upper, parts)
            self.ledger.add_parts(lower, upper, parts)

    def split(self, lower, upper, done, parts=None):
        """The unknown boxes of a round (``done``: what the kernel found for the batch), examined by the
        falsifier; the boxes that cannot be cut are settled. Their halves, with the bounds they inherit,
        or None."""
        self.falsifier.examine(lower, upper, done.outputs, done.hit)
        leaf = done.leaf
        if leaf.any():
            self.settle(lower[leaf], upper[leaf], done.leaf_bounds, None if parts is None else parts[leaf])
        if leaf.all():
            return None
        if self.falsifier.cex is None and self.partial:  # a part proved violated holds a corner that may be one
            corners = done.corners()
            if corners.size:
                self.falsifier.confirm(corners)
        return done.children()

    def proved_parts(self, affine_lower, affine_upper, lower, upper):
        """(n, 2): the fractions of the boxes proved safe and violated by the affine bounds (see
        :class:`~nnverify.bounds.base.Bounds`) of their margins;
        where a part is proved violated and no counterexample is known yet, the corners of the box that
        minimise each upper affine bound are tried (one of them lies in the part, for a one-row
        alternative)."""
        parts = proved_parts(self.compiled, affine_lower, affine_upper, lower, upper)
        if self.falsifier.cex is None and affine_upper is not None and np.any(parts[:, 1] > 0):
            corners = violated_corners(affine_upper[0], parts[:, 1], lower, upper)
            self.falsifier.confirm(corners.reshape(-1, lower.shape[1]))
        return parts

    def settle(self, lower, upper, bounds, parts=None):
        """Boxes that cannot be cut (``bounds`` theirs): a single point is decided exactly (where the
        network allows), the others go to the exact check with ``complete`` or stay unknown for good,
        with the parts of them proved (the larger of what they inherited and what their own bounds
        prove)."""
        left = np.ones(lower.shape[0], dtype=bool)
        if self.falsifier.exact_ok:
            point = np.all(lower == upper, axis=1)
            if point.any():
                x = lower[point]
                bad = self.falsifier.decide_points(x)
                self.ledger.add_violated(x[bad], x[bad])
                self.ledger.add_safe(x[~bad], x[~bad])
                left = ~point
        if not left.any():
            return
        lower, upper, bounds = lower[left], upper[left], bounds.select(left)
        parts = None if parts is None else parts[left]
        if self.opts.complete:
            self.decide_exactly(lower, upper, bounds, parts)
        else:
            self.leaves(lower, upper, bounds, parts)

    def leaves(self, lower, upper, bounds, parts):
        """Boxes unknown for good, with their proved parts (``partial``)."""
        self.ledger.add_leaves(lower, upper)
        if self.partial and parts is not None and bounds.affine_lower is not None:
            own = self.proved_parts(bounds.affine_lower, bounds.affine_upper, lower, upper)
            self.ledger.add_parts(lower, upper, np.maximum(parts, own))

    def decide_exactly(self, lower, upper, bounds, parts=None):
        """Boxes that cannot be cut, given to the MILP of :mod:`nnverify.search.milp`: a box it proves safe
        counts as safe; a box in which it finds a counterexample (confirmed here) stays unknown in
        volume (it contains a violation, not only violations), and so does any other."""
        left = []
        for i in range(lower.shape[0]):
            remaining = self.clock.remaining()
            if remaining is not None and remaining <= 0:
                left.append(i)
                continue
            box = bounds.select(i)
            answer, x = decide_box(self.compiled.layers, lower[i], upper[i], box.pre, self.compiled.groups,
                                   (box.lower, box.upper), remaining)
            self.ledger.add_exact_checked()
            status = EXACT_ANSWERS[answer]
            if status is Status.VERIFIED:
                self.ledger.add_safe(lower[i:i + 1], upper[i:i + 1], exact=True)
                continue
            if status is Status.VIOLATED:
                self.falsifier.confirm(x[None, :])
            left.append(i)
        if left:
            self.leaves(lower[left], upper[left], bounds.select(left), None if parts is None else parts[left])


def _levels(unproved, most: int = 16):
    """How many levels deeper a box weighs in the unknown volume when only the fraction ``unproved`` of
    it is unproved: ``log2(1 / unproved)``, rounded down, at most ``most`` (the frontier's order only)."""
    with np.errstate(divide="ignore"):
        levels = np.floor(-np.log2(np.clip(unproved, 2.0**-most, 1.0)))
    return levels.astype(np.int64)


def _box_bytes(layers, d, method):
    """About the memory one box's bounds take in a batch (the method's largest temporaries)."""
    if layers is None:
        return 0
    widest = max(layer.out_size for layer in layers if isinstance(layer, Dense))
    widest = max(widest, d)
    per_unit = 8 * 8 if method == "interval" else 8 * 8 * (d + 1)
    return per_unit * widest * 2
