"""A fast deterministic sample of the soundness fuzz campaign (benchmarks/soundness.py).

A few hundred seeded cases of every category (random MLPs in several weight regimes, fused affine
runs, property margins, exact one-input shares, planted violations, multi-box rates, deceptive float
passes, the MILP check, ONNX graphs against onnxruntime), each judged against exact rational
arithmetic: no bound may exclude an exact output, no verdict, counterexample or violation-rate
bracket may be wrong, and nothing may raise anything but an ``NNVerifyError``. A failure names the
case; ``python benchmarks/soundness.py --case ID`` re-runs it alone with every finding.
"""

import importlib.util
import sys
import tempfile
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _campaign():
    spec = importlib.util.spec_from_file_location("nnverify_soundness_campaign", ROOT / "benchmarks" / "soundness.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


CASES = 300
SEED = 20240611
# Cases that found bugs when the campaign was written (kept as regressions): partial products beyond
# DBL_MAX that cancel (bounds on the wrong side, false counterexamples), and a union of boxes with a
# piece whose share of the domain is below the smallest normal float (an InvariantError, or a rate
# of [1, 1] for a share of ~0).
PINNED = ["overflow-0-844", "overflow-0-2364", "overflow-0-4864", "overflow-0-9344", "overflow-7-2432",
          "margin-20240611-267", "planted-0-756", "planted-0-2473", "planted-0-3190", "planted-2-110"]


@pytest.fixture(scope="module")
def results():
    pytest.importorskip("onnxruntime")
    pytest.importorskip("mpmath")
    campaign = _campaign()
    opts = campaign.options(quick=True, test=True)
    with tempfile.TemporaryDirectory(prefix="nnverify-fuzz-") as tmp:
        opts["tmpdir"] = tmp
        t0 = time.perf_counter()
        out = campaign.campaign(campaign.case_ids(CASES, SEED) + PINNED, opts, jobs=1, progress=False)
        out_seconds = time.perf_counter() - t0
    return campaign, out, out_seconds


def _lines(results, kinds):
    lines = []
    for r in results:
        for kind, msg in r["findings"]:
            if kind in kinds:
                lines.append(f"{r['id']}: {kind}: {msg[:400]}")
                break
    return lines


def test_every_category_ran(results):
    campaign, out, _ = results
    assert {r["category"] for r in out} == set(campaign.CATEGORIES)
    assert len(out) == CASES + len(PINNED)


def test_no_unsound_answer(results):
    _, out, _ = results
    bad = _lines(out, ("unsound",))
    assert not bad, f"{len(bad)} unsound case(s):\n" + "\n".join(bad)


def test_no_crash(results):
    _, out, _ = results
    bad = _lines(out, ("crash",))
    assert not bad, f"{len(bad)} crashing case(s):\n" + "\n".join(bad)


def test_the_judge_itself_ran_cleanly(results):
    _, out, _ = results
    bad = _lines(out, ("harness",))
    assert not bad, "the campaign's own judge failed:\n" + "\n".join(bad)
