"""How much of an undecided box's unknown share tighter bounds of the same box could prove: the
ceilings of per-box work, on the boxes a violation-rate search leaves undecided.

    python benchmarks/ceilings.py                          # ACAS Xu 2_7 property 2, Unsafe-PPO T6L
    python benchmarks/ceilings.py --cases "safe_ppo T5R" --boxes 50000 --sample 500

As in benchmarks/splits.py, a rate search (one process, the default split) runs to ``--boxes`` boxes and
``--sample`` of its undecided boxes are drawn with a chance proportional to their volume. For each drawn
box the script prints the mean share left unknown (1 minus the shares proved safe and violated, 0 for
a box proved whole):

* ``crown``: the box's own crown bounds, the proved parts as the search computes them;
* ``affine, exactly``: the same affine bounds with the proved set's volume sampled (``--points`` per
  box) instead of bounded: what the bookkeeping of several rows (:mod:`nnverify.search.partial`) loses;
* ``alpha``: the bounds of ``--method alpha`` (ReLU lower slopes optimised for each row's minimum);
* ``exact pre-activations``: crown with every layer's input bounds replaced by the range of the
  ``--points`` sampled points (tighter than any sound bound can be: a ceiling, not a method);
* ``unstable units``: the mean count of ReLU units whose crown bounds straddle 0, per box.

Lower is better. A technique that makes each box's bounds tighter gains at most the distance from
``crown`` to the ceilings, per box; the gap of a whole search closes as the boxes grow in number
(benchmarks/convergence.py measures how fast).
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
from splits import undecided, unknown  # noqa: E402

import nnverify  # noqa: E402
from nnverify.bounds import get_method  # noqa: E402
from nnverify.bounds.crown import crown_bounds  # noqa: E402
from nnverify.model.layers import ReLU  # noqa: E402
from nnverify.model.network import forward_layers  # noqa: E402
from nnverify.search.compiled import CompiledProperty  # noqa: E402


def sampled_unknown(compiled, bounds, X):
    """Per box, the share of the points ``X`` (n, s, d) that the affine bounds prove neither safe nor
    violated (exact volumes of the proved sets, up to sampling)."""
    cl, kl = compiled.excluding(bounds.affine_lower)
    cu, ku = bounds.affine_upper
    low = np.einsum("nrd,nsd->nsr", cl, X) + kl[:, None, :]
    high = np.einsum("nrd,nsd->nsr", cu, X) + ku[:, None, :]
    safe = np.ones(X.shape[:2], dtype=bool)
    violated = np.zeros(X.shape[:2], dtype=bool)
    for idx in compiled.groups:
        safe &= (low[:, :, idx] > 0).any(axis=2)
        violated |= (high[:, :, idx] <= 0).all(axis=2)
    s, v = compiled.classify(bounds.lower, bounds.upper)
    return np.where(s | v, 0.0, 1.0 - (safe | violated).mean(axis=1))


def sampled_pre(layers, X):
    """Per layer, the (min, max) over the points of each box of the values entering it."""
    n, s, d = X.shape
    acts = forward_layers(layers, X.reshape(n * s, d), keep=True)[:-1]
    return tuple((v.reshape(n, s, -1).min(axis=1), v.reshape(n, s, -1).max(axis=1)) for v in acts)


def measure(name, net, prop, boxes, sample, points, seed=0):
    rng = np.random.default_rng(seed)
    drawn = undecided(name, net, prop, boxes, sample, nnverify.VerifyOptions().split, rng)
    if drawn is None:
        return
    L, H, left, bounded = drawn
    compiled = CompiledProperty.of(net, prop)
    X = L[:, None, :] + rng.random((L.shape[0], points, L.shape[1])) * (H - L)[:, None, :]
    layers = compiled.layers
    crown = crown_bounds(layers, L, H, keep=True)
    rows = {
        "crown": unknown(compiled, crown, L, H),
        "affine, exactly": sampled_unknown(compiled, crown, X),
        "alpha": unknown(compiled, get_method("alpha")(layers, L, H, keep=True), L, H),
        "exact pre-activations": unknown(compiled, crown_bounds(layers, L, H, keep=True,
                                                                prior=sampled_pre(layers, X)), L, H),
    }
    unstable = sum(((lo < 0) & (hi > 0)).sum(axis=1) for layer, (lo, hi) in zip(layers, crown.pre)
                   if type(layer) is ReLU)
    print(f"{name}: {L.shape[0]} of {left} undecided boxes after {bounded} boxes; mean unknown share")
    base = rows["crown"].mean()
    for label, u in rows.items():
        print(f"  {label:<24} {u.mean():.4f}  ({u.mean() / base:.2f}x crown's)")
    print(f"  unstable units per box   {np.mean(unstable):.1f} (median {np.median(unstable):.0f})")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", default="acas 2_7 p2,unsafe_ppo T6L", help="comma-separated case names")
    ap.add_argument("--boxes", type=int, default=100_000, help="boxes of the search whose undecided boxes are drawn")
    ap.add_argument("--sample", type=int, default=600, help="undecided boxes drawn")
    ap.add_argument("--points", type=int, default=2000, help="points sampled per drawn box")
    a = ap.parse_args(argv)
    for name, net, prop in violation_rate.by_name(a.cases):
        measure(name, net, prop, a.boxes, a.sample, a.points)


if __name__ == "__main__":
    main()
