"""The VNN-COMP scripts of vnncomp/ follow the competition's calling convention on bundled instances."""

import gzip
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import DATA

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = ROOT / "vnncomp"
NNVERIFY = Path(sys.executable).parent / "nnverify"
pytestmark = pytest.mark.skipif(not NNVERIFY.exists() or shutil.which("bash") is None,
                                reason="needs the nnverify console script and bash")


def _run(*args):
    env = {**os.environ, "NNVERIFY": str(NNVERIFY), "NNVERIFY_KEEP_OTHERS": "1"}
    return subprocess.run(["bash", *map(str, args)], capture_output=True, text=True, env=env, timeout=120)


@pytest.mark.parametrize("onnx, expected", [("test_sat.onnx", "sat"), ("test_unsat.onnx", "unsat")])
def test_prepare_and_run_write_the_answer(tmp_path, onnx, expected):
    model = DATA / onnx
    prop = DATA / "test_prop.vnnlib"
    assert _run(SCRIPTS / "prepare_instance.sh", "v1", "test", model, prop).returncode == 0
    result = tmp_path / "out.txt"
    r = _run(SCRIPTS / "run_instance.sh", "v1", "test", model, prop, result, 30)
    assert r.returncode == 0, r.stderr
    assert result.read_text().split()[0] == expected


def test_compressed_models_are_unpacked_and_bad_versions_refused(tmp_path):
    packed = tmp_path / "test_sat.onnx.gz"
    packed.write_bytes(gzip.compress((DATA / "test_sat.onnx").read_bytes()))
    vnnlib = tmp_path / "test_prop.vnnlib.gz"
    vnnlib.write_bytes(gzip.compress((DATA / "test_prop.vnnlib").read_bytes()))
    result = tmp_path / "out.txt"
    r = _run(SCRIPTS / "run_instance.sh", "v1", "test", packed, vnnlib, result, 30)
    assert r.returncode == 0 and result.read_text().split()[0] == "sat", r.stderr
    assert _run(SCRIPTS / "prepare_instance.sh", "v2", "test", packed, vnnlib).returncode != 0
