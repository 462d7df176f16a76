"""The command line, through click's CliRunner: output, JSON report, exit codes, bad input."""

import json

import numpy as np
import pytest
from click.testing import CliRunner
from helpers import DATA, onnx_model
from onnx import helper

from nnverify.cli.main import main

PROPS = """
properties:
  - name: holds
    inputs: [[1, 2], [0, 0.5]]
    output: {greater: {output: 0, than: 1}}
  - name: fails_on_half
    inputs: [[0, 1], [0, 1]]
    output: {greater: {output: 0, than: 1}}
"""


@pytest.fixture
def files(tmp_path):
    W = np.eye(2, dtype=np.float32)
    model = onnx_model(tmp_path / "id.onnx", [helper.make_node("MatMul", ["x", "W"], ["y"])], {"W": W}, [1, 2])
    props = tmp_path / "props.yaml"
    props.write_text(PROPS)
    return tmp_path, str(model), str(props)


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def test_check_table_and_exit_code(files):
    _, model, props = files
    r = run("check", model, props, "--precision", "0.02", "--timeout", "20")
    assert r.exit_code == 1, r.output
    lines = r.output.splitlines()
    assert lines[0].split()[:2] == ["property", "status"]
    assert lines[1].split()[:3] == ["holds", "verified", "[0,"]
    assert lines[2].split()[:2] == ["fails_on_half", "violated"]
    assert "counterexample for fails_on_half: input [" in r.output
    assert "2 properties: 1 verified, 1 violated, 0 unknown" in r.output


def test_json_report(files):
    tmp, model, props = files
    out = tmp / "report.json"
    r = run("check", model, props, "--decide", "--json", out, "--quiet")
    assert r.exit_code == 1 and r.output == ""
    rep = json.loads(out.read_text())
    assert rep["method"] == "crown" and rep["options"]["decide"] is True
    a, b = rep["results"]
    assert a["status"] == "verified" and a["counterexample"] is None
    assert a["violation_rate"]["lower"] == 0 and a["violation_rate"]["upper"] == 0
    assert a["property"]["domain"] == [[[1.0, 2.0], [0.0, 0.5]]]
    assert a["property"]["unsafe"] == [[{"a": [1.0, -1.0], "b": 0.0}]]  # y0 - y1 <= 0 violates y0 > y1
    assert b["status"] == "violated"
    x, y = b["counterexample"]["input"], b["counterexample"]["output"]
    assert x[0] <= x[1] and np.allclose(x, y)
    assert set(b["violation_rate"]) >= {"lower", "upper", "estimate", "ci95"}


def test_check_reads_each_file_once_and_labels_the_report_with_the_paths(files, monkeypatch):
    import nnverify.cli.main as cli_main
    import nnverify.spec.yaml_file as yaml_file
    from nnverify.model import onnx_loader

    tmp, model, props = files
    calls, given = [], []
    real_yaml, real_onnx, real_check = yaml_file.load_yaml, onnx_loader.load_onnx, cli_main.check_file

    def count(name, real):
        def spy(*a, **k):
            calls.append(name)
            return real(*a, **k)
        return spy

    def check_file(net, properties, opts, **kw):
        given.append((type(net).__name__, type(properties).__name__, kw["model_name"], kw["properties_name"]))
        return real_check(net, properties, opts, **kw)

    monkeypatch.setattr(yaml_file, "load_yaml", count("yaml", real_yaml))
    monkeypatch.setattr(onnx_loader, "load_onnx", count("onnx", real_onnx))
    monkeypatch.setattr(cli_main, "check_file", check_file)
    out = tmp / "report.json"
    r = run("check", model, props, "--decide", "--json", out, "-q")
    assert r.exit_code == 1, r.output
    assert sorted(calls) == ["onnx", "yaml"]  # each file read once
    assert given == [("Network", "tuple", model, props)]
    rep = json.loads(out.read_text())
    assert rep["model"] == model and rep["properties_file"] == props


