"""Property files that are odd, hostile or huge: each gives one clear PropertyError, in bounded time."""

import time

import numpy as np
import pytest

from nnverify.errors import PropertyError
from nnverify.spec import All, Any, Argmax
from nnverify.spec.vnnlib import read_vnnlib
from nnverify.spec.yaml_file import input_names, read_yaml

ONE = "inputs: [[0, 1]], output: {range: {output: 0, max: 1}}"


def write(tmp_path, text, name="p.yaml"):
    path = tmp_path / name
    path.write_bytes(text.encode() if isinstance(text, str) else text)
    return path


def fails(path, message, n_in=1, n_out=2):
    with pytest.raises(PropertyError) as e:
        (read_vnnlib if path.suffix == ".vnnlib" else read_yaml)(path, n_in, n_out)
    text = str(e.value)
    assert "\n" not in text and str(path) in text, text  # one line, naming the file
    assert "np." not in text, text
    assert message in text, text
    return text


# ---- YAML: what people write ----


@pytest.mark.parametrize("text,value", [("1e3", 1e3), ("1e-3", 1e-3), ("-1e308", -1e308), (".5", 0.5),
                                        ("+.5", 0.5), ("5.", 5.0), ("1E+3", 1e3), ("-2", -2.0)])
def test_yaml_numbers_as_people_write_them(tmp_path, text, value):
    (p,) = read_yaml(write(tmp_path, f"[{{name: a, inputs: [[{text}, 1e308]], output: {{argmax: 0}}}}]"), 1, 2)
    assert p.domain[0].lower[0] == value


def test_yaml_merge_key_may_be_overridden(tmp_path):
    props = read_yaml(write(tmp_path, "properties:\n  - &b {name: a, inputs: [[0, 1]], output: {argmax: 0}}\n"
                                     "  - {<<: *b, name: x}\n  - <<: *b\n    name: y\n    inputs: [[0, 0.5]]\n"), 1, 2)
    assert [p.name for p in props] == ["a", "x", "y"]
    assert props[2].domain[0].upper[0] == 0.5
    fails(write(tmp_path, "[{<<: {inputs: [[0, 1]]}, name: a, name: b, output: {argmax: 0}}]"),
          "the key 'name' appears twice")


def test_yaml_words_that_yaml_1_1_reads_as_booleans_are_names(tmp_path):
    text = ("output_names: [on, off]\n"
            "properties:\n  - {name: no, description: yes, inputs: [[0, 1]], output: {argmax: on}}")
    (p,) = read_yaml(write(tmp_path, text), 1, 2)
    assert p.name == "no" and p.description == "yes"
    assert np.array_equal(p.unsafe[0].A, [[1.0, -1.0]])


def test_input_names_of_a_yaml_file(tmp_path):
    assert input_names(write(tmp_path, "input_names: [a, b]\nproperties: []")) == ["a", "b"]
    with pytest.raises(PropertyError, match="'input_names' names 'a' twice"):
        input_names(write(tmp_path, "input_names: [a, a]\nproperties: []"))


# ---- YAML: refused, with a message ----


DEEP_ALL = "{range: {output: 0, max: 1}}"
for _ in range(200):
    DEEP_ALL = "{all: [" + DEEP_ALL + "]}"


