"""How fast a violation-rate bracket closes: its gap against the boxes bounded, the order of that
convergence, and what reaching issue 12's mark would take at that order.

    python benchmarks/convergence.py                               # Unsafe-PPO T6L, Safe-PPO T5R, ACAS Xu 2_7 p2
    python benchmarks/convergence.py --cases "unsafe_ppo T6L" --seconds 120

For each case (a name of benchmarks/violation_rate.py's cases, study included) one rate search runs
for ``--seconds`` (``--jobs`` processes) and records, after every batch, the boxes bounded and the
share of the domain not yet proved either way (what the progress bar shows; the gap between the
lower and upper rates, up to the rates' rounding). It prints that share at a few times, the order
``p`` of a fit ``share ~ C boxes^-p`` over the last half of the run's boxes (on a log scale: the
points at 1/2 .. 1 of the final count; the fit of ``Result.gap_order``), and, at that order and the run's last rate of boxes per
second, the boxes and the time the case's mark (violation_rate.TARGETS) would need. The
extrapolation assumes the order stays as measured; it is a measure of the distance to the mark,
not a promise.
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
from nnverify.search.ledger import gap_order  # noqa: E402


def mark(name):
    """The gap issue 12 asks of this case, or None."""
    for prefix, _, _, gap in violation_rate.TARGETS:
        if name.startswith(prefix):
            return gap
    return None


def measure(name, net, prop, seconds, jobs):
    trace = []
    opts = nnverify.VerifyOptions(timeout=seconds, precision=0.0, jobs=jobs)
    r = nnverify.verify(net, prop, opts, progress=lambda done, boxes, t: trace.append((t, boxes, 1.0 - done)))
    t, boxes, share = (np.array(c) for c in zip(*trace))
    at = [s for s in (5, 10, 20, 40, 60, 120, 300, 600) if s <= seconds]
    cols = "  ".join(f"{s:>3d}s {share[min(np.searchsorted(t, s), t.size - 1)]:.5f}" for s in at)
    gap = r.violation_rate.gap
    print(f"{name}: {cols}  | final gap {gap:.5f} after {r.boxes} boxes")
    p = gap_order(list(zip(boxes, share)))  # the fit the Result's gap_order makes of the gap
    want = mark(name)
    if p is None:
        print("  order: not measurable (too few batches, or the share did not fall)")
        return
    half = boxes >= boxes[-1] / 2
    rate = (boxes[-1] - boxes[half][0]) / max(t[-1] - t[half][0], 1e-9)
    line = f"  order p = {p:.2f} (share ~ boxes^-p over the last half), {rate:,.0f} boxes/s"
    if want is not None and gap > want:
        need = boxes[-1] * (gap / want) ** (1.0 / p)
        line += (f"; the mark {want} would need ~{need:.2g} boxes, ~{need / rate / 3600:.2g} h at this rate "
                 f"({need / boxes[-1]:.2g}x this run)")
    elif want is not None:
        line += f"; the mark {want} is met"
    print(line)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", default="unsafe_ppo T6L,safe_ppo T5R,acas 2_7 p2", help="comma-separated case names")
    ap.add_argument("--seconds", type=float, default=60.0, help="time budget of each search")
    ap.add_argument("--jobs", type=int, default=None, help="processes (default: the cores)")
    a = ap.parse_args(argv)
    for name, net, prop in violation_rate.by_name(a.cases):
        measure(name, net, prop, a.seconds, a.jobs)


if __name__ == "__main__":
    main()
