"""The loader's light view of onnx (nnverify.model.onnx_proto): the same values as the onnx package
gives, the same networks, and a package that still imports whole afterwards."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
import pytest
from helpers import DATA, onnx_model
from onnx import TensorProto, helper, numpy_helper

from nnverify.model.onnx_proto import Api

API = Api(onnx.onnx_ml_pb2, onnx.onnx_cpp2py_export, onnx)
ROOT = Path(__file__).resolve().parents[1]

DTYPES = [np.float32, np.float64, np.float16, np.int64, np.int32, np.int16, np.int8, np.uint8, np.uint16,
          np.uint32, np.uint64, np.bool_]


@pytest.mark.parametrize("dtype", DTYPES, ids=lambda d: np.dtype(d).name)
@pytest.mark.parametrize("shape", [(), (0,), (3,), (2, 3, 1)], ids=str)
def test_to_array_matches_numpy_helper(dtype, shape, rng):
    a = (rng.normal(size=shape) * 50).astype(dtype)
    raw = numpy_helper.from_array(a, "t")  # raw_data
    typed = helper.make_tensor("t", helper.np_dtype_to_tensor_dtype(np.dtype(dtype)), list(shape),
                               a.reshape(-1).tolist() if dtype is not np.float16 else a.reshape(-1).astype(np.float32))
    for t in (raw, typed):
        want = numpy_helper.to_array(t)
        got = API.to_array(t)
        assert got.dtype == want.dtype and got.shape == want.shape
        assert np.array_equal(got, want, equal_nan=True)


def test_other_element_types_go_to_the_package():
    t = helper.make_tensor("t", TensorProto.BFLOAT16, [2], [1.0, -2.5])
    assert np.array_equal(API.to_array(t).astype(np.float32), numpy_helper.to_array(t).astype(np.float32))


def test_attribute_values_match_helper():
    node = helper.make_node("Foo", ["x"], ["y"], f=1.5, i=3, s="abc", fs=[1.0, 2.0], ints=[4, 5],
                            strs=["a", "b"], t=numpy_helper.from_array(np.ones(2, np.float32)))
    for a in node.attribute:
        want, got = helper.get_attribute_value(a), API.attribute_value(a)
        assert type(got) is type(want) and str(got) == str(want)


def test_opset_version_is_the_packages():
    assert API.opset_version() == onnx.defs.onnx_opset_version()


def test_external_data_is_read_through_the_package(tmp_path):
    w = np.arange(12, dtype=np.float32).reshape(3, 4) / 7
    path = onnx_model(tmp_path / "m.onnx", [helper.make_node("MatMul", ["x", "W"], ["y"])], {"W": w}, [1, 3])
    model = onnx.load(str(path))
    onnx.save(model, str(path), save_as_external_data=True, all_tensors_to_one_file=True, location="w.bin",
              size_threshold=0)
    assert API.to_array(API.load(path).graph.initializer[0]).tolist() == w.tolist()


_FRESH = r"""
import json, sys
import numpy as np
import nnverify
from nnverify.model import onnx_proto
paths = sys.argv[1:]
light = [nnverify.load_model(p) for p in paths]
out = {"onnx_imported": "onnx" in sys.modules, "ml_dtypes": "ml_dtypes" in sys.modules}
import onnx
out["same_class"] = onnx.ModelProto is sys.modules["onnx.onnx_ml_pb2"].ModelProto
out["attached"] = onnx.onnx_ml_pb2 is sys.modules["onnx.onnx_ml_pb2"]
onnx.checker.check_model(onnx.load(paths[0]))
onnx_proto._API = None  # the whole package now
full = [nnverify.load_model(p) for p in paths]
out["same"] = all(
    len(a.layers) == len(b.layers) and a.input_shape == b.input_shape and all(
        type(x) is type(y) and all(np.array_equal(getattr(x, k), getattr(y, k)) for k in ("W", "b", "w_err", "b_err")
                                   if hasattr(x, k)) for x, y in zip(a.layers, b.layers))
    for a, b in zip(light, full))
print(json.dumps(out))
"""


def test_a_fresh_process_loads_without_the_package_and_gets_the_same_networks():
    paths = [str(p) for p in sorted(DATA.glob("*.onnx"))]
    paths += [str(p) for p in sorted((ROOT / "examples" / "retraction" / "results" / "policies").glob("*.onnx"))][:2]
    got = subprocess.run([sys.executable, "-c", _FRESH, *paths], capture_output=True, text=True, cwd=ROOT, check=True)
    out = json.loads(got.stdout.strip().splitlines()[-1])
    assert out == {"onnx_imported": False, "ml_dtypes": False, "same_class": True, "attached": True, "same": True}
