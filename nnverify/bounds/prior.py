"""Bounds handed down from a box to its children.

A child box lies inside its parent, so every bound the parent's activations' inputs were proved to
satisfy holds on the child as well. The engine keeps, with each box waiting in the frontier, the
bounds entering each activation layer that bounding its parent found, and the bound methods intersect
their own bounds with them layer by layer (their ``prior`` argument). For the forward methods this
tightens every later layer; for ``crown`` it also spares the backward refinement of every unit that
the parent already proved stable, which is most of them.

They are stored as float32, rounded outward (lower ends down, upper ends up), which halves the
memory; a box of the domain itself carries ``[-inf, inf]``, which changes nothing.
"""

from __future__ import annotations

import numpy as np


def to_float32(x, direction):
    """``x`` as float32, each value rounded down (``direction < 0``) or up (``direction > 0``)."""
    with np.errstate(over="ignore"):  # beyond float32's range: +-inf, then stepped back if on the wrong side
        y = x.astype(np.float32)
    wrong = y > x if direction < 0 else y < x
    return np.where(wrong, np.nextafter(y, np.float32(direction * np.inf)), y)


class Prior:
    """Packs the bounds entering the activation layers of ``layers`` (every layer that is not affine)
    into one float32 row per box."""

    def __init__(self, layers, n_inputs: int):
        self.slots = []  # (layer index, units)
        units = n_inputs
        for k, layer in enumerate(layers):
            if layer.is_affine:
                units = layer.out_size
            else:
                self.slots.append((k, units))
        self.n_layers = len(layers)
        self.width = 2 * sum(u for _, u in self.slots)

    def root(self, n: int) -> np.ndarray:
        half = self.width // 2
        return np.concatenate([np.full((n, half), -np.inf, np.float32), np.full((n, half), np.inf, np.float32)], 1)

    def pack(self, pre) -> np.ndarray:
        """``pre`` (the bounds entering each layer, as the bound methods keep them) as rows."""
        if not self.slots:
            return np.empty((pre[0][0].shape[0] if pre else 0, 0), np.float32)
        lo = np.concatenate([to_float32(pre[k][0], -1) for k, _ in self.slots], axis=1)
        hi = np.concatenate([to_float32(pre[k][1], 1) for k, _ in self.slots], axis=1)
        return np.concatenate([lo, hi], axis=1)

    def unpack(self, rows):
        """Per layer: None, or the (lower, upper) float64 bounds entering it."""
        out = [None] * self.n_layers
        half = self.width // 2
        at = 0
        for k, units in self.slots:
            out[k] = (rows[:, at:at + units].astype(np.float64), rows[:, half + at:half + at + units].astype(np.float64))
            at += units
        return out
