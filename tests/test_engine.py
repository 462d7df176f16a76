"""The bisection engine: verdicts, violation-rate bounds, budgets, Ctrl-C, and benchmark instances."""

import csv

import numpy as np
import pytest
from helpers import ACASXU, DATA, random_net, uniform

from nnverify import Box, Property, Status, StopReason, load_model, load_properties, verify
from nnverify.model.network import Dense, Network
from nnverify.spec import Greater, InRange, NotArgmax
from nnverify.spec.vnnlib import read_vnnlib

METHODS = ["interval", "linear"]
EXPECTED = {"sat": Status.VIOLATED, "unsat": Status.VERIFIED}  # the benchmarks' ground truth


def identity2():
    return Network((Dense(np.eye(2), np.zeros(2)),))


@pytest.mark.parametrize("method", METHODS)
def test_diagonal_rate_is_bracketed(method):
    # y = x on [0, 1]^2; y0 > y1 fails exactly on the half x0 <= x1
    prop = Property.of("diag", Box([0, 0], [1, 1]), Greater(0, 1), 2)
    r = verify(identity2(), prop, method=method, precision=0.01, timeout=30)
    rate = r.violation_rate
    assert rate.lower <= 0.5 <= rate.upper and rate.gap <= 0.01
    assert r.status is Status.VIOLATED and r.stop_reason is StopReason.PRECISION
    assert rate.ci95[0] <= rate.estimate <= rate.ci95[1]
    assert abs(rate.estimate - 0.5) < 0.01
    x = r.counterexample.input
    assert x[0] <= x[1] and np.all(x >= 0) and np.all(x <= 1)


def test_verified_property_has_zero_rate():
    prop = Property.of("above", Box([1, 0], [2, 0.5]), Greater(0, 1), 2)
    r = verify(identity2(), prop)
    assert r.status is Status.VERIFIED and r.violation_rate.lower == r.violation_rate.upper == 0.0
    assert r.counterexample is None and r.stop_reason is StopReason.DECIDED


