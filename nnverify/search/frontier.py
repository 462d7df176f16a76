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
    engine keeps there the bounds its parent box proved, see :mod:`nnverify.bounds.prior`).

    Boxes are bucketed by a ``key``, their depth unless the engine gives another: a box whose unproved
    part is a fraction ``f`` of it weighs in the unknown volume what a box ``log2(1 / f)`` levels
    deeper does, so the engine keys it that much deeper (partial volumes) and it waits behind the boxes
    with more left to prove."""

    def __init__(self, dim: int, cap: int, extra: int = 0):
        self.dim, self.cap, self.extra = dim, cap, extra
        self.buckets = {}  # key -> list of (lower, upper, depth, extra) chunks
        self.size = 0

    def __len__(self):
        return self.size

    def push(self, lower, upper, depth, extra=None, key=None):
        if extra is None:
            extra = np.empty((lower.shape[0], 0))
        depth = np.broadcast_to(np.asarray(depth), (lower.shape[0],))
        key = depth if key is None else np.broadcast_to(np.asarray(key), (lower.shape[0],))
        for k in _distinct(key):
            m = key == k
            chunk = (lower, upper, depth, extra) if m.all() else (lower[m], upper[m], depth[m], extra[m])
            self.buckets.setdefault(int(k), []).append(chunk)
            self.size += chunk[0].shape[0]

    def pop(self, n: int):
        """Up to ``n`` boxes, as (lower, upper, depth, extra)."""
        los, his, exs, deps, got = [], [], [], [], 0
        while got < n and self.buckets:
            k = max(self.buckets) if self.size > self.cap else min(self.buckets)
            chunks = self.buckets[k]
            lo, hi, dp, ex = chunks.pop()
            if not chunks:
                del self.buckets[k]
            take = min(n - got, lo.shape[0])
            if take < lo.shape[0]:
                self.buckets.setdefault(k, []).append((lo[take:], hi[take:], dp[take:], ex[take:]))
                lo, hi, dp, ex = lo[:take], hi[:take], dp[:take], ex[:take]
            los.append(lo), his.append(hi), exs.append(ex), deps.append(dp)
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
        return out + ((np.concatenate([c[3] for c in chunks]),) if extra else ())


def _distinct(keys):
    """The distinct values of ``keys``, ascending (np.unique without its first-call cost: it imports
    numpy.ma, a sixtieth of a second of a one-process run)."""
    if keys.size == 0:
        return keys
    s = np.sort(keys)
    return s[np.concatenate([[True], s[1:] != s[:-1]])]
