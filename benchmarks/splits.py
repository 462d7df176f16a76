"""How well each split heuristic chooses, against the best single cut, on the boxes a violation-rate
search leaves undecided.

    python benchmarks/splits.py                          # ACAS Xu 2_7 property 2, Unsafe-PPO T6L
    python benchmarks/splits.py --cases "safe_ppo T5R" --boxes 50000 --sample 500
    python benchmarks/splits.py --split relax            # the boxes that relax's search leaves

For each case (a name of benchmarks/violation_rate.py's cases, study included) a rate search runs to
``--boxes`` boxes (one process; splitting with ``--split``, smear by default) and keeps its undecided
boxes; ``--sample`` of them are drawn with a chance proportional to their volume. Each drawn box is
bounded (crown) and its unknown share computed (1 minus the shares its affine bounds prove safe and
violated, :mod:`nnverify.search.partial`). Then every input side is tried: the box is halved along it,
both halves are bounded, and their mean unknown share is recorded. The script prints the drawn boxes'
mean unknown share before any cut, after the best cut of each box (the one-step oracle, ``d`` times the
bounding work), and after the cut each heuristic of nnverify.search.split.SPLITS picks. Lower is better;
a heuristic at the oracle's value chooses as well as trying every side would, one step ahead.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import violation_rate  # noqa: E402

import nnverify  # noqa: E402
from nnverify.bounds import get_method  # noqa: E402
from nnverify.model.network import forward  # noqa: E402
from nnverify.search.compiled import CompiledProperty  # noqa: E402
from nnverify.search.kernel import alternative_hit, proved_parts  # noqa: E402
from nnverify.search.split import SPLITS, target_rows  # noqa: E402


def unknown(compiled, bounds, lower, upper):
    """Per box, the share its bounds leave unknown (0 for a box proved safe or violated whole)."""
    safe, violated = compiled.classify(bounds.lower, bounds.upper)
    f = proved_parts(compiled, bounds.affine_lower, bounds.affine_upper, lower, upper)
    return np.where(safe | violated, 0.0, 1.0 - f.sum(axis=1))


def unknown_share(compiled, lower, upper):
    """Per box, the share its crown bounds leave unknown, and those bounds."""
    b = get_method("crown")(compiled.layers, lower, upper, keep=True)
    return unknown(compiled, b, lower, upper), b


def undecided(name, net, prop, boxes, sample, split="relax", rng=None):
    """A rate search (one process) to ``boxes`` boxes splitting with ``split``, and ``sample`` of the
    boxes it leaves undecided drawn with a chance proportional to their volume: ``(lower, upper,
    undecided, bounded)``, or None (printed) when nothing is undecided."""
    opts = nnverify.VerifyOptions(timeout=None, max_boxes=boxes, precision=0.0, jobs=1, split=split)
    r = nnverify.verify(net, prop, opts, keep_boxes=True)
    lo, hi = r.regions["unknown"]
    if lo.shape[0] == 0:
        print(f"{name}: nothing undecided after {r.boxes} boxes")
        return None
    vol = np.prod(np.where(hi > lo, hi - lo, 1.0), axis=1)
    rng = np.random.default_rng(0) if rng is None else rng
    pick = rng.choice(lo.shape[0], size=min(sample, lo.shape[0]), replace=False, p=vol / vol.sum())
    return lo[pick], hi[pick], lo.shape[0], r.boxes


def measure(name, net, prop, boxes, sample, split):
    drawn = undecided(name, net, prop, boxes, sample, split)
    if drawn is None:
        return
    L, H, left, bounded = drawn
    compiled = CompiledProperty.of(net, prop)
    n, d = L.shape
    before, b = unknown_share(compiled, L, H)
    after = np.full((n, d), np.inf)  # mean unknown share of the two halves, per side cut
    for j in np.flatnonzero((H > L).any(axis=0)):
        mid = 0.5 * (L[:, j] + H[:, j])
        left_hi, right_lo = H.copy(), L.copy()
        left_hi[:, j], right_lo[:, j] = mid, mid
        u, _ = unknown_share(compiled, np.concatenate([L, right_lo]), np.concatenate([left_hi, H]))
        after[:, j] = np.where(H[:, j] > L[:, j], 0.5 * (u[:n] + u[n:]), np.inf)
    dom = prop.domain[0]
    scale = np.where(dom.upper > dom.lower, dom.upper - dom.lower, 1.0)
    hit = alternative_hit(compiled.unsafe or prop.unsafe, forward(compiled.inner or net, 0.5 * (L + H)))
    rows = target_rows(b.lower, b.upper, compiled.groups, hit)
    print(f"{name}: {n} of {left} undecided boxes after {bounded} boxes ({split}); mean unknown share "
          f"{before.mean():.4f} uncut, {after.min(axis=1).mean():.4f} after the best cut")
    for h in sorted(SPLITS):
        dims = SPLITS[h](compiled.layers, L, H, scale, rows, b)
        got = after[np.arange(n), dims].mean()
        print(f"  {h:<8} {got:.4f}  ({got / after.min(axis=1).mean():.2f}x the best cut's)")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", default="acas 2_7 p2,unsafe_ppo T6L", help="comma-separated case names")
    ap.add_argument("--boxes", type=int, default=100_000, help="boxes of the search whose undecided boxes are drawn")
    ap.add_argument("--sample", type=int, default=1500, help="undecided boxes drawn")
    ap.add_argument("--split", default="smear", choices=sorted(SPLITS), help="the heuristic of the search")
    a = ap.parse_args(argv)
    for name, net, prop in violation_rate.by_name(a.cases):
        measure(name, net, prop, a.boxes, a.sample, a.split)


if __name__ == "__main__":
    main()
