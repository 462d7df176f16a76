"""Output conditions, the YAML format and the VNN-LIB reader."""

import numpy as np
import pytest
from helpers import ACASXU, DATA

from nnverify.errors import PropertyError
from nnverify.spec import All, Any, Argmax, Box, Greater, InRange, Linear, NotArgmax, Property
from nnverify.spec.indices import check_index
from nnverify.spec.vnnlib import read_vnnlib
from nnverify.spec.volume import union, volumes
from nnverify.spec.yaml_file import CONDITION_KEYS, CONDITIONS, read_yaml


def holds(cond, y):
    p = Property.of("p", Box(np.zeros(1), np.ones(1)), cond, y.shape[1])
    return ~p.violates(y)


@pytest.mark.parametrize("cond,direct", [
    (Greater(2, 0), lambda y: y[:, 2] > y[:, 0]),
    (Argmax(1), lambda y: np.all(y[:, [1]] > y[:, [0, 2, 3]], axis=1)),
    (NotArgmax(3), lambda y: np.any(y[:, [0, 1, 2]] > y[:, [3]], axis=1)),
    (Argmax(1, among=(0, 1)), lambda y: y[:, 1] > y[:, 0]),
    (NotArgmax(2, among=(2, 3)), lambda y: y[:, 3] > y[:, 2]),
    (InRange(0, -0.5, 0.5), lambda y: (y[:, 0] > -0.5) & (y[:, 0] < 0.5)),
    (InRange(1, hi=0.2), lambda y: y[:, 1] < 0.2),
    (Linear((1.0, -2.0, 0.0, 0.5), 0.3), lambda y: y @ np.array([1.0, -2.0, 0.0, 0.5]) > 0.3),
    (All((Greater(0, 1), InRange(2, lo=0.0))), lambda y: (y[:, 0] > y[:, 1]) & (y[:, 2] > 0)),
    (Any((Greater(0, 1), Greater(2, 3))), lambda y: (y[:, 0] > y[:, 1]) | (y[:, 2] > y[:, 3])),
])
def test_conditions_match_their_meaning(cond, direct, rng):
    y = rng.normal(size=(5000, 4))
    assert np.array_equal(holds(cond, y), direct(y))


def test_ties_count_as_violations():
    y = np.array([[1.0, 1.0]])
    assert not holds(Greater(0, 1), y)[0]


def test_bad_output_index():
    with pytest.raises(PropertyError, match="output index 5 is out of range"):
        Greater(5, 0).unsafe(3)


@pytest.mark.parametrize("i,size,what,label,message", [
    (5, 3, "output", None, "output index 5 is out of range: the model has 3 outputs (0..2)"),
    (-1, 4, "input", None, "input index -1 is out of range: the model has 4 inputs (0..3)"),
    (True, 3, "output", None, "output index True must be a whole number: the model has 3 outputs (0..2)"),
    (1.0, 3, "input", "fixed input", "fixed input 1.0 must be a whole number: the model has 3 inputs (0..2)"),
    (7, 2, "input", "--x", "--x 7 is out of range: the model has 2 inputs (0..1)"),
    (10**500, 2, "output", None, "output index 1000000000000000000000000000000000000000... is out of range"),
])
def test_check_index_names_the_index_and_the_range(i, size, what, label, message):
    with pytest.raises(PropertyError) as e:
        check_index(i, size, what, label)
    assert str(e.value).startswith(message)


def test_check_index_gives_an_int():
    assert check_index(np.int64(2), 3) == 2 and type(check_index(np.int64(2), 3)) is int
    with pytest.raises(PropertyError, match="output index True must be a whole number"):
        Argmax(True).unsafe(3)  # a bool is not an index, though Python counts it as an int


def test_box_validation():
    with pytest.raises(PropertyError, match="lower bound 2.0 is above upper bound 1.0"):
        Box([0.0, 2.0], [1.0, 1.0])
    with pytest.raises(PropertyError, match="finite"):
        Box([np.nan], [1.0])
    assert Box([0.0, 1.0, 0.0], [2.0, 1.0, 3.0]).volume == 6.0  # the zero-width side is left out
    assert Box([2.0, 5.0], [2.0, 5.0]).volume == 1.0  # a point


