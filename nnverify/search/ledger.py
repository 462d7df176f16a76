"""The ledger of a search: what share of the domain is proved safe, proved violated or still unknown.

It owns the volume accounting of :mod:`nnverify.spec.volume` (shares of the domain, summed exactly) and
turns it into the sound violation rate, the statistical estimate of the unknown part, and the
:class:`~nnverify.report.result.Result`, checking the invariants every result must satisfy.

Memory stays bounded however long a search runs: boxes left unknown at ``max_depth`` (leaves) are
counted, not kept; a weighted reservoir of :data:`LEAF_SAMPLE` of them (Efraimidis and Spirakis'
A-ES: each box drawn with a chance that grows with its share) serves the estimate. ``keep_boxes``
is the one way to hold every box.
"""

from __future__ import annotations

import math

import numpy as np

from nnverify.report.result import Result, Status, StopReason, ViolationRate
from nnverify.spec.volume import Domain, ExactSum, uniform

LEAF_SAMPLE = 4096  # leaf boxes kept for the estimate of the unknown part


class InvariantError(AssertionError):
    """A result broke an invariant: a bug in nnverify, never an answer."""


class Ledger:
    """The accounts of one search over ``domain``: what was bounded, proved safe, proved violated or
    left unknown for good; ``rng`` draws the leaves' reservoir and the estimate's points."""

    def __init__(self, domain: Domain, n_inputs: int, rng, keep_boxes: bool = False, complete: bool = False):
        self.domain, self.n_inputs, self.rng = domain, n_inputs, rng
        self.keep_boxes, self.complete = keep_boxes, complete
        self.boxes = 0  # boxes bounded (or decided without bounds)
        self.safe, self.violated, self.leaves, self.exact = ExactSum(), ExactSum(), ExactSum(), ExactSum()
        self.n_leaves = 0
        self.n_set_aside = 0  # of the leaves, boxes set aside to bound the frontier's memory (not at max_depth)
        self.n_violated_boxes = 0
        self.n_safe_boxes = 0
        self.floored = False  # some decided box's share was below 2^-1022 and counted as 0
        self.exact_boxes = 0  # boxes given to the exact check (complete=True)
        self.sample = (np.empty((0, n_inputs)), np.empty((0, n_inputs)), np.empty(0), np.empty(0))
        self.kept = {"safe": [], "violated": [], "leaves": []}
        # proved parts of undecided boxes (nnverify.search.partial): ``parts`` holds the leaves' (for
        # good); ``proved`` every proof, whole boxes and parts, with the parts of waiting boxes added
        # when they are pushed and taken back when they are popped. Those are batch sums rounded once,
        # so ``proved`` is a running sum that serves the stop rule and progress only; the Result
        # recounts the parts of the boxes still waiting (``_proved_totals``).
        self.parts = {"safe": ExactSum(), "violated": ExactSum()}
        self.proved = {"safe": ExactSum(), "violated": ExactSum()}
        self.credited = False  # some part was ever credited
        self.n_partly_violated = 0  # boxes with a part proved violated
        self.history = []  # (boxes, gap) after each round, measuring a rate: how fast the gap closes

    # ---- what the search reports ----
    def add_bounded(self, n: int):
        """``n`` more boxes bounded (the search's ``max_boxes`` budget counts these)."""
        self.boxes += n

    def add_exact_checked(self):
        """One more box given to the exact check, whatever its answer."""
        self.exact_boxes += 1

    def add_safe(self, lower, upper, exact: bool = False):
        shares = self._decided("safe", self.safe, lower, upper)
        self.n_safe_boxes += lower.shape[0]
        if exact and shares is not None:
            self.exact.add_all(shares)

    def add_violated(self, lower, upper):
        self._decided("violated", self.violated, lower, upper)
        self.n_violated_boxes += lower.shape[0]

    def _decided(self, kind, total, lower, upper):
        if lower.shape[0] == 0:
            return None
        shares = self.domain.shares(lower, upper)
        total.add_all(shares)
        self.proved[kind].add_all(shares)
        self.floored |= bool(np.any(shares == 0))
        if self.keep_boxes:
            self.kept[kind].append((lower, upper))
        return shares

    def add_leaves(self, lower, upper, set_aside: bool = False):
        """Boxes that stay unknown for good: they cannot be split further, or (``set_aside``) they left
        a full frontier."""
        if lower.shape[0] == 0:
            return
        if set_aside:
            self.n_set_aside += lower.shape[0]
        shares = self.domain.shares(lower, upper)
        self.leaves.add_all(shares)
        self.n_leaves += lower.shape[0]
        if self.keep_boxes:
            self.kept["leaves"].append((lower, upper))
        with np.errstate(divide="ignore"):
            keys = np.log(self.rng.random(shares.size)) / np.maximum(shares, 1e-300)
        lo, hi, sh, ky = (np.concatenate([a, b]) for a, b in zip(self.sample, (lower, upper, shares, keys)))
        if ky.size > LEAF_SAMPLE:
            top = np.argpartition(-ky, LEAF_SAMPLE)[:LEAF_SAMPLE]
            lo, hi, sh, ky = lo[top], hi[top], sh[top], ky[top]
        self.sample = (lo, hi, sh, ky)

    # ---- proved parts of undecided boxes ----
    def _part_shares(self, lower, upper, fractions):
        """Per box and side, its share of the domain times the fraction proved, rounded down."""
        shares = self.domain.shares(lower, upper)[:, None]
        return np.where(fractions > 0, np.nextafter(shares * fractions, 0.0), 0.0)

    def add_pending(self, lower, upper, fractions):
        """Boxes pushed to the frontier with the fractions (n, 2: safe, violated) of them proved."""
        self._credit(lower, upper, fractions, 1.0, False)

    def drop_pending(self, lower, upper, fractions):
        """Boxes popped from the frontier: their parts are taken back from the running sums."""
        self._credit(lower, upper, fractions, -1.0, False)

    def add_parts(self, lower, upper, fractions):
        """Leaves (unknown for good) with the fractions (n, 2) of them proved safe and violated."""
        self._credit(lower, upper, fractions, 1.0, True)

    def _credit(self, lower, upper, fractions, sign, for_good):
        if lower.shape[0] == 0 or not np.any(fractions > 0):
            return
        parts = self._part_shares(lower, upper, fractions)
        for j, side in enumerate(("safe", "violated")):
            self.proved[side].add_all(sign * parts[:, j])
            if for_good:
                self.parts[side].add_all(parts[:, j])
        if sign > 0:
            self.credited = True
            self.n_partly_violated += int(np.count_nonzero(fractions[:, 1] > 0))

    def unknown_share(self) -> float:
        """About how much of the domain is neither proved safe nor violated (for progress)."""
        proved = self.proved["safe"].value + self.proved["violated"].value
        return max(1.0 - proved / self.domain.total, 0.0)

    def gap(self) -> float:
        """``upper - lower`` of the rates as they stand (for the precision stop rule)."""
        lower, upper = self.domain.rates(self.proved["violated"].value, self.proved["safe"].value)
        return upper - lower

    def record(self):
        """Note the gap after a round (measuring a rate), for :func:`gap_order`."""
        self.history.append((self.boxes, self.gap()))

    # ---- the result ----
    def estimate_points(self, frontier, n):
        """``n`` uniform points of the unknown part (the boxes waiting in ``frontier`` and the leaves),
        or None when nothing is unknown: the statistical estimate counts how many violate."""
        f_lo, f_hi = frontier
        if n == 0 or f_lo.shape[0] + self.n_leaves == 0:
            return None
        return self._points(f_lo, f_hi, self.domain.shares(f_lo, f_hi), n)

    def _proved_totals(self, f_lo, f_hi, parts):
        """The shares proved (violated, safe) for the Result: whole boxes, the leaves' parts and the
        parts of the boxes still waiting (``parts``, their stored fractions), every term non-negative
        and summed exactly (no running sum that was added to and taken from)."""
        totals = []
        pending = None if parts is None or not self.credited else self._part_shares(f_lo, f_hi, parts)
        for j, side in enumerate(("violated", "safe")):
            whole = self.violated if side == "violated" else self.safe
            total = ExactSum()
            for v in whole.partials + self.parts[side].partials:
                total.add(v)
            if pending is not None:
                total.add_all(pending[:, 1 - j])  # pending columns: safe, violated
            totals.append(total.value)
        return totals

    def finish(self, prop, frontier, cex, seconds, reason: StopReason, method, split, hits=None, parts=None):
        """The Result; ``frontier`` holds the boxes still waiting and ``parts`` the fractions of them
        proved (safe, violated; None without partial volumes), ``hits`` says which points of
        :meth:`estimate_points` violate (None: no estimate). A search that ran out of boxes to split
        while some stayed unknown at ``max_depth`` stopped for that reason, not as decided (for
        ``memory`` when some were set aside from a full frontier)."""
        f_lo, f_hi = frontier
        proved_v, proved_s = self._proved_totals(f_lo, f_hi, parts)
        f_share = self.domain.shares(f_lo, f_hi)
        n_unknown = f_lo.shape[0] + self.n_leaves
        if reason is StopReason.DECIDED and self.n_leaves:
            reason = StopReason.MEMORY if self.n_set_aside else StopReason.MAX_DEPTH
        # interrupted, boxes in flight may have been lost (a Ctrl-C inside the frontier's pop) or counted
        # twice (pushed back after their round was committed): count by volume then, and let the
        # statistical interval be the bracket itself
        interrupted = reason is StopReason.INTERRUPTED
        decided = n_unknown == 0 and not interrupted
        if decided and self.n_safe_boxes == 0:
            lower = upper = 1.0
        else:  # V / (V + S) only when no decided share was floored to 0
            lower, upper = self.domain.rates(proved_v, proved_s, decided and not self.floored)
        estimate, ci = lower, (lower, upper)
        if n_unknown and hits is not None and hits.size:
            p, (p_lo, p_hi) = hits.mean(), _wilson(int(hits.sum()), hits.size)
            if not self.credited:
                gap = upper - lower
                estimate, ci = lower + gap * p, (lower + gap * p_lo, lower + gap * p_hi)
            else:  # the samples are uniform over the undecided boxes, their proved parts included
                base = self.violated.value / self.domain.total
                span = (self.leaves.value + math.fsum(f_share.tolist())) / self.domain.total
                estimate, ci = base + span * p, (base + span * p_lo, base + span * p_hi)
        elif n_unknown == 0:
            ci = (lower, lower)
        if interrupted:
            ci = (lower, upper)
        if cex is not None:
            status = Status.VIOLATED
        elif n_unknown == 0 and self.n_violated_boxes == 0 and (decided or upper == 0.0):
            status = Status.VERIFIED
            lower = upper = estimate = 0.0
            ci = (0.0, 0.0)
        else:
            status = Status.UNKNOWN
        rate = ViolationRate(lower, upper, min(max(estimate, lower), upper),
                             (max(ci[0], lower), min(ci[1], upper)))
        total = self.domain.total
        unknown = ExactSum()
        unknown.add(self.leaves.value)
        unknown.add_all(f_share)
        shares = {"safe": self.safe.value / total, "violated": self.violated.value / total,
                  "unknown": unknown.value / total, "unknown_boxes": int(n_unknown)}
        if self.credited:  # the proved parts of undecided boxes, included in safe and violated
            for side, proved in (("safe", proved_s), ("violated", proved_v)):
                whole = (self.safe if side == "safe" else self.violated).value
                shares[f"partial_{side}"] = max(proved - whole, 0.0) / total
                shares[side] = proved / total
            shares["unknown"] = max(unknown.value / total - shares["partial_safe"] - shares["partial_violated"], 0.0)
        if interrupted:  # by volume (see above)
            shares["unknown"] = max(1.0 - shares["safe"] - shares["violated"], 0.0)
        if self.complete:
            shares.update(exact_safe=self.exact.value / total, exact_boxes=self.exact_boxes)
        regions = None
        if self.keep_boxes:
            regions = {k: _stack(self.kept[k], self.n_inputs) for k in ("safe", "violated")}
            regions["unknown"] = _stack(self.kept["leaves"] + [(f_lo, f_hi)], self.n_inputs)
        order = gap_order(self.history) if rate.gap > 0 else None
        result = Result(prop, status, rate, cex, self.boxes, seconds, reason, shares, method, split, regions,
                        gap_order=order)
        check_invariants(result, self.n_violated_boxes + self.n_partly_violated)
        return result

    def _points(self, f_lo, f_hi, f_share, n):
        """``n`` uniform points of the unknown part: of the frontier by share, of the leaves through
        their reservoir (by share while it holds them all, else uniformly: it was drawn by share)."""
        l_lo, l_hi, l_share, _ = self.sample
        leaf_w = l_share if self.n_leaves <= LEAF_SAMPLE else np.full(l_share.size, self.leaves.value / max(l_share.size, 1))
        lo, hi = np.concatenate([f_lo, l_lo]), np.concatenate([f_hi, l_hi])
        w = np.concatenate([f_share, leaf_w])
        total = w.sum()
        idx = self.rng.choice(lo.shape[0], size=n, p=w / total) if total > 0 else self.rng.integers(0, lo.shape[0], n)
        return uniform(lo[idx], hi[idx], self.rng.random((n, lo.shape[1])))


