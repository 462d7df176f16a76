"""A guard for the restructuring of issue 10: bounds, heuristics and search results bitwise what they
were before it. ``tests/data/golden.npz`` was written by this file (``python tests/test_golden.py``)
on the code before the change; the test recomputes everything and compares bit for bit. Delete both
once the restructuring has settled."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import nnverify
from nnverify import Box, Property, VerifyOptions
from nnverify.model.network import Dense, LeakyReLU, Network, ReLU, Sigmoid, Tanh, forward_layers

GOLDEN = Path(__file__).parent / "data" / "golden.npz"
ACTS = (ReLU, ReLU, LeakyReLU, Tanh, Sigmoid)


def _bounds_module():
    import importlib

    return importlib.import_module("nnverify.bounds")


def _split_module():
    import importlib

    return importlib.import_module("nnverify.search.split")


def _cases():
    rng = np.random.default_rng(2026)
    for case in range(24):
        d = int(rng.integers(1, 6))
        widths = [d] + [int(rng.integers(2, 9)) for _ in range(int(rng.integers(1, 4)))] + [int(rng.integers(1, 4))]
        layers = []
        for k in range(len(widths) - 1):
            layers.append(Dense(rng.normal(size=(widths[k + 1], widths[k])), rng.normal(size=widths[k + 1])))
            if k < len(widths) - 2:
                kind = ACTS[int(rng.integers(0, len(ACTS)))] if case % 3 else ReLU
                layers.append(kind(0.1) if kind is LeakyReLU else kind())
        net = Network(tuple(layers))
        c = rng.normal(size=(8, d))
        r = rng.uniform(0.0, 1.0, size=(8, d)) * (rng.random((8, d)) > 0.1)
        A = rng.normal(size=(2, net.n_outputs))
        b = rng.normal(size=2)
        yield case, net, c - r, c + r, A, b


def _compute():
    bounds_mod = _bounds_module()
    split_mod = _split_module()
    out = {}
    for case, net, lo, hi, A, b in _cases():
        key = f"c{case}"
        layers = bounds_mod.margin_layers(net, A, b)
        out[key + "_fwd"] = forward_layers(net.layers, lo)[-1]
        for name, fn in sorted(bounds_mod.METHODS.items()):
            k = f"{key}_{name}"
            out[k + "_lo"], out[k + "_hi"] = fn(layers, lo, hi)
            got = fn(layers, lo, hi, keep=True)
            for i, (pl, ph) in enumerate(got.pre):
                out[f"{k}_pre{i}_lo"], out[f"{k}_pre{i}_hi"] = pl, ph
            if got.coef is not None:
                out[k + "_coef"] = got.coef
            out[k + "_dlo"] = fn(layers, lo, hi, upper_needed=False).lower
            prior = [None] * len(layers)
            for i, layer in enumerate(layers):
                if not isinstance(layer, Dense):
                    pl, ph = got.pre[i]
                    prior[i] = (pl + 0.25 * (ph - pl), ph - 0.25 * (ph - pl))
            out[k + "_plo"], out[k + "_phi"] = fn(layers, lo, hi, prior=prior)
            rows = np.zeros(lo.shape[0], dtype=np.int64)
            scale = np.ones(lo.shape[1])
            for split, heuristic in sorted(split_mod.SPLITS.items()):
                out[f"{k}_split_{split}"] = heuristic(layers, lo, hi, scale, rows, got)
    return out


def _search():
    """A few violation rates with a box budget (no clock): the search's bookkeeping, bitwise."""
    from nnverify.spec import Greater

    out = {}
    for case, net, lo, hi, _A, _b in _cases():
        if case >= 10 or net.n_outputs < 2:
            continue
        box = Box(lo.min(axis=0) - 0.5, hi.max(axis=0) + 0.5)
        prop = Property.of(f"p{case}", box, Greater(0, 1), net.n_outputs)
        for method in ("interval", "crown"):
            # partial=False: the whole-box bookkeeping the golden file recorded (partial volumes change the
            # brackets on purpose)
            opts = VerifyOptions(method=method, timeout=None, max_boxes=300, precision=0.0, jobs=1, samples=256,
                                 partial=False)
            res = nnverify.verify(net, prop, opts)
            r = res.violation_rate
            out[f"s{case}_{method}"] = np.array([r.lower, r.upper, r.estimate, *r.ci95, res.boxes])
            out[f"s{case}_{method}_vol"] = np.array([res.volumes[k] for k in ("safe", "unknown", "unknown_boxes",
                                                                              "violated")])
    return out


def test_bounds_bitwise_as_before():
    if not GOLDEN.exists():
        pytest.skip("no golden file")
    want = np.load(GOLDEN)
    got = {**_compute(), **_search()}
    assert sorted(got) == sorted(want.files)
    bad = [k for k in want.files if not np.array_equal(np.asarray(got[k]), want[k], equal_nan=True)
           or np.asarray(got[k]).dtype != want[k].dtype]
    assert not bad, f"{len(bad)} arrays differ, e.g. {bad[:5]}"


if __name__ == "__main__":
    np.savez_compressed(GOLDEN, **_compute(), **_search())
    print("wrote", GOLDEN)