def test_box_volume_neither_overflows_nor_underflows_on_the_way(rng):
    wide_then_narrow = Box(np.zeros(240), np.r_[np.full(120, 1024.0), np.full(120, 2.0**-10)])
    with np.errstate(over="ignore"):
        assert np.prod(wide_then_narrow.upper - wide_then_narrow.lower) == np.inf  # a plain product overflows
    assert wide_then_narrow.volume == 1.0  # the powers of two are exact
    assert Box(np.zeros(300), np.full(300, 0.02)).volume == 0.0  # 1e-510: below every float
    assert Box(np.zeros(120), np.full(120, 1000.0)).volume == np.inf  # 1e360: above every float
    assert Box([-1e308, 0.0], [1e308, 1e-300]).volume == pytest.approx(2e8)  # a side of 2e308, taken in halves
    lo = rng.uniform(-1, 0, size=(50, 6))
    hi = lo + rng.uniform(0, 2, size=(50, 6))
    assert np.allclose(volumes(lo, hi), np.prod(hi - lo, axis=1), rtol=1e-14, atol=0)


def test_union_refuses_boxes_that_fix_different_inputs():
    los, his = np.array([[0.0, 0.0], [0.0, 1.0]]), np.array([[1.0, 1.0], [1.0, 1.0]])
    with pytest.raises(PropertyError, match=r"property 'p': its input boxes fix different inputs \(\[1\]"):
        union(los, his, "property 'p'")
    lo, hi = union(np.array([[0.0, 0.0], [0.5, 0.0]]), np.array([[1.0, 1.0], [2.0, 1.0]]))
    assert volumes(lo, hi).sum() == 2.0  # the overlap [0.5, 1] x [0, 1] is counted once


def test_the_yaml_condition_kinds_are_a_table():
    assert CONDITION_KEYS == ("greater", "argmax", "not_argmax", "range", "linear", "all", "any")
    assert tuple(CONDITIONS) == CONDITION_KEYS


YAML = """
input_names: [g, x, y]
output_names: [left, stay, right]
properties:
  - name: never_left_at_wall
    description: at the wall, never left
    inputs: {default: [-1, 1], g: [0, 0], x: [-1, -0.9]}
    output: {not_argmax: left}
  - name: lists
    inputs: [[0, 0], [0, 1], [0, 1]]
    output:
      all:
        - greater: {output: stay, than: 2}
        - range: {output: 0, min: -3, max: 3}
        - linear: {coefficients: {left: 1, right: -1}, greater_than: 0.5}
  - name: union
    boxes:
      - [[0, 0], [0, 1], [0, 1]]
      - {default: [2, 3]}
    output: {any: [{argmax: {output: right, among: [stay, right]}}, {range: {output: stay, max: 1}}]}
"""


