"""The CLI's exit-code contract under bad input, bugs, interrupts and signals.

0 verified, 1 violated and nothing else, 2 bad input (one ``error:`` line), 3 unknown, 4 internal error,
130 interrupted before any result.
"""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from helpers import DATA, onnx_model
from onnx import helper

from nnverify.cli.main import main

MODEL = str(DATA / "test_small.onnx")
VNN = str(DATA / "test_small.vnnlib")  # verified on test_small.onnx
ROOT = Path(__file__).resolve().parents[1]


def cli(*args, **kw):
    """The CLI in a fresh process (``python -m nnverify.cli.main``, as the console script runs it)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return [sys.executable, "-m", "nnverify.cli.main", *map(str, args)], dict(env=env, **kw)


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def one_error_line(r, code=2, prefix="error: "):
    assert r.exit_code == code, (r.exit_code, r.output)
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(prefix), r.output
    assert "Traceback" not in r.output and "Usage:" not in r.output
    return lines[0]


# ---- A: exit code 1 means violated; bugs are 4, interrupts 130, usage errors 2 on one line ----


def test_an_internal_error_exits_4_on_one_line_and_debug_shows_the_traceback(monkeypatch):
    def boom(*a, **k):
        raise ValueError("a bug")

    monkeypatch.setattr("nnverify.load_model", boom)
    line = one_error_line(run("check", MODEL, VNN), 4, "internal error: ")
    assert line == "internal error: ValueError: a bug (please report; --debug shows the traceback)"
    r = run("--debug", "check", MODEL, VNN)
    assert r.exit_code == 4 and "Traceback" in r.output and "raise ValueError" in r.output


def test_ctrl_c_while_loading_exits_130(monkeypatch):
    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr("nnverify.load_model", interrupted)
    assert one_error_line(run("check", MODEL, VNN), 130, "interrupted") == "interrupted"


def test_ctrl_c_between_properties_keeps_the_results(monkeypatch, tmp_path):
    check_module = sys.modules["nnverify.report.run"]
    real, calls = check_module.verify, []

    def verify(*a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(check_module, "verify", verify)
    props = tmp_path / "p.yaml"
    props.write_text("[{name: a, inputs: [[-1, 1]], output: {range: {output: 0, max: 100}}},\n"
                     " {name: b, inputs: [[-1, 1]], output: {range: {output: 0, max: 100}}}]")
    r = run("check", MODEL, props)
    assert r.exit_code == 3, r.output
    assert "1 properties: 1 verified, 0 violated, 0 unknown (interrupted" in r.output


def test_a_closed_stdout_exits_141(monkeypatch):
    def closed(*a, **k):
        raise BrokenPipeError(32, "Broken pipe")

    monkeypatch.setattr("nnverify.load_model", closed)
    r = run("check", MODEL, VNN)
    assert r.exit_code == 141 and r.output == "", r.output


@pytest.mark.parametrize("args,message", [
    (["check", MODEL, VNN, "--bogus"], "No such option"),
    (["check", MODEL, VNN, "--timeout", "0"], "'--timeout': 0.0 is not in the range x>0"),
    (["check", MODEL, VNN, "--max-depth", "-1"], "'--max-depth': -1 is not in the range x>=0"),
    (["check", MODEL, VNN, "--precision", "2"], "'--precision': 2.0 is not in the range 0<=x<=1"),
    (["check", MODEL], "Missing argument 'PROPS'"),
    (["check", "/", VNN], "is a directory"),
    (["check", MODEL, VNN, "--json", "/"], "is a directory"),
    (["check", MODEL, VNN, "--method", "nope"], "'nope' is not one of"),
    (["check", MODEL, VNN, "--seed", "-1"], "-1 is not in the range x>=0"),
    (["check", MODEL, VNN, "--jobs", "0"], "0 is not in the range x>=1"),
    (["nope"], "No such command 'nope'"),
])
def test_usage_errors_are_one_error_line(args, message):
    line = one_error_line(run(*args))
    assert message in line and "--help" in line, line


def test_bad_property_files_that_used_to_crash(tmp_path):
    cases = {
        "latin1.yaml": (b"[{name: caf\xe9, inputs: [[0, 1]], output: {range: {output: 0, max: 1}}}]", "not UTF-8"),
        "among.yaml": (b"[{name: a, inputs: [[0, 1]], output: {argmax: {output: 0, among: 5}}}]", "'among'"),
        "key.yaml": (b"[{name: a, inputs: [[0, 1]], output: {[1, 2]: 3}}]", "a mapping key must be"),
        "deep.yaml": (("[{name: a, inputs: [[0, 1]], output: " + "{all: [" * 200 + "{range: {output: 0, max: 1}}"
                       + "]}" * 200 + "}]").encode(), "nested more than"),
        "deep.vnnlib": (("(declare-const X_0 Real)(declare-const Y_0 Real)(assert (>= X_0 0))(assert (<= X_0 1))"
                         "(assert " + "(and " * 5000 + "(<= Y_0 1)" + ")" * 5001).encode(), "nested more than"),
    }
    for name, (text, message) in cases.items():
        path = tmp_path / name
        path.write_bytes(text)
        line = one_error_line(run("check", MODEL, path))
        assert str(path) in line and message in line, line


def test_property_errors_found_by_the_search_name_the_file(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text("[{name: a, boxes: [[[0, 0], [0, 1]], [[0, 1], [0, 0]]], output: {greater: {output: 0, than: 1}}}]")
    model = onnx_model(tmp_path / "id.onnx", [helper.make_node("MatMul", ["x", "W"], ["y"])],
                       {"W": np.eye(2, dtype=np.float32)}, [1, 2])
    r = run("check", model, path)
    line = r.output.strip().splitlines()[-1]  # after the table's header
    assert r.exit_code == 2 and "Traceback" not in r.output
    assert line.startswith(f"error: {path}: property 'a': ") and "fix different inputs" in line, line


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads files whatever their mode")
def test_unreadable_property_file(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text("[]")
    path.chmod(0)
    assert "cannot read the file (Permission denied)" in one_error_line(run("check", MODEL, path))


# ---- C: output paths are checked before the run ----


def test_output_paths_are_checked_before_the_run(tmp_path, monkeypatch):
    def never(*a, **k):
        raise AssertionError("the run started")

    monkeypatch.setattr("nnverify.cli.main.check_file", never)
    for flag in ("--json", "--vnncomp-result"):
        line = one_error_line(run("check", MODEL, VNN, flag, tmp_path / "no" / "such" / "dir.json"))
        assert line.startswith(f"error: {flag} ") and "cannot write here (No such file or directory)" in line
    existing = tmp_path / "report.json"
    existing.write_text("keep me")
    r = run("check", MODEL, tmp_path / "missing.yaml", "--json", existing)
    assert r.exit_code == 2 and existing.read_text() == "keep me"  # checked, not truncated
    assert not (tmp_path / "new.json").exists()
    one_error_line(run("check", MODEL, tmp_path / "missing.yaml", "--json", tmp_path / "new.json"))
    assert not (tmp_path / "new.json").exists()  # the check leaves nothing behind


def test_map_output_is_checked_before_the_map(tmp_path, monkeypatch):
    def never(*a, **k):
        raise AssertionError("the map was computed")

    monkeypatch.setattr("nnverify.report.maps.violation_map", never)
    props = DATA.parent.parent / "examples" / "tiny" / "props.yaml"
    model = props.parent / "policy.onnx"
    line = one_error_line(run("map", model, props, "--x", "0", "--y", "1", "-o", tmp_path / "a.xyz"))
    assert "expected a .png, .pdf, .svg file, got '.xyz'" in line
    line = one_error_line(run("map", model, props, "--x", "0", "--y", "1", "-o", tmp_path / "no" / "a.png"))
    assert "--image" in line and "cannot write here" in line


def test_jobs_above_the_core_count_are_capped_with_a_warning(monkeypatch):
    import nnverify.cli.main as cli_main

    real, seen = cli_main.check_file, []

    def spy(net, props, opts, **kw):
        seen.append(opts.jobs)
        return real(net, props, opts, **kw)

    monkeypatch.setattr(cli_main, "check_file", spy)
    r = run("check", MODEL, VNN, "--jobs", "100000")
    assert r.exit_code == 0, r.output
    cores = len(os.sched_getaffinity(0))
    assert f"warning: --jobs 100000 is more than the {cores} cores this process may run on; using {cores}" in r.output
    assert seen == [cores]


def test_help_and_version_exit_0():
    assert run("--help").exit_code == 0 and run("check", "--help").exit_code == 0
    r = run("--version")
    assert r.exit_code == 0 and "nnverify" in r.output


# ---- B: SIGTERM, and worker processes; C: the HiGHS banner (subprocesses) ----


def _children(pid):
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def _alive(pid):
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


LINUX_2 = pytest.mark.skipif(not sys.platform.startswith("linux") or len(os.sched_getaffinity(0)) < 2,
                             reason="forked workers and /proc: Linux with two cores")


@pytest.fixture
def slow_run(tmp_path):
    """``nnverify check --jobs 2`` on a wide random ReLU network, started once its workers are forked:
    (process, worker pids). Whatever happens, nothing it started is left running."""
    rng = np.random.default_rng(0)
    sizes = [5, 256, 256, 256, 3]
    nodes, inits, x = [], {}, "x"
    for k, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        inits[f"W{k}"] = (rng.normal(size=(a, b)) / np.sqrt(a)).astype(np.float32)
        inits[f"b{k}"] = rng.normal(size=b).astype(np.float32) * 0.1
        last = k == len(sizes) - 2
        nodes.append(helper.make_node("Gemm", [x, f"W{k}", f"b{k}"], ["y" if last else f"z{k}"]))
        if not last:
            nodes.append(helper.make_node("Relu", [f"z{k}"], [f"h{k}"]))
        x = f"h{k}"
    model = onnx_model(tmp_path / "wide.onnx", nodes, inits, [1, 5])
    props = tmp_path / "p.yaml"
    props.write_text("[{name: slow, inputs: {default: [-1, 1]}, output: {greater: {output: 0, than: 1}}},\n"
                     " {name: never_reached, inputs: {default: [-1, 1]}, output: {greater: {output: 0, than: 1}}}]")
    args, kw = cli("check", model, props, "--jobs", "2", "--precision", "0", "--timeout", "60", "--method", "interval",
                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    proc = subprocess.Popen(args, **kw)
    workers = []
    try:
        deadline = time.monotonic() + 30
        while not workers and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.2)
            workers = _children(proc.pid)
        assert workers, "no worker was forked"
        time.sleep(1.0)
        yield proc, workers
    finally:
        for pid in [proc.pid] + workers:
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)
        proc.wait()


def _reaped(workers, seconds=10):
    deadline = time.monotonic() + seconds
    while any(_alive(p) for p in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    return not any(_alive(p) for p in workers)


@LINUX_2
def test_sigterm_prints_the_partial_result_and_leaves_no_worker(slow_run):
    proc, workers = slow_run
    proc.send_signal(signal.SIGTERM)  # to the CLI alone, not its process group
    out, err = proc.communicate(timeout=30)
    assert proc.returncode in (1, 3), (proc.returncode, out, err)  # 1 only with a confirmed counterexample
    table = out.split("properties:")[0]
    assert "\nslow " in table and "never_reached" not in table, out
    assert "(interrupted: the last result is partial" in out, out
    assert err == "", err
    assert _reaped(workers), "a worker outlived the CLI"


@LINUX_2
def test_workers_die_with_a_killed_cli(slow_run):
    proc, workers = slow_run
    proc.kill()  # SIGKILL: no handler runs, the workers must notice by themselves
    proc.wait()
    assert _reaped(workers), "a worker outlived the CLI"


def test_quiet_complete_prints_nothing():
    args, kw = cli("check", DATA / "test_unsat.onnx", DATA / "test_prop.vnnlib", "--complete", "--max-depth", "10",
                   "--method", "linear", "--decide", "-q", capture_output=True, text=True, timeout=120)
    r = subprocess.run(args, **kw)
    assert r.returncode == 0, r
    assert r.stdout == "" and r.stderr == "", (r.stdout, r.stderr)


def test_an_output_may_not_be_an_input_or_the_other_output(tmp_path):
    props = tmp_path / "p.vnnlib"
    props.write_text(Path(VNN).read_text())
    line = one_error_line(run("check", MODEL, props, "--json", props))
    assert "it is an input of this run" in line and props.read_text() == Path(VNN).read_text()
    line = one_error_line(run("check", MODEL, VNN, "--json", tmp_path / "o", "--vnncomp-result", tmp_path / "o"))
    assert "also the path of --json" in line


def test_map_over_a_fixed_input_is_refused(tmp_path):
    line = one_error_line(run("map", ROOT / "examples/tiny/policy.onnx", ROOT / "examples/tiny/props.yaml",
                              "--x", "0", "--y", "2", "-o", tmp_path / "m.png"))
    assert "fixes input 2" in line
