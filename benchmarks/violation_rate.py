"""How fast the violation-rate bracket closes: gap (upper - lower) against time, with and without the
partial volumes of undecided boxes and the folding of a tanh output layer (issue 12), each bracket
checked against a Monte Carlo share.

    python benchmarks/violation_rate.py                 # every case, 5 and 10 s budgets
    python benchmarks/violation_rate.py --times 5,10,20 --only tanh
    python benchmarks/violation_rate.py --jobs 1
    python benchmarks/violation_rate.py --new-only --method alpha   # optimised ReLU slopes
    python benchmarks/violation_rate.py --study --new-only --times 10   # issue 12's retraction mark
    python benchmarks/violation_rate.py --new-only --times 20,60        # its other marks

At the end it prints, for each of issue 12's marks that the run measured at the mark's budget (the
retraction properties: each gap <= 0.001 at 10 s; networks of the paper's released shape: a mean gap
<= 0.02 at 20 s; ACAS Xu property 2: each <= 0.001 at 60 s), whether it is met.

Cases:

* ``safe_ppo T1L`` / ``unsafe_ppo T1L``: the retraction study's committed policies (8 -> 64 -> 64 -> 9 ReLU)
  and their property T1L (examples/retraction/results/);
* ``tanh 50%`` / ``tanh 0.5%``: a random network of the paper's released shape (8 -> 128 -> 128 -> 3, ReLU
  hidden layers, tanh outputs; one input fixed), threshold properties ``y_0 <= t`` over the other seven,
  ``t`` chosen so that they fail on about 50 % and 0.5 % of the box;
* ``released safe T1L`` ...: trained policies of that shape (the retraction study's Safe-PPO and
  Unsafe-PPO with ``--head tanh --hidden 128 128``, examples/retraction/results/tanh/) and their
  threshold properties (``y_x >= -0.3`` ...) that are neither 0 nor 100 %;
* ``acas 2_7 p2`` / ``acas 4_5 p2``: ACAS Xu property 2 (needs ../shared/benchmarks/acasxu/).

For each case and budget it prints the bracket of the old bookkeeping (whole boxes, the output tanh
relaxed) and of the new one (partial volumes, the tanh folded into the property) side by side
(measured in the same run, one after the other), the gap ratio, and whether each bracket
contains the Monte Carlo share (10^6 uniform samples; within 4 standard errors).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import nnverify  # noqa: E402
from nnverify.model.network import Dense, Network, ReLU, Tanh  # noqa: E402
from nnverify.spec import Box, InRange, Property  # noqa: E402
from nnverify.spec.vnnlib import read_vnnlib  # noqa: E402

RETRACTION = ROOT / "examples" / "retraction" / "results"
#: issue 12's marks: (case name prefix, seconds, the gap each run must reach, or the mean over the group)
TARGETS = (("safe_ppo", 10, "each", 0.001), ("unsafe_ppo", 10, "each", 0.001), ("released", 20, "mean", 0.02),
           ("tanh", 20, "mean", 0.02), ("acas", 60, "each", 0.001))
ACASXU = ROOT.parent / "shared" / "benchmarks" / "acasxu"


def paper_shaped(seed=0) -> Network:
    """8 -> 128 -> 128 -> 3, ReLU hidden layers and tanh outputs, random weights of variance 1 / fan-in."""
    rng = np.random.default_rng(seed)
    sizes = [8, 128, 128, 3]
    layers = []
    for k, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(Dense(rng.normal(size=(b, a)) * np.sqrt(1.0 / a), rng.normal(size=b) * 0.1))
        layers.append(ReLU() if k < len(sizes) - 2 else Tanh())
    return Network(tuple(layers))


def _policy_cases(folder, picks, label=lambda policy, name: f"{policy} {name}"):
    """``(case, net, property)`` for each ``(policy, property names or None for all)`` of ``picks``
    whose policy is in ``folder/policies`` (a retraction results folder, with its properties.yaml)."""
    out = []
    for policy, names in picks:
        path = folder / "policies" / f"{policy}.onnx"
        if path.exists():
            net = nnverify.load_model(path)
            props = {p.name: p for p in nnverify.load_properties(folder / "properties.yaml", net)}
            out += [(label(policy, name), net, props[name]) for name in (names or props)]
    return out


def cases(study=False):
    out = _policy_cases(RETRACTION, [(policy, None if study else ["T1L"]) for policy in ("safe_ppo", "unsafe_ppo")])
    if study:
        return out
    out += _policy_cases(RETRACTION / "tanh", (("safe_ppo", ("T1L", "T2L")), ("unsafe_ppo", ("T1L", "T2L", "T4L"))),
                         lambda policy, name: f"released {policy.split('_')[0]} {name}")
    net = paper_shaped()
    lo, hi = -np.ones(8), np.ones(8)
    lo[0] = hi[0] = 1.0  # one input fixed, as the paper's phase flag
    box = Box(lo, hi)
    # thresholds at the quantiles of y_0 that make the violating share (y_0 > t) 50 % and 0.5 %
    x = lo + np.random.default_rng(2).random((100_000, 8)) * (hi - lo)
    y0 = net(x)[:, 0]
    for name, q in (("tanh 50%", 0.5), ("tanh 0.5%", 0.995)):
        t = float(np.quantile(y0, q))
        out.append((name, net, Property.of(name, box, InRange(0, hi=t), 3)))
    for tag in ("2_7", "4_5"):
        onnx = ACASXU / "onnx" / f"ACASXU_run2a_{tag}_batch_2000.onnx"
        if onnx.exists():
            anet = nnverify.load_model(onnx)
            prop = read_vnnlib(ACASXU / "vnnlib" / "prop_2.vnnlib", anet.n_inputs, anet.n_outputs)[0]
            out.append((f"acas {tag} p2", anet, prop))
    return out


def by_name(names: str):
    """``[(name, net, property)]`` for comma-separated case names (the study's included); exits with the
    names there are when one is not a case."""
    known = {c: (net, prop) for c, net, prop in cases()}
    known.update({c: (net, prop) for c, net, prop in cases(study=True)})
    out = []
    for name in names.split(","):
        if name not in known:
            sys.exit(f"no case {name!r}; cases: {', '.join(sorted(known))}")
        out.append((name, *known[name]))
    return out


def monte_carlo(net, prop, n=1_000_000, seed=1):
    """The share of the domain where the property fails, from n uniform samples (one box domains)."""
    rng = np.random.default_rng(seed)
    box = prop.domain[0]
    hits = 0
    for s in range(0, n, 100_000):
        x = box.lower + rng.random((min(100_000, n - s), box.dim)) * (box.upper - box.lower)
        hits += int(prop.violates(net(x)).sum())
    p = hits / n
    return p, np.sqrt(max(p * (1 - p), 1.0 / n) / n)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--times", default="5,10", help="comma-separated time budgets in seconds")
    ap.add_argument("--only", default="", help="run the cases whose name contains this")
    ap.add_argument("--jobs", type=int, default=None)
    ap.add_argument("--study", action="store_true", help="every property of the retraction study's two policies")
    ap.add_argument("--new-only", action="store_true", help="only the new bookkeeping (no baseline column)")
    ap.add_argument("--method", default="crown", help="bound method of both columns (crown, alpha, ...)")
    a = ap.parse_args(argv)
    times = [float(t) for t in a.times.split(",")]
    print(f"{'case':<16} {'MC share':>18} {'s':>4}  {'whole boxes [lower, upper] gap':<40} "
          f"{'partial [lower, upper] gap':<40} ratio  order")
    ratios = []
    gaps = []
    runs = []  # (case, seconds, gap) of the new bookkeeping
    for name, net, prop in cases(a.study):
        if a.only not in name:
            continue
        p, se = monte_carlo(net, prop)
        for t in times:
            row = []
            for new in (False, True):  # the old bookkeeping (whole boxes, output relaxed), then the new
                if a.new_only and not new:
                    row.append((None, True))
                    continue
                opts = nnverify.VerifyOptions(timeout=t, precision=0.0, jobs=a.jobs, partial=new, fold=new,
                                              method=a.method)
                res = nnverify.verify(net, prop, opts)
                r = res.violation_rate
                ok = r.lower - 4 * se <= p <= r.upper + 4 * se
                row.append((r, ok))
            (w, wok), (q, qok) = row
            gaps.append(q.gap)
            runs.append((name, t, q.gap, res.gap_order))
            old = f"{'-':<40}"
            if w is not None:
                ratio = w.gap / q.gap if q.gap > 0 else float("inf")
                ratios.append(ratio)
                old = f"[{w.lower:.5f}, {w.upper:.5f}] {w.gap:.5f} {'ok' if wok else 'MISS':<4}    "
            print(f"{name:<16} {p:>10.5f} ±{4 * se:.5f} {t:>4.0f}  {old} "
                  f"[{q.lower:.5f}, {q.upper:.5f}] {q.gap:.5f} {'ok' if qok else 'MISS':<4}     "
                  f"{f'{ratio:.1f}x' if w is not None else '':<6} "
                  f"{'' if res.gap_order is None else f'p={res.gap_order:.2f}'}", flush=True)
    if gaps:
        print(f"new bookkeeping: max gap {max(gaps):.5f}, mean {np.mean(gaps):.5f} over {len(gaps)} runs")
    if ratios:
        print(f"gap ratio whole / partial: median {np.median(ratios):.1f}x over {len(ratios)} runs")
    for line in target_lines(runs):
        print(line)


def target_lines(runs):
    """One line per issue-12 mark that this run measured (at its budget): met or not, and by how much;
    for a mark not met, the boxes it would take at the order the searches' gaps fell (``gap_order``,
    of the worst run for a mark on each run, the median for a mark on the mean): an extrapolation."""
    out = []
    for prefix, seconds, how, mark in TARGETS:
        mine = [(g, order) for name, t, g, order in runs if name.startswith(prefix) and t == seconds]
        if not mine:
            continue
        if how == "mean":
            value = float(np.mean([g for g, _ in mine]))
            orders = [o for _, o in mine if o is not None]
            order = float(np.median(orders)) if orders else None
        else:
            value, order = max(mine, key=lambda m: m[0])
        what = "mean gap" if how == "mean" else "largest gap"
        line = (f"target {prefix} {what} <= {mark:g} at {seconds:g} s: {value:.5f} over {len(mine)} runs, "
                f"{'met' if value <= mark else 'NOT met'}")
        if value > mark and order is not None:
            line += f" (at the order its gap fell, p={order:.2f}: ~{(value / mark) ** (1 / order):.2g}x the boxes)"
        out.append(line)
    return out


if __name__ == "__main__":
    main()
