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
* ``band, by LP`` (``--band``; a property of one alternative): the box narrowed to ``P``, the part where
  every row's lower affine bound is ``<= 0`` (all of the box its bounds do not prove safe, so every
  point they leave unknown). Each ReLU layer's input ranges are taken over ``P`` instead of the box
  (crown's affine bounds of the layer's inputs minimised by an LP, scipy's HiGHS, layer by layer),
  crown runs again with them, and the new affine bounds (valid on ``P``) prove more of ``P``, sampled
  as in ``affine, exactly``. No rounding is charged: a measurement of what bounds over a polytope
  could give (the cheapest kind of domain that is not a box), not a method;
* ``band, exact ranges`` (``--band``): the same with the ranges of the sampled points in ``P``: its
  ceiling. Sampled ranges are narrower than the true ones, the more so the fewer points (``P`` holds
  only part of them), so this ceiling, like ``exact pre-activations``, rises with ``--points``;
* ``exact pre, sampled`` (``--band``): ``exact pre-activations`` with the proved sets sampled, as in
  the band rows (what to compare ``band, exact ranges`` with);
* ``unstable units``: the mean count of ReLU units whose crown bounds straddle 0, per box.

Lower is better. A technique that makes each box's bounds tighter gains at most the distance from
``crown`` to the ceilings, per box; the gap of a whole search closes as the boxes grow in number
(benchmarks/convergence.py measures how fast).
"""

from __future__ import annotations

import argparse
import sys
import warnings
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
    safe, violated = sampled_proofs(compiled, bounds, X)
    s, v = compiled.classify(bounds.lower, bounds.upper)
    return np.where(s | v, 0.0, 1.0 - (safe | violated).mean(axis=1))


def sampled_pre(layers, X, mask=None):
    """Per layer, the (min, max) over the points of each box of the values entering it; with ``mask``
    (n, s), over the masked points of each box (all of them in a box with none masked)."""
    n, s, d = X.shape
    acts = forward_layers(layers, X.reshape(n * s, d), keep=True)[:-1]
    if mask is not None:
        mask = np.where(mask.any(axis=1, keepdims=True), mask, True)[:, :, None]
    out = []
    for v in acts:
        v = v.reshape(n, s, -1)
        if mask is None:
            out.append((v.min(axis=1), v.max(axis=1)))
        else:
            out.append((np.where(mask, v, np.inf).min(axis=1), np.where(mask, v, -np.inf).max(axis=1)))
    return tuple(out)


def sampled_proofs(compiled, bounds, X):
    """Per box and point of ``X`` (n, s, d): (proved safe, proved violated) by the affine bounds."""
    cl, kl = compiled.excluding(bounds.affine_lower)
    cu, ku = bounds.affine_upper
    low = np.einsum("nrd,nsd->nsr", cl, X) + kl[:, None, :]
    high = np.einsum("nrd,nsd->nsr", cu, X) + ku[:, None, :]
    safe = np.ones(X.shape[:2], dtype=bool)
    violated = np.zeros(X.shape[:2], dtype=bool)
    for idx in compiled.groups:
        safe &= (low[:, :, idx] > 0).any(axis=2)
        violated |= (high[:, :, idx] <= 0).all(axis=2)
    return safe, violated


def lp_min(A, c, G, g, lower, upper):
    """Per row of ``A`` (r, d), the minimum of ``A x + c`` over ``{lower <= x <= upper, G x <= g}``;
    ``-inf`` (no tightening, with a warning) where the LP does not solve. The set holds a sampled point
    wherever this is called, so "infeasible" is a solver failure too: it must not narrow a range."""
    from scipy.optimize import linprog  # here: only --band needs scipy

    out = np.empty(A.shape[0])
    sides = list(zip(lower, upper))
    for i in range(A.shape[0]):
        res = linprog(A[i], A_ub=G, b_ub=g, bounds=sides, method="highs")
        out[i] = res.fun + c[i] if res.status == 0 else -np.inf
        if res.status != 0:
            warnings.warn(f"linprog: {res.message} (the range is left as it was)", stacklevel=2)
    return out


def band_unknown(compiled, crown, proofs, L, H, X, exact: bool):
    """Per box, the share left unknown once every ReLU layer's input ranges are taken over the band
    ``P = box ∩ {every row's lower affine bound <= 0}`` (by LP on crown's affine bounds of the layer's
    inputs, or with ``exact`` the ranges of the points of ``X`` in ``P``) and crown runs again with them.
    ``proofs``: what ``crown`` proves of the points, :func:`sampled_proofs` (a property of one
    alternative, so ``P``'s points are those not proved safe)."""
    layers = compiled.layers
    safe, violated = proofs
    in_band = ~safe
    cl, kl = compiled.excluding(crown.affine_lower)  # P: cl x + kl <= 0, row by row
    prior = [None] * len(layers)
    if exact:
        ranges = sampled_pre(layers, X, in_band)
        prior = [ranges[k] if type(layer) is ReLU else None for k, layer in enumerate(layers)]
    else:
        for k, layer in enumerate(layers):
            if type(layer) is not ReLU:
                continue
            bk = crown_bounds(layers[:k], L, H, keep=True, prior=tuple(prior[:k]))
            (al, cl_), (au, cu) = bk.affine_lower, bk.affine_upper
            lo, hi = bk.lower.copy(), bk.upper.copy()
            for i in np.flatnonzero(in_band.any(axis=1)):
                u = np.flatnonzero((lo[i] < 0) & (hi[i] > 0))
                if u.size:
                    G, g = cl[i], -kl[i]
                    lo[i, u] = np.maximum(lo[i, u], lp_min(al[i, u], cl_[i, u], G, g, L[i], H[i]))
                    hi[i, u] = np.minimum(hi[i, u], -lp_min(-au[i, u], -cu[i, u], G, g, L[i], H[i]))
            prior[k] = (lo, hi)
    again = crown_bounds(layers, L, H, keep=True, prior=tuple(prior))
    safe_p, violated_p = sampled_proofs(compiled, again, X)
    proved = safe | violated | (in_band & (safe_p | violated_p))
    s, v = compiled.classify(crown.lower, crown.upper)
    return np.where(s | v, 0.0, 1.0 - proved.mean(axis=1))


def measure(name, net, prop, boxes, sample, points, band=False, seed=0):
    rng = np.random.default_rng(seed)
    drawn = undecided(name, net, prop, boxes, sample, nnverify.VerifyOptions().split, rng)
    if drawn is None:
        return
    L, H, left, bounded = drawn
    compiled = CompiledProperty.of(net, prop)
    X = L[:, None, :] + rng.random((L.shape[0], points, L.shape[1])) * (H - L)[:, None, :]
    layers = compiled.layers
    crown = crown_bounds(layers, L, H, keep=True)
    exact = crown_bounds(layers, L, H, keep=True, prior=sampled_pre(layers, X))  # the box's ceiling
    rows = {
        "crown": unknown(compiled, crown, L, H),
        "affine, exactly": sampled_unknown(compiled, crown, X),
        "alpha": unknown(compiled, get_method("alpha")(layers, L, H, keep=True), L, H),
        "exact pre-activations": unknown(compiled, exact, L, H),
    }
    if band and len(compiled.groups) == 1:
        proofs = sampled_proofs(compiled, crown, X)
        rows["band, by LP"] = band_unknown(compiled, crown, proofs, L, H, X, exact=False)
        rows["band, exact ranges"] = band_unknown(compiled, crown, proofs, L, H, X, exact=True)
        # the box's ceiling with its proved sets sampled too, to compare with the band's like for like
        rows["exact pre, sampled"] = sampled_unknown(compiled, exact, X)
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
    ap.add_argument("--band", action="store_true", help="also the band rows (an LP per unstable unit: minutes)")
    a = ap.parse_args(argv)
    for name, net, prop in violation_rate.by_name(a.cases):
        measure(name, net, prop, a.boxes, a.sample, a.points, a.band)


if __name__ == "__main__":
    main()
