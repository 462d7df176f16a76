"""The exact (MILP) check against brute-force sampling, and complete=True in the engine."""

import numpy as np
import pytest
from helpers import DATA, random_net, uniform

from nnverify import Box, Property, Status, StopReason, verify
from nnverify.bounds import get_method
from nnverify.errors import OptionsError
from nnverify.search.clock import Clock
from nnverify.search.compiled import CompiledProperty
from nnverify.search.falsify import Falsifier
from nnverify.search.milp import decide_box
from nnverify.spec import Greater, NotArgmax

pytest.importorskip("cvxpy")


def _decide(net, prop, lo, hi):
    compiled = CompiledProperty.of(net, prop)
    box = get_method("linear")(compiled.layers, lo[None, :], hi[None, :], keep=True).select(0)
    return decide_box(compiled.layers, lo, hi, box.pre, compiled.groups, (box.lower, box.upper))


def _confirmed(net, prop, x) -> bool:
    """The point ``x`` passes the sound check the engine puts a MILP candidate through."""
    box = prop.domain[0]
    falsifier = Falsifier(net, prop, CompiledProperty.of(net, prop), (box.lower[None], box.upper[None]),
                          np.random.default_rng(0), Clock.started(None))
    falsifier.confirm(x[None, :])
    return falsifier.cex is not None


def test_milp_agrees_with_brute_force_on_small_relu_nets():
    rng = np.random.default_rng(11)
    seen = set()
    for trial in range(40):
        net = random_net(rng, [2, 8, 8, 3])
        c = rng.normal(size=2)
        lo, hi = c - 0.3, c + 0.3
        prop = Property.of("p", Box(lo, hi), NotArgmax(int(rng.integers(0, 3))), 3)
        status, x = _decide(net, prop, lo, hi)
        g = np.linspace(0, 1, 301)
        X, Y = np.meshgrid(g, g)
        pts = lo + np.stack([X.ravel(), Y.ravel()], 1) * (hi - lo)
        pts = np.vstack([pts, uniform(rng, lo, hi, 20000)])
        bad = prop.violates(net(pts))
        if status == "safe":
            assert not bad.any(), trial
        elif status == "violated":  # the candidate itself violates, soundly, not just some sampled point
            assert np.all(x >= lo) and np.all(x <= hi)
            assert prop.violates(net(x[None, :]))[0] and _confirmed(net, prop, x), trial
        seen.add(status)
    assert {"safe", "violated"} <= seen


def test_complete_mode_decides_boxes_at_max_depth():
    """Where interval bisection to depth 2 leaves boxes unknown, the exact check decides them."""
    rng = np.random.default_rng(5)
    net = random_net(rng, [2, 10, 10, 2])
    checked = 0
    for trial in range(6):
        c = rng.normal(size=2)
        prop = Property.of("q", Box(c - 0.5, c + 0.5), Greater(0, 1), 2)
        r = verify(net, prop, max_depth=2, complete=True, decide=True, timeout=60, method="interval")
        plain = verify(net, prop, max_depth=2, decide=True, timeout=60, method="interval")
        pts = uniform(rng, c - 0.5, c + 0.5, 50000)
        truth = prop.violates(net(pts)).any()
        assert r.status is not Status.UNKNOWN, trial  # the exact check leaves nothing undecided here
        if r.status is Status.VERIFIED:
            assert not truth
        else:
            assert prop.violates(net(r.counterexample.input[None, :]))[0]
        assert plain.status in (Status.UNKNOWN, r.status)
        if plain.status is Status.UNKNOWN:  # boxes were left at max_depth: the MILP must have taken them
            assert r.volumes["exact_boxes"] > 0 and plain.stop_reason is StopReason.MAX_DEPTH, trial
            checked += 1
    assert checked  # some trial reached the exact check at all


def test_complete_mode_on_the_vnncomp_test_instances():
    import nnverify

    for onnx, expected in (("test_sat.onnx", "violated"), ("test_unsat.onnx", "verified")):
        net = nnverify.load_model(DATA / onnx)
        prop = nnverify.load_properties(DATA / "test_prop.vnnlib", net)[0]
        r = verify(net, prop, complete=True, max_depth=10, decide=True, timeout=120, method="linear")
        assert r.status is Status(expected)


def test_complete_mode_needs_a_relu_network():
    rng = np.random.default_rng(0)
    net = random_net(rng, [2, 4, 2], "tanh")
    prop = Property.of("t", Box([0, 0], [1, 1]), Greater(0, 1), 2)
    with pytest.raises(OptionsError, match="Dense and ReLU"):
        verify(net, prop, complete=True)


@pytest.mark.parametrize("gain", [1e5, 1e9])
@pytest.mark.parametrize("offset", [0.3, 1e3])
def test_milp_on_a_box_below_its_tolerances(offset, gain):
    """A depth-64 leaf: a box 4.7e-10 wide, narrower than HiGHS's 1e-9 tolerances, whose top tenth
    violates (the margin is -gain (x - t)). Unscaled, HiGHS called it safe; scaled to the unit box the
    program finds the violating top."""
    from nnverify.model.network import Dense, Network, ReLU

    lo, hi = np.array([offset]), np.array([offset + 4.7e-10])
    t = offset + 4.6e-10
    net = Network([Dense([[gain], [-gain]], [-gain * t, gain * t]), ReLU(),
                   Dense([[-1.0, 1.0], [0.0, 0.0]], [0.0, 0.0])])
    prop = Property.of("p", Box(lo, hi), Greater(0, 1), 2)
    status, x = _decide(net, prop, lo, hi)
    assert status == "violated" and t <= x[0] <= hi[0]