def gap_order(history, least: int = 3):
    """The order ``p`` of the gap's fall, ``gap ~ C boxes^-p``: the least-squares slope on a log scale
    over the rounds after which at least half the final boxes were bounded, given ``history`` as
    ``(boxes, gap)`` pairs in order; None with fewer than ``least`` such rounds (of distinct box counts
    and positive gaps), or when the gap did not fall there (an order below 0.01: halving the gap would
    take more than 2^100 times the boxes). A description of the search, not a bound."""
    if not history:
        return None
    boxes = np.array([b for b, _ in history], dtype=np.float64)
    gaps = np.array([g for _, g in history], dtype=np.float64)
    keep = (boxes >= boxes[-1] / 2) & (gaps > 0) & (boxes > 0)
    boxes, gaps = boxes[keep], gaps[keep]
    if np.unique(boxes).size < least:
        return None
    p = -float(np.polyfit(np.log(boxes), np.log(gaps), 1)[0])
    return p if np.isfinite(p) and p >= 0.01 else None


def _wilson(hits, n, z=1.959963984540054):
    p = hits / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(centre - half, 0.0), min(centre + half, 1.0)


def _stack(chunks, dim):
    if not chunks:
        return np.empty((0, dim)), np.empty((0, dim))
    return np.concatenate([c[0] for c in chunks]), np.concatenate([c[1] for c in chunks])


def check_invariants(result: Result, violated_boxes: int) -> None:
    """Raise :class:`InvariantError` unless ``result`` keeps the promises of docs/violation-rate.md."""
    r = result.violation_rate
    problems = []
    if not (0.0 <= r.lower <= r.upper <= 1.0):
        problems.append(f"0 <= lower <= upper <= 1 fails: [{r.lower}, {r.upper}]")
    if (result.status is Status.VERIFIED) != (r.upper == 0.0):
        problems.append(f"status {result.status.value} with upper {r.upper}")
    if r.lower > 0 and violated_boxes == 0:
        problems.append(f"lower {r.lower} > 0 with no box proved violated")
    cex = result.counterexample
    if (result.status is Status.VIOLATED) != (cex is not None):
        problems.append(f"status {result.status.value} with{'out' if cex is None else ''} a counterexample")
    if cex is not None and not result.property.in_domain(cex.input)[0]:
        problems.append(f"counterexample {np.asarray(cex.input).tolist()} is not a finite point of the domain")
    if problems:
        raise InvariantError(f"property {result.name!r}: " + "; ".join(problems) + " (a bug: please report)")
