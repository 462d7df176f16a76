"""The falsifier: a candidate becomes a counterexample only through a sound check; exact point decisions;
trivial properties decided before the first round; the search's clock."""

import time

import numpy as np
import pytest

from nnverify import Box, Property, Status, StopReason, verify
from nnverify.model.network import Dense, Network, Tanh
from nnverify.search.clock import Clock
from nnverify.search.compiled import CompiledProperty
from nnverify.search.falsify import EXACT_TRIES, Falsifier
from nnverify.search.kernel import alternative_hit
from nnverify.spec import Greater, InRange
from nnverify.spec.property import Polytope
from nnverify.spec.volume import midpoint


def falsifier(net, prop, seed=0):
    box = prop.domain[0]
    return Falsifier(net, prop, CompiledProperty.of(net, prop), (box.lower[None], box.upper[None]),
                     np.random.default_rng(seed), Clock.started(None))


def test_a_float_violation_is_not_a_counterexample_until_a_sound_bound_agrees():
    # float64: 1e16 + 1 - 1e16 = 0 < 0.5 (a violation); the real output is 1
    net = Network((Dense([[1.0, 1.0, -1.0]], [0.0]),))
    prop = Property.of("cancel", Box([0, 0, 0], [1e16, 1, 1e16]), InRange(0, lo=0.5), 1)
    f = falsifier(net, prop)
    fake = np.array([[1e16, 1.0, 1e16]])
    assert prop.violates(net(fake))[0]
    f.confirm(fake)
    assert f.cex is None
    f.confirm(np.array([[0.0, 0.25, 0.0], [0.0, 0.0, 1.0]]))  # outputs 0.25 (really violates) and -1
    assert f.cex is not None and np.array_equal(f.cex.input, [0.0, 0.25, 0.0]) and f.cex.output[0] == 0.25


def test_points_outside_the_domain_or_not_violating_are_never_kept():
    net = Network((Dense(np.eye(2), np.zeros(2)),))
    prop = Property.of("g", Box([0, 0], [1, 1]), Greater(0, 1), 2)  # unsafe where y0 <= y1
    f = falsifier(net, prop)
    f.confirm(np.array([[-0.5, 0.5], [0.9, 0.1], [np.nan, 0.5]]))  # outside, safe, not finite
    assert f.cex is None
    f.confirm(np.array([[0.2, 0.7]]))
    assert np.array_equal(f.cex.input, [0.2, 0.7])
    f.confirm(np.array([[0.1, 0.9]]))  # the first counterexample stays
    assert np.array_equal(f.cex.input, [0.2, 0.7])


def test_a_tie_is_decided_exactly_where_the_network_allows():
    # y0 = 3 x0 + x1 and y1 = x0 + 3 x1 tie at x0 = x1; "y0 > y1" fails on a tie. A point bound
    # carries rounding terms, so it cannot prove the tie; the rational evaluation does.
    net = Network((Dense([[3.0, 1.0], [1.0, 3.0]], [0.0, 0.0]),))
    prop = Property.of("tie", Box([0, 0], [1, 1]), Greater(0, 1), 2)
    f = falsifier(net, prop)
    f.confirm(np.array([[0.1, 0.1]]))
    assert f.cex is not None and f.exact_tries == EXACT_TRIES - 1
    smooth = Network((Dense([[3.0, 1.0], [1.0, 3.0]], [0.0, 0.0]), Tanh(), Dense(np.eye(2), np.zeros(2))))
    g = falsifier(smooth, prop)
    assert not g.exact_ok
    g.confirm(np.array([[0.1, 0.1]]))  # no exact evaluation of tanh: the tie stays unconfirmed
    assert g.cex is None


def test_single_points_are_decided_exactly():
    net = Network((Dense([[3.0, 1.0], [1.0, 3.0]], [0.0, 0.0]),))
    prop = Property.of("tie", Box([0, 0], [1, 1]), Greater(0, 1), 2)
    f = falsifier(net, prop)
    bad = f.decide_points(np.array([[0.9, 0.1], [0.1, 0.1], [0.2, 0.3]]))
    assert bad.tolist() == [False, True, True] and np.array_equal(f.cex.input, [0.1, 0.1])


