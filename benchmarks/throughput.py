"""Boxes per second of each bound method, beside the bare matrix products it cannot avoid.

    OPENBLAS_NUM_THREADS=1 python benchmarks/throughput.py
    python benchmarks/throughput.py --batch 4096 --repeat 5

For each network (ACAS Xu 1_1 when ../shared is there, and a random 8 -> 128 -> 128 -> 9 ReLU policy)
and each method, a batch of random boxes is bounded ``--repeat`` times; the best time is kept. In the
same run the script times the products the method's maths needs on that batch, with nothing else:

* interval: per affine layer ``c @ W.T`` and ``r @ |W|.T`` on (batch, in) matrices;
* linear: per affine layer two products of the (batch * (inputs + 1), in) coefficient matrices with
  ``W.T`` (the symbolic form carries one coefficient row per input plus the constant).

``limit`` is boxes per second if only those products ran; ``share`` = method rate / limit says how
close the method is to the machine's limit for its algorithm (1.0 = all time in the products).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import nnverify  # noqa: E402
from nnverify.bounds import METHODS  # noqa: E402
from nnverify.model.network import Dense, Network, ReLU  # noqa: E402

ACAS = ROOT.parent / "shared" / "benchmarks" / "acasxu" / "onnx" / "ACASXU_run2a_1_1_batch_2000.onnx"


def policy_net(seed=0):
    rng = np.random.default_rng(seed)
    sizes = (8, 128, 128, 9)
    layers = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(Dense(rng.normal(size=(b, a)) / np.sqrt(a), rng.normal(size=b) * 0.1))
        if i < len(sizes) - 2:
            layers.append(ReLU())
    return Network(tuple(layers))


def best_time(fn, repeat):
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def bare_products(net, n, method, rng):
    """A closure doing only the products ``method`` needs on a batch of ``n`` boxes."""
    dense = [layer for layer in net.layers if isinstance(layer, Dense)]
    rows = n if method == "interval" else n * (net.n_inputs + 1)
    mats = [(rng.normal(size=(rows, d.in_size)), np.ascontiguousarray(d.W.T), np.ascontiguousarray(d.abs_W.T))
            for d in dense]

    def run():
        for x, wt, awt in mats:
            x @ wt
            x @ (awt if method == "interval" else wt)
    return run


def measure(name, net, batch, repeat, rng):
    c = rng.uniform(-0.5, 0.5, size=(batch, net.n_inputs))
    r = rng.uniform(0, 0.01, size=(batch, net.n_inputs))
    lo, hi = c - r, c + r
    for method in sorted(METHODS):
        t = best_time(lambda m=method: nnverify.compute_bounds(net, lo, hi, method=m), repeat)
        bare = best_time(bare_products(net, batch, method, rng), repeat)
        rate, limit = batch / t, batch / bare
        print(f"{name:<14} {method:<9} {rate:>12,.0f} {limit:>12,.0f} {rate / limit:>7.2f} "
              f"{1e6 * t / batch:>9.2f} {1e6 * bare / batch:>9.2f}", flush=True)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--batch", type=int, default=4096)
    p.add_argument("--repeat", type=int, default=5)
    a = p.parse_args(argv)
    rng = np.random.default_rng(0)
    print(f"batch {a.batch}, best of {a.repeat}")
    print(f"{'network':<14} {'method':<9} {'boxes/s':>12} {'limit':>12} {'share':>7} {'us/box':>9} {'bare us':>9}")
    if ACAS.exists():
        measure("acasxu 1_1", nnverify.load_model(ACAS), a.batch, a.repeat, rng)
    else:
        print(f"(no ACAS Xu network at {ACAS}: skipped)")
    measure("8-128-128-9", policy_net(), a.batch, a.repeat, rng)


if __name__ == "__main__":
    main()
