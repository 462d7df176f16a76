"""The verification engine: batched bisection of the input domain and the violation rate.

Each round takes a batch of boxes from the frontier and bounds the property margins ``A y - b`` on
them. A box is

* **safe** when every unsafe alternative has a margin row proved positive on all of the box,
* **violated** when some alternative has every margin row proved ``<= 0`` on all of the box,
* **unknown** otherwise: its centre and a random point are evaluated (a violating point, confirmed
  by a sound point evaluation, is a counterexample), then it is bisected along the dimension the split
  heuristic picks, unless it is at ``max_depth``.

Batches are sized to about a second of work (up to ``batch_size``) and bounded on every core
(:mod:`nnverify.parallel`); each child box carries the bounds its parent proved (:mod:`nnverify.prior`).

Volumes are those of the boxes themselves (float64 products of their sides over the non-degenerate
inputs). ``lower = violated / domain`` and ``upper = (violated + unknown) / domain``: the volume that
is left when the budget runs out (depth, boxes, time, Ctrl-C) counts on the unsafe side of ``upper``,
never as safe.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from nnverify.attack import descend, pgd
from nnverify.bounds import get_method, margin_layers
from nnverify.errors import OptionsError, PropertyError
from nnverify.frontier import Frontier
from nnverify.interval import interval_bounds
from nnverify.load import load_model
from nnverify.milp import decide_box, require_supported
from nnverify.network import forward
from nnverify.parallel import ParallelBound, default_jobs
from nnverify.prior import Prior
from nnverify.result import Counterexample, Result, Status, ViolationRate
from nnverify.spec import Property
from nnverify.split import SPLITS, target_rows

PRIOR_BYTES = 512 << 20  # memory for the bounds the waiting boxes carry; beyond it the search goes depth first


@dataclass(frozen=True)
class VerifyOptions:
    """The long tail of options of :func:`verify`; every field has a working default."""

    method: str = "crown"  #: bound method, a key of nnverify.bounds.METHODS (interval, linear, crown)
    split: str = "smear"  #: split heuristic, a key of nnverify.split.SPLITS (smear, coef, widest)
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
    complete: bool = False  #: decide boxes left at max_depth exactly (MILP, ReLU networks; see nnverify.milp)
    jobs: int | None = None  #: processes that bound each batch (nnverify.parallel); None: every core (Linux)

    def check(self) -> "VerifyOptions":
        get_method(self.method)
        if self.split not in SPLITS:
            raise OptionsError(f"unknown split heuristic {self.split!r}; choose one of {', '.join(sorted(SPLITS))}")
        if self.timeout is not None and not self.timeout > 0:
            raise OptionsError(f"timeout must be a positive number of seconds, got {self.timeout}")
        if not (isinstance(self.max_depth, int) and self.max_depth >= 0):
            raise OptionsError(f"max_depth must be a whole number >= 0, got {self.max_depth}")
        if not (0 <= self.precision <= 1):
            raise OptionsError(f"precision must lie in [0, 1], got {self.precision}")
        if self.jobs is not None and not (isinstance(self.jobs, int) and self.jobs >= 1):
            raise OptionsError(f"jobs must be a whole number >= 1 (or None for every core), got {self.jobs}")
        if self.batch_size < 1 or self.samples < 0 or (self.max_boxes is not None and self.max_boxes < 1):
            raise OptionsError("batch_size and max_boxes must be >= 1 and samples >= 0")
        return self


class _Spec:
    """A property compiled against a network: stacked margin rows and their grouping."""

    def __init__(self, net, prop: Property):
        m = net.n_outputs
        polys = prop.unsafe
        A = np.vstack([p.A for p in polys]) if polys else np.zeros((0, m))
        b = np.concatenate([p.b for p in polys]) if polys else np.zeros(0)
        self.A, self.b = A, b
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
        """Per box: (safe, violated) masks from the margin bounds."""
        n = margin_lower.shape[0]
        if not self.groups:
            return np.ones(n, dtype=bool), np.zeros(n, dtype=bool)
        proved = (margin_lower > 0).astype(float) @ self.member  # rows proved positive per alternative
        open_ = (margin_upper > 0).astype(float) @ self.member  # rows not proved <= 0 per alternative
        safe = np.all(proved > 0, axis=1)
        violated = np.any(open_ == 0, axis=1) & ~safe
        return safe, violated


def _select(info, mask):
    """The part of a bound method's ``info`` that belongs to the boxes in ``mask``."""
    out = {}
    for key, value in info.items():
        out[key] = [(a[mask], b[mask]) for a, b in value] if key == "pre" else value[mask]
    return out


