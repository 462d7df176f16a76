"""Bisection of a batch of boxes, each along its own dimension: a pure function of the boxes.

Box ``i`` is cut at the midpoint of side ``dims[i]`` into a lower and an upper half, one level deeper.
It is a **leaf** instead (left as it is) when it is at ``max_depth`` or when that side has no float
strictly between its ends (a side of width zero, or two adjacent floats): halving it would give a
child equal to its parent.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nnverify.spec.volume import midpoint


@dataclass(frozen=True, eq=False)
class Halves:
    """The children of the boxes that were cut: the lower halves of the cut boxes in order, then their
    upper halves, so child ``j`` and child ``j + k`` (``k`` boxes cut) share a parent."""

    lower: np.ndarray  #: (2k, d)
    upper: np.ndarray  #: (2k, d)
    depth: np.ndarray  #: (2k,) the parents' depth plus one
    leaf: np.ndarray  #: (n,) True for a box that was not cut; ``~leaf`` picks the k parents


def bisect(lower, upper, depth, dims, max_depth: int) -> Halves:
    """Cut each box ``[lower[i], upper[i]]`` (n, d), at depth ``depth[i]``, along side ``dims[i]``."""
    rows = np.arange(lower.shape[0])
    mid = midpoint(lower[rows, dims], upper[rows, dims])
    cut = (depth < max_depth) & (mid > lower[rows, dims]) & (mid < upper[rows, dims])
    d, m = dims[cut], mid[cut]
    left_hi, right_lo = upper[cut].copy(), lower[cut].copy()
    left_hi[np.arange(d.size), d] = m
    right_lo[np.arange(d.size), d] = m
    deeper = depth[cut] + 1
    return Halves(np.concatenate([lower[cut], right_lo]), np.concatenate([left_hi, upper[cut]]),
                  np.concatenate([deeper, deeper]), ~cut)