def test_whole_domain_violated():
    prop = Property.of("below", Box([0, 1], [0.5, 2]), Greater(0, 1), 2)
    r = verify(identity2(), prop)
    assert r.status is Status.VIOLATED and r.violation_rate.lower == r.violation_rate.upper == 1.0


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("seed", range(6))
def test_boxes_are_sound_and_volumes_add_up(seed, method):
    rng = np.random.default_rng(seed)
    net = random_net(rng, [2, 12, 12, 3])
    lo = rng.normal(size=2)
    prop = Property.of("p", Box(lo, lo + 1.5), NotArgmax(int(rng.integers(3))), 3)
    r = verify(net, prop, method=method, keep_boxes=True, max_boxes=6000, precision=0.0, timeout=None)
    v = r.volumes
    assert v["safe"] + v["violated"] + v["unknown"] == pytest.approx(1.0, rel=1e-9)  # shares of the domain
    assert r.violation_rate.lower == pytest.approx(v["violated"], rel=1e-9, abs=1e-15)
    for kind, expect in (("safe", False), ("violated", True)):
        blo, bhi = r.regions[kind]
        for i in range(0, blo.shape[0], max(1, blo.shape[0] // 40)):
            pts = uniform(rng, blo[i], bhi[i], 250)
            assert np.all(prop.violates(net(pts)) == expect), kind
    if r.counterexample is not None:
        assert prop.violates(net(r.counterexample.input))[0]
        assert np.allclose(net(r.counterexample.input), r.counterexample.output)
    # a brute-force estimate of the rate lies within the sound bounds
    pts = uniform(rng, prop.domain[0].lower, prop.domain[0].upper, 100_000)
    frac = prop.violates(net(pts)).mean()
    assert r.violation_rate.lower - 0.01 <= frac <= r.violation_rate.upper + 0.01


def test_budget_leaves_a_gap_and_never_claims_safe():
    net = load_model(DATA / "test_unsat.onnx")
    (prop,) = load_properties(DATA / "test_prop.vnnlib", net)
    r = verify(net, prop, max_boxes=1, method="interval")
    assert r.status is Status.UNKNOWN and r.stop_reason is StopReason.MAX_BOXES
    assert r.violation_rate.lower == 0.0 and r.violation_rate.upper > 0.5
    r = verify(net, prop, max_depth=2, method="interval", timeout=None)
    assert r.status is Status.UNKNOWN and r.stop_reason is StopReason.MAX_DEPTH and r.violation_rate.upper > 0


def test_ctrl_c_returns_the_sound_partial_result():
    net = load_model(DATA / "test_unsat.onnx")
    (prop,) = load_properties(DATA / "test_prop.vnnlib", net)
    calls = []

    def progress(done, boxes, seconds):
        calls.append(boxes)
        if len(calls) == 3:
            raise KeyboardInterrupt

    r = verify(net, prop, method="interval", batch_size=64, progress=progress)
    assert r.stop_reason is StopReason.INTERRUPTED and r.status is Status.UNKNOWN
    v = r.volumes
    assert v["safe"] + v["violated"] + v["unknown"] >= 1 - 1e-9
    assert r.violation_rate.upper > 0


def test_zero_width_input_and_two_boxes_weigh_by_volume():
    # y0 = x1 (x0 is a fixed flag); y0 >= 0.5 is violated below 0.5
    net = Network((Dense([[0.0, 1.0]], [0.0]),))
    prop = Property.of("two", (Box([1, 0], [1, 1]), Box([1, 2], [1, 5])), InRange(0, lo=0.5), 1)
    r = verify(net, prop, precision=0.0, timeout=10)
    # violated share: 0.5 of the first box (length 1) out of a domain of length 1 + 3
    assert r.violation_rate.lower == pytest.approx(0.125, abs=1e-9)
    assert r.violation_rate.upper == pytest.approx(0.125, abs=1e-9)
    assert r.volumes["violated"] == pytest.approx(0.125)


def test_counterexample_needs_a_sound_confirmation():
    """Plain float64 says y = 1e16 + 1 - 1e16 = 0 violates y >= 0.5; the real value is 1.

    The float forward pass alone would report a false counterexample; a sound point bound does not
    confirm it. The bounds cannot prove the point safe either; the exact (rational) evaluation of the
    single point does.
    """
    net = Network((Dense([[1.0, 1.0, -1.0]], [0.0]),))
    x = [1e16, 1.0, 1e16]
    prop = Property.of("cancel", Box(x, x), InRange(0, lo=0.5), 1)
    assert prop.violates(net(np.array(x)))[0]  # what float64 believes
    r = verify(net, prop)
    assert r.counterexample is None and r.status is Status.VERIFIED


def test_tie_on_a_point_is_never_called_verified():
    prop = Property.of("tie", Box([0.5, 0.5], [0.5, 0.5]), Greater(0, 1), 2)
    r = verify(identity2(), prop)
    assert r.status is not Status.VERIFIED and r.violation_rate.upper == 1.0


def ground_truth(folder):
    return list(csv.DictReader((folder / "ground_truth.csv").open()))


@pytest.mark.parametrize("row", ground_truth(DATA), ids=lambda r: r["network"])
def test_vnncomp_test_benchmark_verdicts(row):
    net = load_model(DATA / row["onnx"])
    (prop,) = load_properties(DATA / row["vnnlib"], net)
    r = verify(net, prop, decide=True, timeout=60)
    assert r.status is EXPECTED[row["expected"]]


ACAS_QUICK = [  # decided in a few seconds each by crown bounds and smear splitting (about 20 s in all)
    ("1_2", "prop_1"), ("1_9", "prop_1"), ("1_6", "prop_3"), ("1_4", "prop_3"), ("1_7", "prop_3"),
    ("1_8", "prop_4"), ("1_5", "prop_4"), ("1_2", "prop_2"), ("1_4", "prop_2"), ("2_9", "prop_8"),
    ("3_3", "prop_4"), ("5_1", "prop_2"),
    ("1_9", "prop_7"),  # violated on about 1e-6 of the box: the falsifier's face starts find it
    ("1_1", "prop_6"),  # two input boxes; 16 s for nnenum
]


@pytest.mark.skipif(not ACASXU.exists(), reason="../shared/benchmarks/acasxu is not present")
@pytest.mark.parametrize("net_id,prop_id", ACAS_QUICK)
def test_acasxu_instances_give_expected_verdicts(net_id, prop_id):
    truth = {(r["network"], r["property"]): r["expected"] for r in ground_truth(ACASXU)}
    name = f"ACASXU_run2a_{net_id}_batch_2000"
    net = load_model(ACASXU / "onnx" / f"{name}.onnx")
    (prop,) = read_vnnlib(ACASXU / "vnnlib" / f"{prop_id}.vnnlib", 5, 5)
    r = verify(net, prop, decide=True, timeout=30)
    assert r.status is EXPECTED[truth[(name, prop_id)]]


@pytest.mark.skipif(not ACASXU.exists(), reason="../shared/benchmarks/acasxu is not present")
def test_acasxu_interval_never_gives_a_wrong_verdict():
    truth = {(r["network"], r["property"]): r["expected"] for r in ground_truth(ACASXU)}
    for net_id, prop_id in [("1_1", "prop_3"), ("1_7", "prop_3"), ("2_1", "prop_2")]:
        name = f"ACASXU_run2a_{net_id}_batch_2000"
        net = load_model(ACASXU / "onnx" / f"{name}.onnx")
        (prop,) = read_vnnlib(ACASXU / "vnnlib" / f"{prop_id}.vnnlib", 5, 5)
        r = verify(net, prop, method="interval", decide=True, timeout=3)
        if r.status is not Status.UNKNOWN:
            assert r.status is EXPECTED[truth[(name, prop_id)]]


@pytest.mark.skipif(not ACASXU.exists(), reason="../shared/benchmarks/acasxu is not present")
def test_acasxu_rate_brackets_monte_carlo():
    rows = {(r["network"], r["property"]): r for r in csv.DictReader((ACASXU / "mc_violation_fraction.csv").open())}
    name = "ACASXU_run2a_2_7_batch_2000"
    frac, half = float(rows[(name, "prop_2")]["frac_est"]), float(rows[(name, "prop_2")]["ci95_halfwidth"])
    net = load_model(ACASXU / "onnx" / f"{name}.onnx")
    (prop,) = read_vnnlib(ACASXU / "vnnlib" / "prop_2.vnnlib", 5, 5)
    r = verify(net, prop, timeout=8)
    assert r.status is Status.VIOLATED
    assert r.violation_rate.lower <= frac + half and r.violation_rate.upper >= frac - half
    assert r.violation_rate.ci95[0] - 0.01 <= frac <= r.violation_rate.ci95[1] + 0.01


def test_example_policy_rate_converges_and_brackets_sampling():
    root = DATA.parents[1] / "examples" / "tiny"
    net = load_model(root / "policy.onnx")
    props = {p.name: p for p in load_properties(root / "props.yaml", net)}
    prop = props["right_wall_never_right"]
    r = verify(net, prop, precision=1e-3, timeout=60)
    rate = r.violation_rate
    assert r.stop_reason is StopReason.PRECISION and rate.gap <= 1e-3 and rate.lower > 0.1
    box = prop.domain[0]
    frac = prop.violates(net(uniform(np.random.default_rng(7), box.lower, box.upper, 200_000))).mean()
    assert rate.lower - 0.003 <= frac <= rate.upper + 0.003  # 0.003 is about 4 standard errors
    assert r.status is Status.VIOLATED
    assert verify(net, props["left_of_target_never_left"]).status is Status.VERIFIED


def _search(net, prop, **options):
    from nnverify.search.engine import VerifyOptions, _Search

    search = _Search(net, prop, VerifyOptions(**options).validated(), None)
    return search, search.run()


def test_a_full_frontier_does_not_stop_the_bracket_closing(monkeypatch):
    """Measuring a violation rate with a frontier too small for the search, the boxes with the least
    unknown volume wait compact and then are set aside, so the bracket keeps closing about as it does
    with room to spare (going depth first, as a decision does, it stalled: every later box went to the
    boxes that matter least). Every bracket holds the sampled rate, and the frontier stays within
    its limit."""
    import nnverify.search.engine as engine

    rng = np.random.default_rng(0)
    net = random_net(rng, [4, 16, 16, 2])
    prop = Property.of("p", (Box(-np.ones(4), np.ones(4)),), Greater(0, 1), 2)
    pts = uniform(rng, prop.domain[0].lower, prop.domain[0].upper, 200_000)
    share = prop.violates(net(pts)).mean()
    common = dict(timeout=None, max_boxes=30_000, precision=0, jobs=1, batch_size=256)
    _, roomy = _search(net, prop, **common)
    monkeypatch.setattr(engine, "PRIOR_BYTES", 1)  # the frontier's full tier: 1024 boxes
    monkeypatch.setattr(engine, "SPILL_BYTES", 2976 * (16 * 4 + 24))  # and 2976 compact ones
    search, small = _search(net, prop, **common)
    assert search.frontier.cap == 1024 and search.frontier.limit == 4000 and len(search.frontier) <= 4000
    assert search.ledger.n_set_aside > 0  # it did overflow
    for r in (roomy, small):
        assert r.violation_rate.lower - 0.005 <= share <= r.violation_rate.upper + 0.005
    assert small.violation_rate.gap <= 1.5 * roomy.violation_rate.gap


def test_a_search_whose_last_boxes_were_set_aside_says_so(monkeypatch):
    """Once every box left is at max_depth or was set aside from a full frontier, the search stops
    with ``memory``, unknown, the set-aside boxes inside the bracket."""
    import nnverify.search.engine as engine

    monkeypatch.setattr(engine, "SPILL_BYTES", 0)
    prop = Property.of("diag", Box([0, 0], [1, 1]), Greater(0, 1), 2)
    search, r = _search(identity2(), prop, max_frontier=2, max_depth=10, timeout=None, precision=0, jobs=1)
    assert r.stop_reason is StopReason.MEMORY and r.status is Status.VIOLATED
    assert search.ledger.n_set_aside > 0 and len(search.frontier) == 0
    assert r.violation_rate.lower <= 0.5 <= r.violation_rate.upper


def test_a_ctrl_c_inside_the_frontiers_pop_loses_no_volume(monkeypatch):
    """A Ctrl-C that lands after boxes left the frontier's stores and before ``pop`` returned takes
    them with it (the search has not got them yet, so it cannot push them back): the result then
    counts by volume, so the lost boxes stay unknown (an empty frontier used to read as every box
    decided: here the bracket [1, 1] for a rate of a half)."""
    import nnverify.search.frontier as frontier

    take, calls = frontier._Buckets.take, [0]

    def interrupted_take(self, k, n):
        out = take(self, k, n)
        calls[0] += 1
        if calls[0] == 3:
            raise KeyboardInterrupt
        return out

    monkeypatch.setattr(frontier._Buckets, "take", interrupted_take)
    prop = Property.of("diag", Box([0, 0], [1, 1]), Greater(0, 1), 2)
    r = verify(identity2(), prop, timeout=None, max_boxes=5000, precision=0, jobs=1, batch_size=4)
    assert r.stop_reason is StopReason.INTERRUPTED
    rate, v = r.violation_rate, r.volumes
    assert rate.lower <= 0.5 <= rate.upper and rate.ci95 == (rate.lower, rate.upper)
    assert v["safe"] + v["violated"] + v["unknown"] == pytest.approx(1.0)  # by volume, the lost boxes unknown


def test_gap_order_is_the_slope_of_a_power_law_over_the_last_half():
    from nnverify.search.ledger import gap_order

    boxes = np.geomspace(2, 4096, 40)
    assert gap_order([(b, 3.0 * b**-0.5) for b in boxes]) == pytest.approx(0.5)
    # only the rounds after half the final boxes count: a different early slope changes nothing
    early = [(b, 7.0 * b**-2.0) for b in 2.0 ** np.arange(-8, 0)]
    late = [(b, 3.0 * b**-0.5) for b in np.linspace(2048, 4096, 6)]
    assert gap_order(early + late) == pytest.approx(0.5)
    assert gap_order(late[:2]) is None  # too few rounds to fit
    assert gap_order([(b, 0.1) for b in boxes]) is None  # the gap did not fall
    assert gap_order([]) is None


def test_an_open_bracket_says_how_fast_its_gap_fell():
    """Whole boxes on the diagonal of the unit square: the boxes along the diagonal number ~1/w for a
    side w and hold the gap ~w, so the gap halves when the boxes double: order 1."""
    prop = Property.of("diag", Box([0, 0], [1, 1]), Greater(0, 1), 2)
    r = verify(identity2(), prop, method="interval", max_boxes=8000, batch_size=64, timeout=None, precision=0)
    assert r.stop_reason is StopReason.MAX_BOXES and r.violation_rate.gap > 0
    assert 0.8 <= r.gap_order <= 1.1 and r.to_json()["gap_order"] == r.gap_order
    decided = verify(identity2(), prop, method="interval", max_boxes=8000, batch_size=64, timeout=None, decide=True)
    assert decided.gap_order is None  # deciding, no rate is measured
    safe = verify(identity2(), Property.of("above", Box([1, 0], [2, 0.5]), Greater(0, 1), 2))
    assert safe.status is Status.VERIFIED and safe.gap_order is None
