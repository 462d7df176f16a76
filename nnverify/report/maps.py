"""Violation maps: where, over two chosen inputs, a property is proved safe, proved violated, or unknown.

:func:`violation_map` fixes every other input (by default at the centre of the property's box),
bisects the 2-D slice with :func:`nnverify.verify` and keeps its boxes. The map is sound in the same
sense as a result: a cell drawn safe holds no violating point of the slice, a cell drawn violated
holds only violating points, and what the budget left undecided is drawn as unknown.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nnverify.errors import PropertyError
from nnverify.report.result import Result
from nnverify.search.engine import VerifyOptions, verify
from nnverify.spec.indices import check_index
from nnverify.spec.property import Box, Property

SAFE, VIOLATED, UNKNOWN = 0, 1, 2
_KINDS = (("safe", SAFE), ("violated", VIOLATED), ("unknown", UNKNOWN))


@dataclass(frozen=True, eq=False)
class ViolationMap:
    """The rectangles of a 2-D slice with their status (``SAFE``, ``VIOLATED``, ``UNKNOWN``).

    ``lower``/``upper`` are (k, 2) corners over the inputs ``dims``; ``point`` is the full input vector
    of the slice (its ``dims`` entries are the slice's centre); ``extent`` is ((x_lo, x_hi), (y_lo, y_hi)).
    """

    property: Property
    dims: tuple
    point: np.ndarray
    extent: tuple
    lower: np.ndarray
    upper: np.ndarray
    status: np.ndarray
    result: Result

    def area(self, status: int) -> float:
        """Share of the slice's area with this status."""
        w = np.prod(self.upper - self.lower, axis=1)
        total = np.prod([hi - lo for lo, hi in self.extent])
        return float(w[self.status == status].sum() / total) if total > 0 else 0.0

    def grid(self, resolution: int = 200) -> np.ndarray:
        """The status at the centres of a ``resolution`` x ``resolution`` grid, rows along the second
        input (row 0 at its lower end): a raster for plotting."""
        (x0, x1), (y0, y1) = self.extent
        xs = x0 + (np.arange(resolution) + 0.5) * (x1 - x0) / resolution
        ys = y0 + (np.arange(resolution) + 0.5) * (y1 - y0) / resolution
        out = np.full((resolution, resolution), UNKNOWN, dtype=np.int8)
        for lo, hi, s in zip(self.lower, self.upper, self.status):
            ix = (xs >= lo[0]) & (xs <= hi[0])
            iy = (ys >= lo[1]) & (ys <= hi[1])
            if s != UNKNOWN:
                out[np.ix_(iy, ix)] = s
        return out


def _slice(prop: Property, dims, fixed, box: int):
    """The two mapped inputs, checked, and the point that fixes the others."""
    if not (isinstance(box, (int, np.integer)) and 0 <= box < len(prop.domain)):
        raise PropertyError(f"property {prop.name!r} has {len(prop.domain)} input boxes; box {box} does not exist")
    b = prop.domain[box]
    dims = tuple(dims)
    if len(dims) != 2:
        raise PropertyError(f"a map needs two inputs, got {len(dims)}")
    i, j = dims = tuple(check_index(d, b.dim, "input") for d in dims)
    if i == j:
        raise PropertyError(f"a map needs two different inputs, got {i} twice")
    point = (b.lower + b.upper) / 2
    for k, v in dict(fixed or {}).items():
        k = check_index(k, b.dim, "input", label="fixed input")
        if k in dims:
            raise PropertyError(f"input {k} is mapped, it cannot also be fixed")
        if not b.lower[k] <= v <= b.upper[k]:
            raise PropertyError(f"fixed input {k} = {v} lies outside the property's box "
                                f"[{b.lower[k]:g}, {b.upper[k]:g}]")
        point[k] = v
    return dims, point


def violation_map(net, prop: Property, dims=(0, 1), fixed=None, box: int = 0,
                  options: VerifyOptions | None = None, **overrides) -> ViolationMap:
    """Map ``prop`` over inputs ``dims = (i, j)`` with the others fixed (``fixed``: {index: value},
    default the centre of the box ``box`` of the property's domain).

    The slice is bisected until the undecided area is below ``precision`` (default 1e-3 of the slice)
    or the budget runs out; options as for :func:`nnverify.verify` (with whole boxes only:
    ``partial=False``).
    """
    dims, point = _slice(prop, dims, fixed, box)
    b = prop.domain[box]
    flat = [d for d in dims if b.lower[d] == b.upper[d]]
    if flat:
        raise PropertyError(f"property {prop.name!r} fixes input {flat[0]} (its box is [{b.lower[flat[0]]}, "
                            f"{b.upper[flat[0]]}]): a map needs two inputs that vary")
    lo, hi = point.copy(), point.copy()
    lo[list(dims)], hi[list(dims)] = b.lower[list(dims)], b.upper[list(dims)]
    sliced = Property(prop.name, (Box(lo, hi),), prop.unsafe, prop.description)
    opts = options or VerifyOptions()
    # a map draws whole boxes: the proved parts of undecided ones (partial volumes) cannot be drawn
    result = verify(net, sliced, opts, keep_boxes=True, decide=False, partial=False, **overrides)
    parts = [(r_lo[:, dims], r_hi[:, dims], np.full(len(r_lo), code, dtype=np.int8))
             for kind, code in _KINDS for r_lo, r_hi in [result.regions[kind]] if len(r_lo)]
    if parts:
        lower, upper, status = (np.concatenate(x) for x in zip(*parts))
    else:
        lower, upper, status = np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, dtype=np.int8)
    point[list(dims)] = (b.lower[list(dims)] + b.upper[list(dims)]) / 2
    extent = tuple((float(b.lower[d]), float(b.upper[d])) for d in dims)
    return ViolationMap(sliced, dims, point, extent, lower, upper, status, result)


def plot_map(vmap: ViolationMap, ax=None, names=None, title=None):
    """Draw ``vmap`` on a matplotlib axis (needs matplotlib: ``pip install matplotlib``)."""
    try:
        import matplotlib.pyplot as plt
        from matplotlib.colors import ListedColormap
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise PropertyError("drawing a map needs matplotlib: pip install matplotlib") from e
    if ax is None:
        _, ax = plt.subplots(figsize=(5, 4))
    (x0, x1), (y0, y1) = vmap.extent
    cmap = ListedColormap(["#4c9a5a", "#c8423a", "#cfcfcf"])
    ax.imshow(vmap.grid(), origin="lower", extent=(x0, x1, y0, y1), aspect="auto", cmap=cmap, vmin=0, vmax=2,
              interpolation="nearest")
    i, j = vmap.dims
    ax.set_xlabel(names[i] if names else f"input {i}")
    ax.set_ylabel(names[j] if names else f"input {j}")
    ax.set_title(title or f"{vmap.property.name}: violated {vmap.area(VIOLATED):.1%}, unknown {vmap.area(UNKNOWN):.1%}")
    from matplotlib.patches import Patch
    ax.legend(handles=[Patch(color=c, label=t) for c, t in zip(cmap.colors, ("safe", "violated", "unknown"))],
              loc="upper right", fontsize="small", framealpha=0.8)
    return ax