def test_check_file_labels(files):
    import nnverify

    _, model, props = files
    net = nnverify.load_model(model)
    loaded = nnverify.load_properties(props, net)
    opts = nnverify.VerifyOptions(decide=True)
    report = nnverify.check_file(net, loaded, opts, model_name="policy", properties_name="props")
    assert (report.model, report.properties_file) == ("policy", "props")
    assert [r.name for r in report.results] == ["holds", "fails_on_half"] and report.exit_code == 1
    report = nnverify.check_file(model, props, opts)  # paths: read here, and named by their paths
    assert (report.model, report.properties_file) == (model, props) and report.exit_code == 1
    report = nnverify.check_file(net, loaded[:1], opts)
    assert (report.model, report.properties_file) == ("Network", "tuple") and report.exit_code == 0


def _results(*pairs):
    from types import SimpleNamespace

    from nnverify import Status, StopReason

    return tuple(SimpleNamespace(status=Status(s), stop_reason=StopReason(w)) for s, w in pairs)


@pytest.mark.parametrize("pairs,interrupted,answer,code", [
    ((("verified", "decided"), ("verified", "decided")), False, "unsat", 0),
    ((("verified", "decided"), ("violated", "decided")), False, "sat", 1),
    ((("unknown", "timeout"), ("violated", "decided")), False, "sat", 1),
    ((("verified", "decided"), ("unknown", "timeout")), False, "timeout", 3),
    ((("verified", "decided"), ("unknown", "max_boxes")), False, "unknown", 3),
    ((("verified", "decided"),), True, "unknown", 3),  # interrupted: the later properties were not checked
    ((), False, "unknown", 0),
])
def test_the_vnncomp_answer_and_the_exit_code(pairs, interrupted, answer, code):
    from nnverify import Report, VerifyOptions
    from nnverify.report import vnncomp

    results = _results(*pairs)
    report = Report("m", "p", VerifyOptions(), results, interrupted)
    assert vnncomp.answer(results, interrupted) == answer and report.exit_code == code
    if answer != "sat":
        assert vnncomp.result_text(report) == answer + "\n"


def test_all_verified_exits_0_and_unknown_exits_3():
    r = run("check", DATA / "test_small.onnx", DATA / "test_small.vnnlib")
    assert r.exit_code == 0, r.output
    r = run("check", DATA / "test_unsat.onnx", DATA / "test_prop.vnnlib", "--method", "interval", "--max-boxes", "5")
    assert r.exit_code == 3, r.output
    assert "unknown" in r.output and "--max-boxes reached" in r.output


def test_info():
    r = run("info", DATA / "test_sat.onnx")
    assert r.exit_code == 0 and "parameters: 13305" in r.output and "input: input shape [1, 1, 1, 5]" in r.output


def bad_cases(tmp):
    model = str(DATA / "test_small.onnx")
    notonnx = tmp / "x.onnx"
    notonnx.write_text("garbage")
    softplus = onnx_model(tmp / "softplus.onnx", [helper.make_node("Softplus", ["x"], ["y"])], {}, [1, 1])
    cases = {
        "missing model": (tmp / "none.onnx", DATA / "test_small.vnnlib", "no such file"),
        "not onnx": (notonnx, DATA / "test_small.vnnlib", "not a readable ONNX model"),
        "unsupported op": (softplus, DATA / "test_small.vnnlib", "unsupported operator Softplus"),
        "dimension mismatch": (model, DATA / "test_prop.vnnlib", "declares 5 inputs but the model takes 1"),
        "missing props": (model, tmp / "none.yaml", "no such file"),
        "wrong suffix": (model, DATA / "ground_truth.csv", "expected a .yaml, .yml, .vnnlib or .vnnlib.gz"),
    }
    yaml_cases = {
        "lo > hi": ("[{name: a, inputs: [[1, 0]], output: {range: {output: 0, max: 1}}}]", "above upper bound"),
        "nan bound": ("[{name: a, inputs: [[0, .nan]], output: {range: {output: 0, max: 1}}}]", "finite"),
        "inf bound": ("[{name: a, inputs: [[0, .inf]], output: {range: {output: 0, max: 1}}}]", "finite"),
        "output index": ("[{name: a, inputs: [[0, 1]], output: {range: {output: 3, max: 1}}}]", "out of range"),
        "empty list": ("properties: []", "no properties"),
        "malformed yaml": ("properties: [{name: a", "not valid YAML"),
        "unknown key": ("[{name: a, inputs: [[0, 1]], outptu: {argmax: 0}}]", "did you mean 'output'"),
    }
    for name, (text, msg) in yaml_cases.items():
        path = tmp / f"{name.replace(' ', '_').replace('>', 'gt')}.yaml"
        path.write_text(text)
        cases[name] = (model, path, msg)
    bad_vnn = tmp / "bad.vnnlib"
    bad_vnn.write_text("(declare-const X_0 Real)\n(assert (<= X_0 1)")
    cases["malformed vnnlib"] = (model, bad_vnn, "unbalanced")
    return cases