def write(tmp_path, text, name="p.yaml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_yaml_format(tmp_path):
    props = read_yaml(write(tmp_path, YAML), 3, 3)
    assert [p.name for p in props] == ["never_left_at_wall", "lists", "union"]
    a = props[0]
    assert a.description == "at the wall, never left"
    assert np.array_equal(a.domain[0].lower, [0, -1, -1]) and np.array_equal(a.domain[0].upper, [0, -0.9, 1])
    assert len(a.unsafe) == 1 and a.unsafe[0].A.shape == (2, 3)
    assert len(props[1].unsafe) == 4  # greater + two range sides + linear
    assert len(props[2].domain) == 2 and len(props[2].unsafe) == 1  # any: the intersection
    y = np.array([[0.0, 0.5, 1.0], [0.0, 2.0, 1.0]])
    assert list(props[2].violates(y)) == [False, True]


@pytest.mark.parametrize("text,message", [
    ("properties: []", "no properties"),
    ("[{name: a, inputs: [[0, 1]], output: {argmax: 0}, ouput: 1}]", r"unknown key 'ouput'.*did you mean 'output'"),
    ("[{name: a, inputs: [[0, 1]], output: {argmx: 0}}]", r"property 'a'.*unknown key 'argmx'.*did you mean 'argmax'"),
    ("[{name: a, inputs: [[1, 0]], output: {argmax: 0}}]", "lower bound 1.0 is above upper bound 0.0"),
    ("[{name: a, inputs: [[0, .nan]], output: {argmax: 0}}]", "must be finite"),
    ("[{name: a, inputs: [[0, 1]], output: {argmax: 7}}]", "output index 7 is out of range"),
    ("[{name: a, inputs: [[0, 1], [0, 1]], output: {argmax: 0}}]", "model takes 1 inputs"),
    ("[{name: a, inputs: {x: [0, 1]}, output: {argmax: 0}}]", "no input_names are declared"),
    ("[{name: a, inputs: {}, output: {argmax: 0}}]", r"inputs \[0\] have no bounds"),
    ("[{name: a, inputs: [[0, 1]]}]", "no 'output' condition"),
    ("[{name: a, inputs: [[0, 1]], output: {argmax: 0}}, {name: a, inputs: [[0, 1]], output: {argmax: 1}}]",
     "two properties are named 'a'"),
    ("properties: [{name: a\n  inputs: [[0, 1]", "not valid YAML"),
])
def test_yaml_errors(tmp_path, text, message):
    with pytest.raises(PropertyError, match=message):
        read_yaml(write(tmp_path, text), 1, 2)


def test_yaml_error_names_the_line(tmp_path):
    text = "properties:\n  - name: a\n    inputs: [[0, 1]]\n    output: {argmax: 0}\n  - name: b\n    inputz: 1\n"
    with pytest.raises(PropertyError, match=r"p\.yaml:5: property 'b': unknown key 'inputz'"):
        read_yaml(write(tmp_path, text), 1, 2)


def test_vnnlib_benchmark_files():
    (p,) = read_vnnlib(DATA / "test_prop.vnnlib", 5, 5)
    assert len(p.domain) == 1 and len(p.unsafe) == 1 and p.unsafe[0].A.shape == (4, 5)
    assert p.domain[0].lower[3] == 0.3 and p.domain[0].upper[3] == 0.5
    (q,) = read_vnnlib(DATA / "test_nano.vnnlib", 1, 1)
    assert np.array_equal(q.unsafe[0].A, [[1.0]]) and np.array_equal(q.unsafe[0].b, [-1.0])  # Y_0 <= -1
    (r,) = read_vnnlib(DATA / "test_tiny.vnnlib", 1, 1)  # inputs inside the disjunction
    assert np.array_equal(r.unsafe[0].A, [[-1.0]]) and np.array_equal(r.unsafe[0].b, [-100.0])


@pytest.mark.skipif(not ACASXU.exists(), reason="../shared/benchmarks/acasxu is not present")
def test_vnnlib_acas_property_6_has_two_boxes_and_four_alternatives():
    (p,) = read_vnnlib(ACASXU / "vnnlib" / "prop_6.vnnlib", 5, 5)
    assert len(p.domain) == 2 and len(p.unsafe) == 4


VNN = """
(declare-const X_0 Real)
(declare-const X_1 Real)
(declare-const Y_0 Real)
(declare-const Y_1 Real)
(assert (or (and (>= X_0 0) (<= X_0 1) (>= X_1 0) (<= X_1 1) (<= Y_0 Y_1))
            (and (>= X_0 2) (<= X_0 3) (>= X_1 0) (<= X_1 1) (>= Y_0 5))))
"""


def test_vnnlib_box_dependent_outputs_give_one_property_each(tmp_path):
    props = read_vnnlib(write(tmp_path, VNN, "m.vnnlib"), 2, 2)
    assert [p.name for p in props] == ["m#0", "m#1"]
    assert props[1].domain[0].lower[0] == 2.0
    assert np.array_equal(props[1].unsafe[0].A, [[-1.0, 0.0]]) and props[1].unsafe[0].b[0] == -5.0


@pytest.mark.parametrize("text,message", [
    ("(declare-const X_0 Real)\n(assert (<= X_0 1)", "unbalanced"),
    ("(declare-const X_0 Real)\n(declare-const Y_0 Real)\n(assert (<= X_0 1))\n(assert (<= Y_0 0))", "no lower bound"),
    ("(declare-const X_0 Real)\n(declare-const Y_0 Real)\n(assert (>= X_0 0))(assert (<= X_0 1))(assert (<= X_0 Y_0))",
     "compare an input only with a number"),
    ("(declare-const X_0 Real)\n(assert (= X_0 1))", "unsupported expression"),
    ("(declare-const X_0 Real)\n(assert (>= X_0 0))(assert (<= X_0 1))(assert (<= Z 1))", "unknown name 'Z'"),
])
def test_vnnlib_errors(tmp_path, text, message):
    with pytest.raises(PropertyError, match=message):
        read_vnnlib(write(tmp_path, text, "bad.vnnlib"))


def test_vnnlib_dimension_mismatch():
    with pytest.raises(PropertyError, match="declares 5 inputs but the model takes 3"):
        read_vnnlib(DATA / "test_prop.vnnlib", 3, 5)