@pytest.mark.parametrize("text,message", [
    ("", "the file is empty"),
    ("just a string", "expected a mapping with 'properties' or a list of properties, got 'just a string'"),
    ("properties: 5", "'properties' must be a non-empty list"),
    ("[{name: a, inputs: [[0, 1]], output: {argmax: {output: 0, among: 5}}}]", "'among' must be a list"),
    ("[{name: a, inputs: [[0, 1]], output: {argmax: {output: 0, among: [0, 1, 0]}}}]",
     "output 0 is given twice"),
    ("[{name: a, inputs: [[0, 1]], output: {[1, 2]: 3}}]", "p.yaml:1: a mapping key must be a name or a number"),
    (f"[{{name: a, inputs: [[0, 1]], output: {DEEP_ALL}}}]", "nested more than"),
    (f"[{{name: [1, 2], {ONE}}}]", "'name' must be a string, got [1, 2]"),
    (f"[{{name: 7, {ONE}}}]", "'name' must be a string, got 7"),
    (f"[{{name: '', {ONE}}}]", "'name' must not be empty"),
    (f"[{{name: a, description: [x], {ONE}}}]", "'description' must be a string"),
    (f"[{{name: a, description: {'x' * 20000}, {ONE}}}]", "'description' is 20000 characters long"),
    ("input_names: [x]\nproperties: [{name: a, inputs: {x: [0, 1], 0: [0, 2]}, output: {argmax: 0}}]",
     "input 0 is given twice (as 'x' and as 0)"),
    ("output_names: [l, r]\nproperties: [{name: a, inputs: [[0, 1]], output: {linear: {coefficients: {l: 1, 0: 2}}}}]",
     "output 0 is given twice (as 'l' and as 0)"),
    ("input_names: [x, x]\nproperties: [{name: a, inputs: [[0, 1], [0, 1]], output: {argmax: 0}}]",
     "'input_names' names 'x' twice"),
    ("output_names: [l, l]\nproperties: [{name: a, inputs: [[0, 1]], output: {argmax: 0}}]",
     "'output_names' names 'l' twice"),
    ("input_names: [default]\nproperties: [{name: a, inputs: [[0, 1]], output: {argmax: 0}}]",
     "'default' cannot be an input name"),
    ("[{name: a, inputs: [[0, 1e999]], output: {argmax: 0}}]", "must be finite"),
    ("[{name: a, inputs: [[0, 100000000000000000000000000000000000000000000000000000000000000000000000000000000"
     "000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000"
     "000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000"
     "000000000000000000000000000000000000000000000000000000000000000000000000000]], output: {argmax: 0}}]",
     "must be finite"),
])
def test_yaml_refused(tmp_path, text, message):
    fails(write(tmp_path, text), message)


def test_yaml_mapping_key_errors_name_the_line(tmp_path):
    fails(write(tmp_path, "properties:\n  - name: a\n    inputs: [[0, 1]]\n    name: b\n    output: {argmax: 0}\n"),
          "p.yaml:4: the key 'name' appears twice")


def test_yaml_not_utf8_or_unreadable(tmp_path):
    fails(write(tmp_path, b"properties:\n  - name: \xff\xfe\n"), "p.yaml:2: not UTF-8 text")
    folder = tmp_path / "d.yaml"
    folder.mkdir()
    fails(folder, "cannot read")


def test_yaml_file_size_is_capped(tmp_path, monkeypatch):
    import nnverify.spec.yaml_reader as reader

    monkeypatch.setattr(reader, "MAX_FILE_BYTES", 1000)
    fails(write(tmp_path, "#" * 1001), "larger than 1000 bytes")
    fails(write(tmp_path, "#" * 1001, "p.vnnlib"), "larger than 1000 bytes")


def test_yaml_any_of_many_alternatives_is_refused_before_it_is_built(tmp_path):
    pairs = ", ".join("{all: [{argmax: 0}, {argmax: 1}]}" for _ in range(16))  # 4 ** 16 alternatives
    t0 = time.perf_counter()
    fails(write(tmp_path, f"[{{name: a, inputs: [[0, 1], [0, 1], [0, 1]], output: {{any: [{pairs}]}}}}]"),
          "has 4294967296 alternatives (an 'all' has the sum of its conditions', an 'any' the product), "
          "more than the 100000 allowed", 3, 3)
    with pytest.raises(PropertyError, match="4294967296 alternatives"):
        Any(tuple(All((Argmax(0), Argmax(1))) for _ in range(16))).unsafe(3)
    assert time.perf_counter() - t0 < 5


# a list whose last element expands to 10 ** 8 items (YAML aliases: "billion laughs")
BOMB = "[&a [x, x, x, x, x, x, x, x, x, x], " + ", ".join(
    f"&{c} [{', '.join([f'*{p}'] * 10)}]" for p, c in zip("abcdefg", "bcdefgh")) + "]"


@pytest.mark.parametrize("field,message", [
    (f"description: {BOMB}, {ONE}",
     "'description' must be a string, got [[...], [...], [...], [...], [...], [...], ...]"),
    (f"name: {BOMB}, {ONE}", "'name' must be a string"),
    (f"inputs: {BOMB}, output: {{argmax: 0}}", "inputs lists 8 intervals but the model takes 1"),
    (f"boxes: {BOMB}, output: {{argmax: 0}}", "inputs lists 10 intervals but the model takes 1"),
    (f"inputs: [[0, 1]], output: {BOMB}", "an output condition is a mapping"),
    (f"inputs: [[0, 1]], output: {{any: {BOMB}}}", "an output condition is a mapping"),
])
def test_yaml_alias_bombs_are_cheap(tmp_path, field, message):
    t0 = time.perf_counter()
    text = fails(write(tmp_path, f"[{{{field if field.startswith('name') else 'name: p, ' + field}}}]"), message)
    assert len(text) < len(str(tmp_path)) + 300 and time.perf_counter() - t0 < 5