def test_examine_reports_the_alternative_each_centre_lies_in():
    net = Network((Dense(np.eye(2), np.zeros(2)),))
    prop = Property.of("g", Box([0, 0], [1, 1]), Greater(0, 1), 2)
    f = falsifier(net, prop)
    lower = np.array([[0.6, 0.0], [0.0, 0.6]])
    upper = np.array([[1.0, 0.4], [0.4, 1.0]])
    y = midpoint(lower, upper)  # the identity network's outputs at the centres
    hit = alternative_hit(prop.unsafe, y)
    assert hit.tolist() == [-1, 0]
    f.examine(lower, upper, y, hit)
    assert f.cex is not None and f.cex.input[0] <= f.cex.input[1]


def test_trivial_properties_are_decided_before_the_first_round():
    net = Network((Dense(np.eye(2), np.zeros(2)),))
    boxes = (Box([0, 0], [1, 1]), Box([2, 0], [3, 1]), Box([0, 2], [1, 3]))
    everything = Property("all", boxes, (Polytope(np.zeros((0, 2)), np.zeros(0)), Polytope([[1.0, -1.0]], [0.0])))
    for decide in (False, True):
        r = verify(net, everything, max_boxes=1, decide=decide, jobs=1)
        assert r.status is Status.VIOLATED and r.stop_reason is StopReason.DECIDED
        assert r.violation_rate.lower == r.violation_rate.upper == 1.0 and r.boxes == 3
        assert everything.in_domain(r.counterexample.input)[0]
    r = verify(net, Property("none", boxes, ()), max_boxes=1, jobs=1)
    assert r.status is Status.VERIFIED and r.stop_reason is StopReason.DECIDED and r.boxes == 3
    assert r.violation_rate.upper == 0.0 and r.volumes["safe"] == pytest.approx(1.0, rel=1e-12)


def test_the_clock():
    free = Clock.started(None)
    assert free.deadline(0.5) is None and free.remaining() is None and not free.expired()
    late = Clock(1.0, time.perf_counter() - 2.0)
    assert late.expired() and late.remaining() < -0.9
    soon = Clock.started(10.0)
    assert not soon.expired() and 0.9 <= soon.deadline(0.1) - time.perf_counter() <= 1.0
    assert soon.deadline(0.0, least=0.25) - time.perf_counter() <= 0.25


def test_a_search_bounded_by_boxes_alone_does_the_same_work_on_any_machine(monkeypatch):
    # no timeout and max_boxes: neither the falsifier's random restarts nor the batch sizes may follow
    # the clock, so a machine of any speed gives the same boxes, bounds, estimate and counterexample
    # (verification-guided training relies on it); two fake clocks with unrelated ticks stand for two
    # machines, and the search's own random draws (restarts, samples) would differ if the work did
    from helpers import random_net

    net = random_net(np.random.default_rng(3), [6, 24, 24, 3])
    prop = Property.of("argmax", Box(-np.ones(6), np.ones(6)), Greater(0, 1), 3)

    def clock(seed, scale):
        ticks, now = np.random.default_rng(seed), [0.0]

        def fake():
            now[0] += float(ticks.exponential(scale))
            return now[0]

        return fake

    seen = []
    for fake in (clock(1, 1e-3), clock(2, 1.0)):
        monkeypatch.setattr(time, "perf_counter", fake)
        r = verify(net, prop, timeout=None, max_boxes=3000, precision=0, jobs=1)
        monkeypatch.undo()
        seen.append(r)
    a, b = seen
    assert a.boxes == b.boxes >= 3000 and a.stop_reason == b.stop_reason == StopReason.MAX_BOXES
    assert (a.violation_rate.lower, a.violation_rate.upper, a.violation_rate.estimate) == \
        (b.violation_rate.lower, b.violation_rate.upper, b.violation_rate.estimate)
    assert (a.counterexample is None) == (b.counterexample is None)
    if a.counterexample is not None:
        assert np.array_equal(a.counterexample.input, b.counterexample.input)
