"""The frontier of boxes still to examine, bucketed by a key (their depth, or deeper by how little of
them is left to prove).

Boxes come out with the smallest key first (the largest unknown volume: breadth first), which shrinks
the unknown volume, and so the gap between the violation-rate bounds, fastest. Memory stays bounded
however long the search runs, in one of two ways the engine chooses:

* **deciding** a property, once more than ``cap`` boxes wait, the frontier hands out the largest key
  first (depth first), which resolves boxes without growing it: about ``cap + max_depth * batch``
  boxes;
* **measuring** a violation rate, up to ``spill`` boxes more wait beyond ``cap`` in a compact form:
  the boxes with the largest keys lose the leading columns of their extra rows (the bounds their
  parent proved, nine tenths of a box's memory on a policy network) and get ``fill`` (bounds that say
  nothing) in their place when they come out. Beyond ``cap + spill`` the engine takes the boxes with
  the least unknown volume out for good (:meth:`Frontier.evict`; they count as unknown). Either way
  the search stays where the unknown volume is: gone depth first it would spend the rest of its budget
  on the boxes that matter least, and the bracket would stop closing.
"""

from __future__ import annotations

import numpy as np


class _Buckets:
    """Chunks of boxes ``(lower, upper, depth, extra)`` by integer key."""

    def __init__(self):
        self.chunks = {}
        self.size = 0

    def put(self, lower, upper, depth, extra, key):
        for k in _distinct(key):
            m = key == k
            chunk = (lower, upper, depth, extra) if m.all() else (lower[m], upper[m], depth[m], extra[m])
            self.chunks.setdefault(int(k), []).append(chunk)
            self.size += chunk[0].shape[0]

    def end(self, largest: bool):
        """The largest (or smallest) key held, or None."""
        if not self.chunks:
            return None
        return max(self.chunks) if largest else min(self.chunks)

    def take(self, k: int, n: int):
        """Up to ``n`` boxes of key ``k`` (one chunk at most)."""
        chunks = self.chunks[k]
        lo, hi, dp, ex = chunks.pop()
        if not chunks:
            del self.chunks[k]
        take = min(n, lo.shape[0])
        if take < lo.shape[0]:
            self.chunks.setdefault(k, []).append((lo[take:], hi[take:], dp[take:], ex[take:]))
            lo, hi, dp, ex = lo[:take], hi[:take], dp[:take], ex[:take]
        self.size -= take
        return lo, hi, dp, ex

    def all(self):
        return [c for cs in self.chunks.values() for c in cs]


class Frontier:
    """Boxes waiting to be bounded; each may carry a row of ``extra`` values (``extra`` columns; the
    engine keeps there the bounds its parent box proved, see :mod:`nnverify.bounds.prior`, and the
    parts of it proved).

    Boxes are bucketed by a ``key``, their depth unless the engine gives another: a box whose unproved
    part is a fraction ``f`` of it weighs in the unknown volume what a box ``log2(1 / f)`` levels
    deeper does, so the engine keys it that much deeper (partial volumes) and it waits behind the boxes
    with more left to prove. ``spill`` and ``fill``: see the module docstring (``fill`` is the row of
    the leading extra columns a compact box gets back)."""

    def __init__(self, dim: int, cap: int, extra: int = 0, spill: int = 0, fill=None):
        self.dim, self.cap, self.extra, self.spill = dim, cap, extra, spill
        self.fill = np.empty(0, np.float32) if fill is None else np.asarray(fill, np.float32).reshape(-1)
        self.full, self.compact = _Buckets(), _Buckets()

    def __len__(self):
        return self.full.size + self.compact.size

    @property
    def limit(self) -> int:
        """The most boxes that wait before a decision goes depth first (``cap + spill``)."""
        return self.cap + self.spill

    def push(self, lower, upper, depth, extra=None, key=None):
        if extra is None:
            extra = np.empty((lower.shape[0], 0))
        depth = np.broadcast_to(np.asarray(depth), (lower.shape[0],))
        key = depth if key is None else np.broadcast_to(np.asarray(key), (lower.shape[0],))
        self.full.put(lower, upper, depth, extra, key)
        while self.spill and self.full.size > self.cap:  # the largest keys move to the compact tier
            k = self.full.end(largest=True)
            lo, hi, dp, ex = self.full.take(k, self.full.size - self.cap)
            # (copies: views would keep the whole chunks, and so their memory, alive)
            self.compact.put(lo.copy(), hi.copy(), dp.copy(), ex[:, self.fill.size:].copy(), np.full(lo.shape[0], k))

    def pop(self, n: int):
        """Up to ``n`` boxes, as (lower, upper, depth, extra): the smallest keys first, the largest while
        more than ``limit`` boxes wait."""
        return self._take(n, None)

    def evict(self, n: int):
        """Up to ``n`` boxes of the largest keys (the least unknown volume), as :meth:`pop` gives them."""
        return self._take(n, True)

    def _take(self, n: int, largest: bool | None):
        """Up to ``n`` boxes from the largest keys, the smallest, or (``largest=None``) as :meth:`pop`
        says, decided again for each chunk."""
        los, his, exs, deps, got = [], [], [], [], 0
        while got < n and len(self):
            big = len(self) > self.limit if largest is None else largest
            ends = [(k, store) for store in (self.full, self.compact) if (k := store.end(big)) is not None]
            k, store = (max if big else min)(ends, key=lambda e: e[0])
            lo, hi, dp, ex = store.take(k, n - got)
            if store is self.compact:
                ex = self._widen(ex)
            los.append(lo), his.append(hi), exs.append(ex), deps.append(dp)
            got += lo.shape[0]
        if not los:
            return (np.empty((0, self.dim)), np.empty((0, self.dim)), np.empty(0, dtype=int),
                    np.empty((0, self.extra)))
        return np.concatenate(los), np.concatenate(his), np.concatenate(deps), np.concatenate(exs)

    def _widen(self, tail):
        """Compact extra rows with ``fill`` before them again."""
        if not self.fill.size:
            return tail
        head = np.broadcast_to(self.fill, (tail.shape[0], self.fill.size))
        return np.concatenate([head, tail.astype(np.float32, copy=False)], axis=1)

    def arrays(self, tail: int = 0):
        """Every box still in the frontier (for the final accounting): ``(lower, upper)``, and with
        ``tail`` the last ``tail`` columns of their extra rows (which the compact boxes keep)."""
        chunks = self.full.all() + self.compact.all()
        if not chunks:
            empty = (np.empty((0, self.dim)), np.empty((0, self.dim)))
            return empty + ((np.empty((0, tail)),) if tail else ())
        out = np.concatenate([c[0] for c in chunks]), np.concatenate([c[1] for c in chunks])
        if not tail:
            return out
        return out + (np.concatenate([c[3][:, c[3].shape[1] - tail:] for c in chunks]),)


def _distinct(keys):
    """The distinct values of ``keys``, ascending (np.unique without its first-call cost: it imports
    numpy.ma, a sixtieth of a second of a one-process run)."""
    if keys.size == 0:
        return keys
    s = np.sort(keys)
    return s[np.concatenate([[True], s[1:] != s[:-1]])]
