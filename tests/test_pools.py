"""Choosing what bounds the batches (nnverify.search.pools): the fork pool by default, Ray only when
asked for, and nothing imports Ray otherwise."""

import subprocess
import sys

import pytest
from click.testing import CliRunner
from helpers import DATA

import nnverify.search.pools as pools
from nnverify import VerifyOptions
from nnverify.cli.main import main
from nnverify.errors import OptionsError
from nnverify.search.parallel import ParallelBound
from nnverify.study import study

TINY = DATA.parent.parent / "examples" / "tiny"
MODEL, PROPS = TINY / "policy.onnx", TINY / "props.yaml"

NO_RAY = f"""
import sys
import nnverify, nnverify.study, nnverify.cli.main
net = nnverify.load_model({str(MODEL)!r})
prop = nnverify.load_properties({str(PROPS)!r}, net)[0]
nnverify.verify(net, prop, timeout=5, jobs=2)
nnverify.study.study([{str(MODEL)!r}], {str(PROPS)!r}, sys.argv[1], nnverify.VerifyOptions(timeout=5, jobs=1))
try:
    nnverify.VerifyOptions(executor="ray").validated()  # checks that Ray is there, without importing it
except nnverify.NNVerifyError:
    pass
assert "ray" not in sys.modules, "ray was imported"
"""


def test_nothing_imports_ray_without_it(tmp_path):
    run = subprocess.run([sys.executable, "-c", NO_RAY, str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr


def test_the_fork_pool_is_the_default():
    assert VerifyOptions().executor == "fork"
    assert isinstance(pools.bound_pool("fork", None, 3), ParallelBound)
    assert pools.bound_pool("fork", None, 3).jobs == 3


def test_an_unknown_executor_is_refused():
    with pytest.raises(OptionsError, match="unknown executor 'dask'"):
        VerifyOptions(executor="dask").validated()


def test_without_ray_installed_asking_for_it_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setattr(pools, "find_spec", lambda name: None)
    with pytest.raises(OptionsError, match=r"needs Ray, which is not installed: pip install 'nnverify\[ray\]'"):
        VerifyOptions(executor="ray").validated()
    with pytest.raises(OptionsError, match="--ray needs Ray"):
        study([MODEL], PROPS, tmp_path / "s", VerifyOptions(jobs=1), ray="local")
    r = CliRunner().invoke(main, ["study", str(MODEL), str(PROPS), "--out", str(tmp_path / "c"), "--ray"])
    assert r.exit_code == 2 and "needs Ray" in r.output


@pytest.mark.parametrize("address", ["auto", "local", "ray://head:10001", "10.0.0.7:6379"])
def test_cluster_addresses(address):
    assert pools.RAY_ADDRESS.match(address)


def test_a_bad_cluster_address_is_refused_before_anything_runs(tmp_path):
    r = CliRunner().invoke(main, ["study", str(MODEL), str(PROPS), "--out", str(tmp_path / "s"), "--ray", "model.onnx"])
    assert r.exit_code == 2 and "--ray model.onnx: expected auto, local, ray://HOST:PORT" in r.output
    assert not (tmp_path / "s").exists()


def test_check_with_a_bad_cluster_address_or_without_ray_is_one_line_and_exit_2(monkeypatch):
    r = CliRunner().invoke(main, ["check", str(MODEL), str(PROPS), "--ray", "model.onnx"])
    assert r.exit_code == 2 and r.output.count("\n") == 1, r.output
    assert r.output.startswith("error: --ray model.onnx: expected auto, local, ray://HOST:PORT or HOST:PORT")
    monkeypatch.setattr(pools, "find_spec", lambda name: None)
    r = CliRunner().invoke(main, ["check", str(MODEL), str(PROPS), "--ray"])  # bare: local
    assert r.exit_code == 2 and r.output.count("\n") == 1, r.output
    assert r.output.startswith("error: --ray needs Ray, which is not installed")


ONE_PROCESS = f"""
import sys
from nnverify.cli.main import main
try:
    main(["check", {str(DATA / "test_small.onnx")!r}, {str(DATA / "test_small.vnnlib")!r}, "--jobs", "1", "--quiet"])
except SystemExit:
    pass
late = [m for m in ("multiprocessing", "concurrent.futures", "yaml", "numpy.ma") if m in sys.modules]
assert not late, f"imported by a one-process check of a VNN-LIB file: {{late}}"
"""


def test_a_one_process_check_imports_no_pool_and_no_yaml():
    """The start-up of one `nnverify check` per instance (as VNN-COMP runs it): the fork pool's modules
    and the YAML reader are imported when they are used, not before."""
    run = subprocess.run([sys.executable, "-c", ONE_PROCESS], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
