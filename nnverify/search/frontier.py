"""The frontier of boxes still to examine, bucketed by depth.

Boxes come out largest first (shallowest depth: breadth first), which shrinks the unknown volume, and
so the gap between the violation-rate bounds, fastest. Once the frontier holds more than ``cap``
boxes it hands out the deepest first (depth first), which resolves boxes without growing it, so
memory stays bounded however long the search runs: about ``cap + max_depth * batch`` boxes.
"""

from __future__ import annotations

import numpy as np


class Frontier:
    """Boxes waiting to be bounded; each may carry a row of ``extra`` values (``extra`` columns; the
    engine keeps there the bounds its parent box proved, see :mod:`nnverify.bounds.prior`)."""

    def __init__(self, dim: int, cap: int, extra: int = 0):
        self.dim, self.cap, self.extra = dim, cap, extra
        self.buckets = {}  # depth -> list of (lower, upper, extra) chunks
        self.size = 0

    def __len__(self):
        return self.size

    def push(self, lower, upper, depth, extra=None):
        if extra is None:
            extra = np.empty((lower.shape[0], 0))
        depth = np.broadcast_to(np.asarray(depth), (lower.shape[0],))
        for d in np.unique(depth):
            m = depth == d
            chunk = (lower, upper, extra) if m.all() else (lower[m], upper[m], extra[m])
            self.buckets.setdefault(int(d), []).append(chunk)
            self.size += chunk[0].shape[0]

    def pop(self, n: int):
        """Up to ``n`` boxes, as (lower, upper, depth, extra)."""
        los, his, exs, deps, got = [], [], [], [], 0
        while got < n and self.buckets:
            d = max(self.buckets) if self.size > self.cap else min(self.buckets)
            chunks = self.buckets[d]
            lo, hi, ex = chunks.pop()
            if not chunks:
                del self.buckets[d]
            take = min(n - got, lo.shape[0])
            if take < lo.shape[0]:
                self.buckets.setdefault(d, []).append((lo[take:], hi[take:], ex[take:]))
                lo, hi, ex = lo[:take], hi[:take], ex[:take]
            los.append(lo), his.append(hi), exs.append(ex), deps.append(np.full(take, d))
            got += take
            self.size -= take
        if not los:
            return (np.empty((0, self.dim)), np.empty((0, self.dim)), np.empty(0, dtype=int),
                    np.empty((0, self.extra)))
        return np.concatenate(los), np.concatenate(his), np.concatenate(deps), np.concatenate(exs)

    def arrays(self, extra: bool = False):
        """Every box still in the frontier (for the final accounting): ``(lower, upper)``, and with
        ``extra`` their extra rows too."""
        chunks = [c for cs in self.buckets.values() for c in cs]
        if not chunks:
            empty = (np.empty((0, self.dim)), np.empty((0, self.dim)))
            return empty + ((np.empty((0, self.extra)),) if extra else ())
        out = np.concatenate([c[0] for c in chunks]), np.concatenate([c[1] for c in chunks])
        return out + ((np.concatenate([c[2] for c in chunks]),) if extra else ())
