"""VNN-LIB 2.0 files, read through the optional ``vnnlib`` package; the 1.0 reader stays the default."""

import builtins

import pytest
from click.testing import CliRunner
from helpers import DATA

from nnverify.cli.main import main
from nnverify.errors import PropertyError
from nnverify.spec.vnnlib import read_vnnlib
from nnverify.spec.vnnlib2 import is_vnnlib2

HEAD = """(vnnlib-version <2.0>)
(declare-network n
  (declare-input X float64 [2])
  (declare-output Y float64 [3])
)
(assert (and (>= X[0] 0.0) (<= X[0] 1.0) (>= X[1] -1.0) (<= X[1] 0.5)))
"""


def _rows(props):
    return [([(b.lower.tolist(), b.upper.tolist()) for b in p.domain],
             [(u.A.tolist(), u.b.tolist(), u.strict.tolist()) for u in p.unsafe]) for p in props]


def _write(tmp_path, text, name="p.vnnlib"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_detection_is_cheap_and_unambiguous():
    assert is_vnnlib2("(vnnlib-version <2.0>)") and is_vnnlib2("(declare-network n (declare-input X Real [1]))")
    assert not is_vnnlib2((DATA / "test_prop.vnnlib").read_text())
    assert not is_vnnlib2("; (vnnlib-version <2.0>)\n(declare-const X_0 Real)")


def test_same_properties_as_the_1_0_file():
    pytest.importorskip("vnnlib")
    a, b = read_vnnlib(DATA / "test_prop.vnnlib", 5, 5), read_vnnlib(DATA / "test_prop_v2.vnnlib", 5, 5)
    assert _rows(a) == _rows(b) and len(b) == 1


def test_disjunction_exact_coefficients_and_strictness(tmp_path):
    pytest.importorskip("vnnlib")
    text = HEAD + """(assert (or (< (+ (* 2.0 Y[0]) (* -0.5 Y[2])) 0.1)
            (and (>= (- Y[1] Y[2]) 3.0) (== Y[0] (* 0.1 3.0)))))
"""
    (p,) = read_vnnlib(_write(tmp_path, text), 2, 3)
    assert _rows([p])[0][0] == [([0.0, -1.0], [1.0, 0.5])]
    rows = sorted(_rows([p])[0][1])
    assert rows == sorted([
        ([[2.0, 0.0, -0.5]], [0.1], [True]),
        ([[0.0, -1.0, 1.0], [1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]], [-3.0, 0.3, -0.3], [False, False, False]),
    ])  # 0.1 * 3.0 is exactly 3/10: 0.3, not 0.30000000000000004


def test_input_disjunction_gives_two_boxes_and_derived_bounds(tmp_path):
    pytest.importorskip("vnnlib")
    text = """(vnnlib-version <2.0>)
(declare-network n (declare-input X float64 [1, 2]) (declare-output Y float64 []))
(assert (or (and (>= (* 2.0 X[0, 0]) 0.0) (<= (* 2.0 X[0, 0]) 1.0))
            (and (<= (- X[0, 0]) -3.0) (<= X[0, 0] 4.0))))
(assert (and (>= X[0, 1] 0.0) (<= X[0, 1] 1.0)))
(assert (> Y 0.0))
"""
    (p,) = read_vnnlib(_write(tmp_path, text), 2, 1)
    assert [(b.lower.tolist(), b.upper.tolist()) for b in p.domain] == [([0.0, 0.0], [0.5, 1.0]), ([3.0, 0.0], [4.0, 1.0])]
    assert _rows([p])[0][1] == [([[-1.0]], [0.0], [True])]


@pytest.mark.parametrize("assertion, message", [
    ("(assert (<= (* Y[0] Y[1]) 1.0))", "non-linear"),
    ("(assert (<= (+ X[0] X[1]) 1.0))", "not a bound on one input"),
    ("(assert (<= X[0] Y[1]))", "not a bound on one input"),
    ("(assert (!= Y[0] 1.0))", "'!='"),
])
def test_refused(tmp_path, assertion, message):
    pytest.importorskip("vnnlib")
    path = _write(tmp_path, HEAD + assertion + "\n")
    with pytest.raises(PropertyError, match=message) as e:
        read_vnnlib(path, 2, 3)
    assert str(path) in str(e.value)


def test_parse_errors_and_sizes_name_the_file(tmp_path):
    pytest.importorskip("vnnlib")
    path = _write(tmp_path, HEAD + "(assert (<= Z[0] 1.0))\n")
    with pytest.raises(PropertyError, match=rf"{path}:7: "):
        read_vnnlib(path, 2, 3)
    path = _write(tmp_path, HEAD + "(assert (<= Y[0] 1.0))\n")
    with pytest.raises(PropertyError, match="declares 3 outputs but the model has 4"):
        read_vnnlib(path, 2, 4)
    path = _write(tmp_path, HEAD.replace("(<= X[1] 0.5)", "") + "(assert (<= Y[0] 1.0))\n")
    with pytest.raises(PropertyError, match="input 1 has no upper bound"):
        read_vnnlib(path, 2, 3)


def test_missing_package_says_how_to_install(monkeypatch):
    real = builtins.__import__

    def no_vnnlib(name, *args, **kwargs):
        if name == "vnnlib" or name.startswith("vnnlib."):
            raise ImportError("No module named 'vnnlib'")
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_vnnlib)
    with pytest.raises(PropertyError, match=r"pip install 'nnverify\[vnnlib\]'"):
        read_vnnlib(DATA / "test_prop_v2.vnnlib")
    assert len(read_vnnlib(DATA / "test_prop.vnnlib")) == 1  # 1.0 files never need it


@pytest.mark.parametrize("onnx, code", [("test_sat.onnx", 1), ("test_unsat.onnx", 0)])
def test_check_gives_the_same_verdict(onnx, code):
    pytest.importorskip("vnnlib")
    runner = CliRunner()
    outs = [runner.invoke(main, ["check", str(DATA / onnx), str(DATA / f), "-q"])
            for f in ("test_prop.vnnlib", "test_prop_v2.vnnlib")]
    assert [r.exit_code for r in outs] == [code, code], [r.output for r in outs]