def test_yaml_alias_bomb_in_conditions_stops_early(tmp_path):
    text = ("properties:\n"
            "  - {name: a, inputs: [[0, 1]], output: &c0 {argmax: 0}}\n"
            + "".join(f"  - {{name: a{k}, inputs: [[0, 1]], "
                      f"output: &c{k} {{all: [{', '.join([f'*c{k - 1}'] * 10)}]}}}}\n" for k in range(1, 9)))
    t0 = time.perf_counter()
    fails(write(tmp_path, text), "property 'a5': its output condition expands to more than 100000 conditions")
    assert time.perf_counter() - t0 < 5


def test_yaml_alias_bomb_in_description_is_refused_fast(tmp_path):
    text = "properties:\n  - &p {name: a, description: ok, " + ONE + "}\n" + "".join(
        f"  - {{<<: *p, name: a{k}, description: &d{k} [{', '.join([f'*d{k - 1}'] * 10) if k else 'x'}]}}\n"
        for k in range(9))
    t0 = time.perf_counter()
    fails(write(tmp_path, text), "property 'a0': 'description' must be a string")
    assert time.perf_counter() - t0 < 5


def test_duplicate_names_are_found_in_linear_time():
    from nnverify.spec.yaml_file import _first_duplicate

    names = [f"p{k}" for k in range(300_000)]
    t0 = time.perf_counter()
    assert _first_duplicate(names) is None
    assert _first_duplicate(names + ["p7"]) == "p7"
    assert time.perf_counter() - t0 < 2


def test_a_file_of_many_properties_loads_quickly(tmp_path):
    text = "properties:\n" + "".join(f"  - name: p{k}\n    inputs: [[0, 1], [0, 1], [0, 1]]\n"
                                     f"    output: {{not_argmax: {k % 3}}}\n" for k in range(10_000))
    t0 = time.perf_counter()
    props = read_yaml(write(tmp_path, text), 3, 3)
    assert len(props) == 10_000 and time.perf_counter() - t0 < 4


# ---- VNN-LIB ----


HEAD = "(declare-const X_0 Real)\n(declare-const Y_0 Real)\n(assert (>= X_0 0))\n(assert (<= X_0 1))\n"


@pytest.mark.parametrize("text,message", [
    (HEAD + "(assert (<= Y_0 0_5))", "bad.vnnlib:5: '0_5' is not a number"),
    (HEAD + "(assert (<= Y_0 nan))", "'nan' is not a number"),
    (HEAD + "(assert (<= Y_0 inf))", "'inf' is not a number"),
    (HEAD + "(assert (<= Y_0 1e999))", "'1e999' is not a finite number"),
    (HEAD + "(assert (<= Y_0 (- 0x10)))", "'0x10' is not a number"),
    (HEAD + "(assert (<= Y_1 0))", "bad.vnnlib:5: Y_1 is used but not declared"),
    (HEAD.replace("X_0 Real", "X_1 Real", 1), "declares X_1 but not X_0"),
    (HEAD + "(declare-const X_0 Real)", "bad.vnnlib:5: X_0 is declared twice"),
    (HEAD.replace("Y_0 Real", "Y_0 Int"), "bad.vnnlib:2: unsupported declaration"),
    (HEAD + "(assert " + "(and " * 5000 + "(<= Y_0 1)" + ")" * 5001, "nested more than"),
    (HEAD + "(assert (or " + " ".join(f"(<= Y_0 {k})" for k in range(100_001)) + "))", "more than 100000 alternatives"),
    ("", "the file is empty"),
])
def test_vnnlib_refused(tmp_path, text, message):
    t0 = time.perf_counter()
    fails(write(tmp_path, text, "bad.vnnlib"), message, 1, 1)
    assert time.perf_counter() - t0 < 10


def test_vnnlib_numbers_and_a_long_conjunction(tmp_path):
    n = 3000  # a wide input box: the conjunction is built in linear time
    text = "".join(f"(declare-const X_{i} Real)\n" for i in range(n)) + "(declare-const Y_0 Real)\n" + "".join(
        f"(assert (>= X_{i} -.5))\n(assert (<= X_{i} 5.))\n" for i in range(n)) + "(assert (<= Y_0 (- 1E+2)))\n"
    t0 = time.perf_counter()
    (p,) = read_vnnlib(write(tmp_path, text, "wide.vnnlib"), n, 1)
    assert time.perf_counter() - t0 < 5
    assert p.domain[0].lower[0] == -0.5 and p.domain[0].upper[-1] == 5.0 and p.unsafe[0].b[0] == -100.0