def test_bad_input_gives_one_line_and_exit_2(tmp_path):
    for name, (model, props, message) in bad_cases(tmp_path).items():
        r = run("check", model, props)
        assert r.exit_code == 2, (name, r.output)
        assert message in r.output, (name, r.output)
        assert "Traceback" not in r.output, name
        assert len(r.output.strip().splitlines()) == 1, (name, r.output)
        assert r.output.startswith("error: ")


def test_bad_options_exit_2(files):
    _, model, props = files
    assert run("check", model, props, "--timeout", "-1").exit_code == 2
    assert run("check", model, props, "--method", "nope").exit_code == 2
    assert run("check", model, props, "--precision", "2").exit_code == 2


def _read_vnncomp(path):
    text = path.read_text()
    first, _, rest = text.partition("\n")
    values = {}
    for token in rest.replace("(", " ").replace(")", " \n").splitlines():
        parts = token.split()
        if len(parts) == 2:
            values[parts[0]] = float(parts[1])
    return first, values


def test_vnncomp_result_sat_unsat_and_timeout(tmp_path):
    import nnverify

    out = tmp_path / "r.txt"
    r = run("check", DATA / "test_sat.onnx", DATA / "test_prop.vnnlib", "--vnncomp-result", out, "-q")
    assert r.exit_code == 1
    first, values = _read_vnncomp(out)
    assert first == "sat"
    x = np.array([values[f"X_{i}"] for i in range(5)])
    net = nnverify.load_model(DATA / "test_sat.onnx")
    prop = nnverify.load_properties(DATA / "test_prop.vnnlib", net)[0]
    assert prop.violates(net(x[None, :]))[0]  # the written counterexample is one
    assert np.allclose([values[f"Y_{j}"] for j in range(5)], net(x[None, :])[0])
    r = run("check", DATA / "test_unsat.onnx", DATA / "test_prop.vnnlib", "--vnncomp-result", out, "-q")
    assert r.exit_code == 0 and out.read_text() == "unsat\n"
    r = run("check", DATA / "test_unsat.onnx", DATA / "test_prop.vnnlib", "--vnncomp-result", out, "-q",
            "--method", "interval", "--timeout", "0.05")
    assert r.exit_code == 3 and out.read_text() == "timeout\n"
    r = run("check", DATA / "test_unsat.onnx", DATA / "test_prop.vnnlib", "--vnncomp-result", out, "-q",
            "--method", "interval", "--max-boxes", "10")
    assert r.exit_code == 3 and out.read_text() == "unknown\n"


def test_complete_flag_reports_the_exact_volume(tmp_path):
    out = tmp_path / "r.json"
    r = run("check", DATA / "test_unsat.onnx", DATA / "test_prop.vnnlib", "--complete", "--max-depth", "10",
            "--method", "linear", "--decide", "--json", out, "-q")
    assert r.exit_code == 0, r.output
    rep = json.loads(out.read_text())
    assert rep["options"]["complete"] is True
    vol = rep["results"][0]["volumes"]
    assert vol["exact_boxes"] > 0 and 0 < vol["exact_safe"] <= vol["safe"]


def test_a_bracket_left_open_by_a_budget_says_what_more_boxes_would_buy(files):
    """Whole boxes (interval) on the identity's diagonal: the gap halves when the boxes double."""
    _, model, props = files
    r = run("check", model, props, "--method", "interval", "--max-boxes", "60000", "--precision", "0",
            "--timeout", "600")
    note = [line for line in r.output.splitlines() if line.startswith("note: fails_on_half")]
    assert len(note) == 1 and "--max-boxes reached; the gap fell like boxes^-" in note[0], r.output
    order = float(note[0].split("boxes^-")[1].split(":")[0])
    assert 0.8 <= order <= 1.1 and "halving it would take about" in note[0]
