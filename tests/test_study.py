"""Studies (nnverify.study, `nnverify study`): one stored result per pair, a rerun that computes only
what is missing, errors and interruptions reported, never dropped."""

import json
from dataclasses import replace

import pytest
from click.testing import CliRunner
from helpers import DATA

import nnverify.study as study_mod
from nnverify import VerifyOptions
from nnverify.cli.main import main
from nnverify.report.result import StopReason
from nnverify.study import study

TINY = DATA.parent.parent / "examples" / "tiny"
MODEL, PROPS = TINY / "policy.onnx", TINY / "props.yaml"
OPTS = VerifyOptions(timeout=10, jobs=1)


def test_a_rerun_computes_nothing_that_is_done(tmp_path, monkeypatch):
    first = study([MODEL], PROPS, tmp_path, OPTS)
    assert first.computed == 3 and [e.status for e in first.entries] == ["violated", "verified", "verified"]
    assert len(list((tmp_path / "results").glob("*.json"))) == 3

    def never(*a, **k):
        raise AssertionError("a finished pair was computed again")

    monkeypatch.setattr(study_mod, "verify", never)
    again = study([MODEL, str(MODEL)], PROPS, tmp_path, replace(OPTS, jobs=2))  # jobs do not change a result
    assert again.computed == 0 and [e.result for e in again.entries] == [e.result for e in first.entries]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert [p["status"] for p in summary["pairs"]] == ["violated", "verified", "verified"]
    assert "right_wall_never_right" in (tmp_path / "summary.md").read_text()
    assert (tmp_path / "summary.csv").read_text().startswith("model,")


def test_other_options_compute_again(tmp_path):
    study([MODEL], PROPS, tmp_path, OPTS)
    assert study([MODEL], PROPS, tmp_path, replace(OPTS, timeout=20)).computed == 3
    assert study([MODEL], PROPS, tmp_path, OPTS, resume=False).computed == 3


def test_errors_are_reported_and_retried(tmp_path):
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not onnx")
    r = study([bad, MODEL], PROPS, tmp_path / "s", OPTS)
    assert r.entries[0].status == "error" and "not a readable ONNX model" in r.entries[0].error
    assert [e.status for e in r.entries[1:]] == ["violated", "verified", "verified"]
    assert "error: " in (tmp_path / "s" / "summary.md").read_text()
    assert r.exit_code == 1


def test_an_interrupted_study_keeps_what_finished(tmp_path, monkeypatch):
    real = study_mod.verify
    calls = []

    def interrupt_second(net, prop, opts):
        calls.append(prop.name)
        result = real(net, prop, opts)
        return replace(result, stop_reason=StopReason.INTERRUPTED) if len(calls) == 2 else result

    monkeypatch.setattr(study_mod, "verify", interrupt_second)
    r = study([MODEL], PROPS, tmp_path, OPTS)
    assert r.interrupted and len(r.entries) == 1 and r.exit_code == 1  # the first pair is violated
    assert len(list((tmp_path / "results").glob("*.json"))) == 1  # the interrupted one is not stored
    monkeypatch.setattr(study_mod, "verify", real)
    rest = study([MODEL], PROPS, tmp_path, OPTS)
    assert rest.computed == 2 and not rest.interrupted


def test_the_cli(tmp_path):
    out = tmp_path / "s"
    r = CliRunner().invoke(main, ["study", str(MODEL), str(PROPS), "--out", str(out), "--jobs", "1"])
    assert r.exit_code == 1 and "3 pairs, 3 computed now" in r.output
    r = CliRunner().invoke(main, ["study", str(MODEL), str(PROPS), "--out", str(out), "--jobs", "1"])
    assert r.exit_code == 1 and "3 pairs, 0 computed now" in r.output and "(stored)" in r.output
    r = CliRunner().invoke(main, ["study", str(PROPS), "--out", str(out)])
    assert r.exit_code == 2 and "at least one model" in r.output


@pytest.mark.parametrize("flag", ["--resume", "--no-resume"])
def test_resume_flags_parse(tmp_path, flag):
    r = CliRunner().invoke(main, ["study", str(MODEL), str(PROPS), "--out", str(tmp_path), "--jobs", "1", flag, "-q"])
    assert r.exit_code == 1 and r.output == ""