def test_vnnlib_not_utf8(tmp_path):
    fails(write(tmp_path, HEAD.encode() + b"; caf\xe9\n", "bad.vnnlib"), "bad.vnnlib:5: not UTF-8 text", 1, 1)


def test_vnnlib_strict_atoms_give_strict_rows(tmp_path):
    text = HEAD + "(assert (or (< Y_0 1) (>= Y_0 5) (> 2 Y_0) (and (< 1 1) (<= Y_0 9))))"
    (p,) = read_vnnlib(write(tmp_path, text, "s.vnnlib"), 1, 1)
    assert [(float(q.A[0, 0]), float(q.b[0]), bool(q.strict[0])) for q in p.unsafe] == [
        (1.0, 1.0, True), (-1.0, -5.0, False), (1.0, 2.0, True)]  # (< 1 1) is false: its branch is dropped
    assert list(p.violates(np.array([[1.0], [0.999], [5.0]]))) == [True, True, True]
    (q,) = read_vnnlib(write(tmp_path, HEAD + "(assert (< Y_0 1))", "t.vnnlib"), 1, 1)
    assert list(q.violates(np.array([[1.0], [0.999]]))) == [False, True]


def test_vnnlib_normal_form_is_capped_in_atoms(tmp_path, monkeypatch):
    import nnverify.spec.vnnlib as vnnlib

    monkeypatch.setattr(vnnlib, "MAX_ATOMS", 1000)  # 2 ** 10 alternatives of 12 atoms each
    fails(write(tmp_path, HEAD + "(assert (or (<= Y_0 1) (<= Y_0 2)))\n" * 10, "bad.vnnlib"),
          "disjunctive normal form has more than 1000 atoms", 1, 1)


@pytest.mark.parametrize("text", [
    "a: [1, -2, 3.5, 'x', \"y\", null, ~, true, False, .inf, -.inf]\nb: {c: [[1, 2], {d: e}]}\n",
    "base: &b {x: 1, y: 2}\nmore: &m {y: 3, z: 4}\nc: {<<: [*b, *m], x: 9}\nd:\n  <<: *m\n  w: 0\n",
    "s: &s scalar\nt: *s\nlist:\n  - one\n  - - two\n    - three\n  - four: 4\n",
    "folded: >\n  a\n  b\nliteral: |\n  a\n  b\nquoted: '1e3'\ntagged: [!!str 1, !!float 2, !!int 3]\n",
])
def test_yaml_documents_read_as_pyyaml_reads_them(tmp_path, text):
    import yaml

    from nnverify.spec.yaml_reader import load_yaml

    assert load_yaml(write(tmp_path, text)) == yaml.safe_load(text)


@pytest.mark.parametrize("text,message", [
    ("a: *nothing", "p.yaml:1: the alias *nothing names no anchor"),
    ("a: &x [1, *x]", "p.yaml:1: the alias *x is inside what it names"),
    ("a: 1\n---\nb: 2\n", "p.yaml:2: a second YAML document"),
    ("a: !!set {x: null}", "p.yaml:1: the tag tag:yaml.org,2002:set is not supported"),
    ("a: !custom 1", "the tag !custom is not supported"),
    ("a: {<<: 5}", "p.yaml:1: a merge key (<<) takes a mapping or a list of mappings, got 5"),
    ("a: {b: 1, b: 2}", "p.yaml:1: the key 'b' appears twice"),
])
def test_yaml_documents_refused(tmp_path, text, message):
    fails(write(tmp_path, text), message)


def test_yaml_without_libyaml(tmp_path, monkeypatch):
    import yaml

    import nnverify.spec.yaml_reader as reader

    monkeypatch.setattr(reader, "_parser", lambda: yaml.BaseLoader)  # PyYAML's pure-Python parser
    (p,) = read_yaml(write(tmp_path, "[{name: a, inputs: [[.5, 1e3]], output: {argmax: 0}}]"), 1, 2)
    assert p.domain[0].upper[0] == 1000.0
    fails(write(tmp_path, f"[{{name: a, inputs: [[0, 1]], output: {DEEP_ALL}}}]"), "nested more than 64 levels")