def _stack(chunks, dim):
    if not chunks:
        return np.empty((0, dim)), np.empty((0, dim))
    return np.concatenate([c[0] for c in chunks]), np.concatenate([c[1] for c in chunks])


def _volumes(lower, upper, dims):
    return np.prod((upper - lower)[:, dims], axis=1)


def verify(net, prop: Property, options: VerifyOptions | None = None, progress=None, **overrides) -> Result:
    """Verify ``prop`` on ``net`` by bisection; see :class:`VerifyOptions` for the budget.

    ``verify(net, prop, method="interval", timeout=10)`` works as a shorthand for options. ``progress``,
    if given, is called as ``progress(resolved_fraction, boxes, seconds)`` after every batch.
    """
    opts = replace(options or VerifyOptions(), **overrides).check()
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
        widths = his - los
        self.dims = np.flatnonzero(np.any(widths > 0, axis=0))
        if np.any(widths[:, self.dims] == 0):
            raise PropertyError(f"property {prop.name!r}: its input boxes fix different inputs")
        span = his.max(axis=0) - los.min(axis=0)
        self.scale = np.where(span > 0, span, 1.0)
        self.domain_volume = float(_volumes(los, his, self.dims).sum())
        if opts.complete and self.spec.layers is not None:
            require_supported(self.spec.layers)
        self.exact_volume = 0.0  # the part of safe_volume proved by the exact check
        self.exact_boxes = 0
        # each waiting box carries the bounds its parent proved (nnverify.prior), within a memory budget
        self.prior = Prior(self.spec.layers, net.n_inputs) if self.spec.layers is not None else None
        width = self.prior.width if self.prior is not None else 0
        cap = opts.max_frontier if width == 0 else min(opts.max_frontier, max(PRIOR_BYTES // (4 * width), 1024))
        self.frontier = Frontier(net.n_inputs, cap, width)
        self.frontier.push(los, his, 0, None if self.prior is None else self.prior.root(los.shape[0]))
        self.domain = (los, his)
        self.attack_seconds = 0.0
        self.safe_volume = 0.0
        self.violated_volume = 0.0
        self.leaves = []  # unknown boxes that cannot be split further
        self.kept = {"safe": [], "violated": []}
        self.boxes = 0
        self.cex = None
        self.start = time.perf_counter()

    # ---- points ----
    def confirm(self, x):
        """Keep the first point of ``x`` (n, d) that provably violates, as the counterexample."""
        if self.cex is not None or x.shape[0] == 0 or self.spec.trivial == "safe":
            return
        y = forward(self.net, x)
        hit = np.flatnonzero(self.prop.violates(y))
        if hit.size == 0:
            return
        pts = x[hit[:64]]
        if self.spec.trivial == "violated":
            sure = np.ones(pts.shape[0], dtype=bool)
        else:  # the float forward pass is not proof: a sound bound on the point box must agree
            _, sure = self.spec.classify(*interval_bounds(self.spec.layers, pts, pts))
        ok = np.flatnonzero(sure)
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
            x, v = descend(self.spec.layers, rows, 0.5 * (lo + hi), lo, hi, steps)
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
        x, v = pgd(self.spec.layers, self.spec.groups, lower, upper, self.rng, starts=starts)
        self.confirm(x[v <= 0])

    def alternative_hit(self, y):
        """Per output row of ``y``: the first unsafe alternative it lies in, or -1."""
        hit = np.full(y.shape[0], -1)
        for k, p in reversed(list(enumerate(self.prop.unsafe))):
            hit[p.contains(y)] = k
        return hit

    def sample_boxes(self, lower, upper, per_box):
        pts = [0.5 * (lower + upper)]
        for _ in range(per_box):
            pts.append(lower + self.rng.random(lower.shape) * (upper - lower))
        return np.concatenate(pts)

    # ---- the search ----
    def elapsed(self):
        return time.perf_counter() - self.start

    def unknown_volume_estimate(self):
        return max(self.domain_volume - self.safe_volume - self.violated_volume, 0.0)

    def stop_reason(self):
        o = self.opts
        if not len(self.frontier):
            return "decided"
        if o.decide and self.cex is not None:
            return "decided"
        if not o.decide and o.precision > 0 and self.unknown_volume_estimate() <= o.precision * self.domain_volume:
            return "precision"
        if o.timeout is not None and self.elapsed() >= o.timeout:
            return "timeout"
        if o.max_boxes is not None and self.boxes >= o.max_boxes:
            return "max_boxes"
        return None

    def run(self) -> Result:
        with self.bound.limits():
            return self._run()

    def _run(self) -> Result:
        dom = self.frontier.arrays()
        self.confirm(self.sample_boxes(dom[0], dom[1], max(1, 256 // dom[0].shape[0])))
        if self.cex is None and self.spec.layers is not None:  # falsify before bisecting
            for lo, hi in zip(*dom):
                self.attack(lo, hi)
                if self.cex is not None:
                    break
        reason, inflight = None, None
        batch = min(self.opts.batch_size, 256)
        try:
            while (reason := self.stop_reason()) is None:
                inflight = self.frontier.pop(batch)
                t0 = time.perf_counter()
                self.step(*inflight)
                batch = self.next_batch(inflight[0].shape[0], time.perf_counter() - t0)
                inflight = None
                if self.progress is not None:
                    self.progress(1.0 - self.unknown_volume_estimate() / self.domain_volume, self.boxes, self.elapsed())
        except KeyboardInterrupt:
            reason = "interrupted"
            if inflight is not None:  # counted as unknown again: conservative even if half committed
                self.frontier.push(*inflight)
        if reason == "decided" and self.leaves:
            reason = "max_depth"
        return self.finish(reason)

    def next_batch(self, n, seconds, target: float = 1.0):
        """The next batch size: about ``target`` seconds of work (the cost per box varies with the boxes
        by orders of magnitude), at most ``batch_size``, and no more than the time left allows."""
        per_box = max(seconds, 1e-6) / max(n, 1)
        allowed = target
        if self.opts.timeout is not None:
            allowed = min(allowed, max(self.opts.timeout - self.elapsed(), 0.0))
        return int(min(self.opts.batch_size, max(16, allowed / per_box)))

    def step(self, lower, upper, depth, known):
        spec, opts = self.spec, self.opts
        self.boxes += lower.shape[0]
        if spec.trivial is not None:
            total = float(_volumes(lower, upper, self.dims).sum())
            if opts.keep_boxes:
                self.kept[spec.trivial].append((lower, upper))
            if spec.trivial == "safe":
                self.safe_volume += total
            else:
                self.confirm(0.5 * (lower[:1] + upper[:1]))
                self.violated_volume += total
            return
        # in decide mode only proofs of safety need tight bounds: a violation is decided by a point
        m_lo, m_hi, info = self.bound(spec.layers, lower, upper, keep=True, upper_needed=not opts.decide,
                                      prior=self.prior.unpack(known))
        safe, violated = spec.classify(m_lo, m_hi)
        unknown = ~(safe | violated)
        if self.cex is None and violated.any():
            self.confirm(0.5 * (lower[violated][:1] + upper[violated][:1]))
        u_lo, u_hi, u_depth = lower[unknown], upper[unknown], depth[unknown]
        children = None
        if u_lo.shape[0]:
            centres = 0.5 * (u_lo + u_hi)
            y = forward(self.net, centres)
            hit = self.alternative_hit(y)
            if self.cex is None:
                randoms = u_lo + self.rng.random(u_lo.shape) * (u_hi - u_lo)
                self.confirm(np.concatenate([centres[hit >= 0], randoms]))
            if self.cex is None:
                self.falsify(u_lo, u_hi, y @ spec.A.T - spec.b)
            if not unknown.all():
                info = _select(info, unknown)
            targets = target_rows(m_lo[unknown], m_hi[unknown], spec.groups, hit)
            dims = self.split(spec.layers, u_lo, u_hi, self.scale, targets, info)
            rows = np.arange(u_lo.shape[0])
            mid = 0.5 * (u_lo[rows, dims] + u_hi[rows, dims])
            can = (u_depth < opts.max_depth) & (mid > u_lo[rows, dims]) & (mid < u_hi[rows, dims])
            if not can.all():
                if opts.complete:
                    self.exact(u_lo[~can], u_hi[~can], _select(info, ~can), m_lo[unknown][~can],
                               m_hi[unknown][~can])
                else:
                    self.leaves.append((u_lo[~can], u_hi[~can]))
            if can.any():
                r, d, mv = rows[can], dims[can], mid[can]
                left_hi, right_lo = u_hi[can].copy(), u_lo[can].copy()
                left_hi[np.arange(r.size), d] = mv
                right_lo[np.arange(r.size), d] = mv
                handed = self.prior.pack([(a[can], b[can]) for a, b in info["pre"]])
                children = (np.concatenate([u_lo[can], right_lo]), np.concatenate([left_hi, u_hi[can]]),
                            np.concatenate([u_depth[can] + 1, u_depth[can] + 1]), np.concatenate([handed, handed]))
        # commit
        if opts.keep_boxes:
            self.kept["safe"].append((lower[safe], upper[safe]))
            self.kept["violated"].append((lower[violated], upper[violated]))
        if children is not None:
            self.frontier.push(*children)
        self.safe_volume += float(_volumes(lower[safe], upper[safe], self.dims).sum())
        self.violated_volume += float(_volumes(lower[violated], upper[violated], self.dims).sum())

    def exact(self, lower, upper, info, m_lo, m_hi):
        """Decide boxes that cannot be split any further with the MILP of :mod:`nnverify.milp`: a safe box
        counts as safe, a box with a confirmed counterexample stays unknown in volume (it contains a
        violation, not only violations), anything else stays unknown."""
        left = []
        for i in range(lower.shape[0]):
            remaining = None if self.opts.timeout is None else self.opts.timeout - self.elapsed()
            if remaining is not None and remaining <= 0:
                left.append(i)
                continue
            pre = [(a[i], b[i]) for a, b in info["pre"]]
            bound = float(max(np.max(np.abs(m_lo[i])), np.max(np.abs(m_hi[i]))))
            status, x = decide_box(self.spec.layers, lower[i], upper[i], pre, self.spec.groups, bound, remaining)
            self.exact_boxes += 1
            if status == "safe":
                vol = float(_volumes(lower[i:i + 1], upper[i:i + 1], self.dims).sum())
                self.safe_volume += vol
                self.exact_volume += vol
                if self.opts.keep_boxes:
                    self.kept["safe"].append((lower[i:i + 1], upper[i:i + 1]))
                continue
            if status == "violated":
                self.confirm(x[None, :])
            left.append(i)
        if left:
            self.leaves.append((lower[left], upper[left]))

    def finish(self, reason) -> Result:
        u_lo, u_hi = _stack([self.frontier.arrays()] + self.leaves, self.net.n_inputs)
        u_vol = _volumes(u_lo, u_hi, self.dims)
        unknown_volume = float(u_vol.sum())
        n_unknown = u_lo.shape[0]
        dom = self.domain_volume
        lower = self.violated_volume / dom * (1 - 1e-12)
        upper = min(1.0, (self.violated_volume + unknown_volume) / dom * (1 + 1e-12))
        estimate, ci = lower, (lower, lower)
        if n_unknown == 0:
            upper = lower = self.violated_volume / dom if self.violated_volume else 0.0
            lower, upper = min(lower, 1.0), min(upper, 1.0)
            estimate, ci = lower, (lower, upper)
        elif self.opts.samples:
            estimate, ci, pts = self._estimate(u_lo, u_hi, u_vol, lower, unknown_volume / dom)
            self.confirm(pts)
        if self.cex is not None:
            status = Status.VIOLATED
        elif n_unknown == 0 and self.violated_volume == 0:
            status = Status.VERIFIED
        else:
            status = Status.UNKNOWN
        if status is Status.VERIFIED:
            lower = upper = estimate = 0.0
            ci = (0.0, 0.0)
        rate = ViolationRate(lower, upper, min(max(estimate, lower), upper),
                             (max(ci[0], lower), min(ci[1], upper)))
        volumes = {"domain": dom, "safe": self.safe_volume, "violated": self.violated_volume,
                   "unknown": unknown_volume, "unknown_boxes": int(n_unknown)}
        if self.opts.complete:
            volumes.update(exact_safe=self.exact_volume, exact_boxes=self.exact_boxes)
        regions = None
        if self.opts.keep_boxes:
            regions = {k: _stack(v, self.net.n_inputs) for k, v in self.kept.items()}
            regions["unknown"] = (u_lo, u_hi)
        return Result(self.prop, status, rate, self.cex, self.boxes, self.elapsed(), reason, volumes,
                      self.opts.method, self.opts.split, regions)

    def _estimate(self, u_lo, u_hi, u_vol, lower, gap):
        """Uniform samples over the unknown boxes: lower + gap * (Wilson 95% interval of the hit rate)."""
        n = self.opts.samples
        total = u_vol.sum()
        if total > 0:
            idx = self.rng.choice(u_lo.shape[0], size=n, p=u_vol / total)
        else:
            idx = self.rng.integers(0, u_lo.shape[0], size=n)
        pts = u_lo[idx] + self.rng.random((n, u_lo.shape[1])) * (u_hi[idx] - u_lo[idx])
        hits = int(self.prop.violates(forward(self.net, pts)).sum())
        p = hits / n
        z = 1.959963984540054
        centre = (p + z * z / (2 * n)) / (1 + z * z / n)
        half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
        return lower + gap * p, (lower + gap * max(centre - half, 0.0), lower + gap * min(centre + half, 1.0)), pts
