"""The compiled property: stacked margin rows, their groups, classification of boxes by hand, triviality."""

import numpy as np

from nnverify import Box, Property, Status
from nnverify.model.network import Dense, Network
from nnverify.search.compiled import CompiledProperty
from nnverify.spec import Argmax, Greater, InRange
from nnverify.spec.property import Polytope


def identity(m):
    return Network((Dense(np.eye(m), np.zeros(m)),))


def test_rows_groups_and_membership_of_several_alternatives():
    # argmax 0 of 3 outputs is unsafe where y0 <= y1 or y0 <= y2: two alternatives of one row each
    prop = Property.of("a", Box([0, 0, 0], [1, 1, 1]), Argmax(0), 3)
    c = CompiledProperty.of(identity(3), prop)
    assert np.array_equal(c.A, [[1.0, -1.0, 0.0], [1.0, 0.0, -1.0]]) and np.array_equal(c.b, [0.0, 0.0])
    assert [g.tolist() for g in c.groups] == [[0], [1]]
    assert np.array_equal(c.member, np.eye(2)) and not c.strict.any() and c.trivial is None
    y = np.array([[3.0, 1.0, 2.0]])
    assert np.array_equal(c.margins(y, y), [[2.0, 1.0]])  # identity network: inputs are outputs
    nan = np.array([[np.nan, 0.0, 0.0]])
    assert np.array_equal(c.margins(nan, nan), [[np.inf, np.inf]])


def test_classify_closed_and_strict_rows_at_the_boundary():
    # y0 >= 0.5 is a strict unsafe row (y0 < 0.5); y0 > y1 a closed one (y0 - y1 <= 0)
    strict = CompiledProperty.of(identity(1), Property.of("r", Box([0], [1]), InRange(0, lo=0.5), 1))
    closed = CompiledProperty.of(identity(2), Property.of("g", Box([0, 0], [1, 1]), Greater(0, 1), 2))
    assert strict.strict.tolist() == [True] and closed.strict.tolist() == [False]
    # margin bounds of four boxes: [lower, upper] = [0, 1], [1, 2], [-1, 0], [-2, -1]
    lo, hi = np.array([[0.0], [1.0], [-1.0], [-2.0]]), np.array([[1.0], [2.0], [0.0], [-1.0]])
    safe, violated = strict.classify(lo, hi)  # unsafe where m < 0
    assert safe.tolist() == [True, True, False, False] and violated.tolist() == [False, False, False, True]
    safe, violated = closed.classify(lo, hi)  # unsafe where m <= 0
    assert safe.tolist() == [False, True, False, False] and violated.tolist() == [False, False, True, True]


def test_a_box_is_violated_when_one_alternative_holds_on_all_of_it():
    c = CompiledProperty.of(identity(3), Property.of("a", Box([0, 0, 0], [1, 1, 1]), Argmax(0), 3))
    lo = np.array([[1.0, 1.0], [1.0, -1.0], [-2.0, -1.0]])
    hi = np.array([[2.0, 2.0], [2.0, -0.5], [-1.0, 3.0]])
    safe, violated = c.classify(lo, hi)
    assert safe.tolist() == [True, False, False] and violated.tolist() == [False, True, True]


def test_trivial_properties():
    net = identity(2)
    box = Box([0, 0], [1, 1])
    nothing = CompiledProperty.of(net, Property("none", box, ()))
    assert nothing.trivial is Status.VERIFIED and nothing.layers is None and nothing.A.shape == (0, 2)
    safe, violated = nothing.classify(np.zeros((3, 0)), np.zeros((3, 0)))
    assert safe.all() and not violated.any()
    everything = Property("all", box, (Polytope(np.zeros((0, 2)), np.zeros(0)), Polytope([[1.0, -1.0]], [0.0])))
    c = CompiledProperty.of(net, everything)
    assert c.trivial is Status.VIOLATED and [g.tolist() for g in c.groups] == [[], [0]]
