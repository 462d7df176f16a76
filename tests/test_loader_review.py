"""Review of the loaders (onnx_proto, the ONNX loader's output choice / pruning / static shapes /
Constant / Cast / Expand, the torch and SB3 paths, the VecNormalize layer) and of the exact tie
confirmation on folded properties (Falsifier.violates_folded).

Tests that pin a bug the review found carry a comment naming it; each failed on the reviewed code
(fbfa10d) and passes since the fixes of b545666."""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from fractions import Fraction
from pathlib import Path

import numpy as np
import onnx
import pytest
from helpers import DATA, reference_output
from onnx import AttributeProto, TensorProto, helper, numpy_helper

import nnverify
from nnverify.errors import ModelError
from nnverify.model.network import Dense, Network, Sigmoid, Tanh
from nnverify.model.normalize import with_normalization
from nnverify.model.onnx_proto import Api

mp = pytest.importorskip("mpmath")
API = Api(onnx.onnx_ml_pb2, onnx.onnx_cpp2py_export, onnx)
ROOT = Path(__file__).resolve().parents[1]


def _save(path, nodes, inits, in_shape, value_info=(), opset=13):
    g = helper.make_graph(nodes, "g", [helper.make_tensor_value_info("x", TensorProto.FLOAT, list(in_shape))],
                          [helper.make_tensor_value_info("y", TensorProto.FLOAT, None)],
                          [numpy_helper.from_array(np.asarray(v), k) for k, v in inits.items()],
                          value_info=list(value_info))
    onnx.save(helper.make_model(g, opset_imports=[helper.make_opsetid("", opset)]), str(path))
    return path


# ---------------------------------------------------------------- onnx_proto: what held

def _typed(dt, dims, field, values):
    t = TensorProto()
    t.name, t.data_type = "t", dt
    t.dims.extend(dims)
    getattr(t, field).extend(values)
    return t


def _raw(dt, dims, data: bytes):
    t = TensorProto()
    t.name, t.data_type, t.raw_data = "t", dt, data
    t.dims.extend(dims)
    return t


EDGE_TENSORS = {
    "f16 NaN payload, -0, -inf": _typed(10, [3], "int32_data", [0x7E01, 0x8000, 0xFC00]),
    "f16 sign-extended patterns": _typed(10, [2], "int32_data", [-16384, 15360]),
    "int16 as uint16 pattern": _typed(5, [2], "int32_data", [65531, 3]),
    "uint16 stored -1": _typed(4, [1], "int32_data", [-1]),
    "int8 stored 200": _typed(3, [2], "int32_data", [200, -3]),
    "uint8 stored 300": _typed(2, [1], "int32_data", [300]),
    "f32 NaN, -0": _typed(1, [2], "float_data", [float("nan"), -0.0]),
    "f64 subnormal": _typed(11, [1], "double_data", [5e-324]),
    "uint32 beyond 32 bits": _typed(12, [1], "uint64_data", [2**32 + 5]),
    "uint64 max": _typed(13, [1], "uint64_data", [2**64 - 1]),
    "int32 min": _typed(6, [1], "int32_data", [-(2**31)]),
    "empty int64": _typed(7, [2, 0], "int64_data", []),
    "scalar": _typed(1, [], "float_data", [2.5]),
    "f16 raw": _raw(10, [2], np.array([1.5, -2], "<f2").tobytes()),
    "bool raw": _raw(9, [3], bytes([0, 1, 1])),
    "empty raw": _raw(1, [0], b""),
    "int64 raw, big": _raw(7, [1], np.array([2**62 + 1], "<i8").tobytes()),
    "bfloat16 (to the package)": _typed(16, [1], "int32_data", [0x3F80]),
}


@pytest.mark.parametrize("name", list(EDGE_TENSORS))
def test_to_array_edge_storage_matches_numpy_helper_bitwise(name):
    t = EDGE_TENSORS[name]
    want, got = numpy_helper.to_array(t), API.to_array(t)
    assert got.dtype == want.dtype and got.shape == want.shape
    if got.dtype.kind == "b":
        assert np.array_equal(got, want)
    else:
        assert got.tobytes() == want.tobytes()


def test_raw_and_typed_both_set_reads_raw_as_the_package_does():
    t = _typed(1, [2], "float_data", [7.0, 8.0])
    t.raw_data = np.array([1, 2], "<f4").tobytes()
    assert API.to_array(t).tolist() == numpy_helper.to_array(t).tolist() == [1.0, 2.0]


def test_malformed_sizes_are_refused_not_misread():
    for t in (_typed(1, [2], "float_data", [1.0]), _raw(1, [3], b"\0" * 7)):
        with pytest.raises(ValueError):
            API.to_array(t)


def test_attribute_value_matches_helper_for_every_type():
    g = helper.make_graph([], "sub", [], [])
    node = helper.make_node("Foo", ["x"], ["y"], f=1.5, i=-3, s=b"\xff", fs=[1.0, 2.0], ints=[4, -5], strs=["a", "b"],
                            t=numpy_helper.from_array(np.ones(2, np.float32)), g=g, gs=[g, g],
                            ts=[numpy_helper.from_array(np.zeros(1, np.int64))])
    tp = AttributeProto(name="tp", type=AttributeProto.TYPE_PROTO)
    tp.tp.CopyFrom(helper.make_tensor_type_proto(TensorProto.FLOAT, [1]))
    undef = AttributeProto(name="u", type=AttributeProto.UNDEFINED)
    for a in [*node.attribute, tp, undef]:
        want, got = helper.get_attribute_value(a), API.attribute_value(a)
        assert type(got) is type(want) and str(got) == str(want)


# ---------------------------------------------------------------- onnx_proto: bugs

_PROBE = r"""
import importlib.util, sys
import nnverify
nnverify.load_model(sys.argv[1])
importlib.util.find_spec("onnx")   # a library probing whether onnx is installed (transformers does)
import onnx
print(hasattr(onnx, "onnx_ml_pb2") and hasattr(onnx, "onnx_cpp2py_export"))
"""


# review finding, fixed in b545666: a find_spec('onnx') probe consumes the one-shot _Reattach hook; the package
# then imports without onnx.onnx_ml_pb2 / onnx_cpp2py_export attributes
def test_a_find_spec_probe_does_not_disarm_the_reattach_hook():
    out = subprocess.run([sys.executable, "-c", _PROBE, str(DATA / "test_small.onnx")], capture_output=True,
                         text=True, cwd=ROOT, check=True)
    assert out.stdout.strip().splitlines()[-1] == "True"


_RACE = r"""
import sys, threading, json, time
from nnverify.model import onnx_proto
got = {}
def first():
    onnx_proto.api()
def second():
    end = time.time() + 10
    while time.time() < end:   # wait until the first thread's stand-in is in sys.modules
        m = sys.modules.get("onnx")
        if m is not None and getattr(m, "__file__", None) is None:
            got["api"] = onnx_proto.api()
            return
a, b = threading.Thread(target=first), threading.Thread(target=second)
b.start(); a.start(); a.join(); b.join()
print(json.dumps({"observed": "api" in got, "real_package": "api" in got and hasattr(got["api"].full(), "load")}))
"""


# review finding, fixed in b545666: api() is not locked; a second thread during the first light import builds an
# Api whose package is the empty stand-in (full().load, full().shape_inference fail; _static_shapes is then
# silently skipped)
def test_concurrent_first_calls_of_api_get_the_real_package():
    out = subprocess.run([sys.executable, "-c", _RACE], capture_output=True, text=True, cwd=ROOT, check=True,
                         timeout=120)
    got = json.loads(out.stdout.strip().splitlines()[-1])
    if not got["observed"]:
        pytest.skip("the light import was too quick to observe the stand-in")
    assert got["real_package"]


# review finding, fixed in b545666: check_schema lets attribute_value's ValueError escape (not a ModelError,
# node not named)
def test_a_reference_attribute_is_a_model_error_naming_the_node(tmp_path):
    n = helper.make_node("LeakyRelu", ["x"], ["y"], name="leaky")
    a = AttributeProto(name="alpha", type=AttributeProto.FLOAT, ref_attr_name="slope")
    n.attribute.append(a)
    path = _save(tmp_path / "m.onnx", [n], {}, [1, 4])
    with pytest.raises(ModelError, match="leaky"):
        nnverify.load_model(path)


# ---------------------------------------------------------------- onnx_loader: static shapes

def _shape_scaled(tmp_path, lie, on_running_tensor):
    """y = s * k with k = shape(u)[1] = 4 in truth; the file's value_info claims u is [1, lie]."""
    src = "x" if on_running_tensor else "C"
    nodes = [helper.make_node("Relu", [src], ["u"]), helper.make_node("Shape", ["u"], ["s"]),
             helper.make_node("Gather", ["s", "one"], ["g"], axis=0),
             helper.make_node("Cast", ["g"], ["k"], to=TensorProto.FLOAT),
             helper.make_node("Mul", ["u" if on_running_tensor else "x", "k"], ["y"])]
    inits = {"one": np.array(1, np.int64)}
    if not on_running_tensor:
        inits["C"] = np.ones((1, 4), np.float32)
    vi = [helper.make_tensor_value_info("u", TensorProto.FLOAT, [1, lie])]
    return _save(tmp_path / "m.onnx", nodes, inits, [1, 4], vi)


@pytest.mark.parametrize("on_running_tensor", [False, True], ids=["off-path", "running-tensor"])
def test_a_truthful_value_info_gives_the_runtime_network(tmp_path, on_running_tensor):
    path = _shape_scaled(tmp_path, 4, on_running_tensor)
    x = np.array([1.0, 2.0, 3.0, 4.0])
    assert np.array_equal(nnverify.load_model(path)(x), reference_output(path, x, [1, 4]))


# review finding, fixed in b545666: _static_shapes trusts the file's value_info (infer_shapes with
# strict_mode=False keeps a conflicting annotation); runtimes ignore it
@pytest.mark.parametrize("on_running_tensor", [False, True], ids=["off-path", "running-tensor"])
def test_a_wrong_value_info_does_not_change_the_network(tmp_path, on_running_tensor):
    path = _shape_scaled(tmp_path, 3, on_running_tensor)
    x = np.array([1.0, 2.0, 3.0, 4.0])
    try:
        got = nnverify.load_model(path)(x)
    except ModelError:
        return  # refusing is fine too
    assert np.array_equal(got, reference_output(path, x, [1, 4]))  # onnxruntime: 4 x (it warns, then ignores it)


# ---------------------------------------------------------------- onnx_ops: Expand, Cast

@pytest.mark.parametrize("in_shape,shape,kept", [
    ([1, 4], [1, 1, 4], True), ([1, 4], [4], True), ([4, 1], [1, 1], True), ([1, 4], [1, 4], True),
    ([1, 4], [4, 1], True), ([1, 4], [2, 1, 4], True), ([1, 4], [1, -1], False), ([1, 4], [0, 4], False),
    ([1, 1, 4], [1, 4, 4], True),
])
def test_expand_is_read_as_the_runtime_computes_it(tmp_path, in_shape, shape, kept):
    """An Expand that keeps the number of values is the identity (the chain reads it); one that repeats
    values is a selection (the graph reader moves them); an invalid or empty one is refused."""
    path = _save(tmp_path / "m.onnx", [helper.make_node("Expand", ["x", "s"], ["y"])],
                 {"s": np.array(shape, np.int64)}, in_shape)
    x = np.arange(4.0) - 1.5
    if kept:
        assert np.array_equal(nnverify.load_model(path)(x), reference_output(path, x, in_shape))
    else:
        with pytest.raises(ModelError, match="Expand"):
            nnverify.load_model(path)


def test_a_cast_of_a_constant_is_folded_as_the_runtime_rounds(tmp_path):
    w = np.array([[0.1, 1 / 3, 2.0**-30 + 1.0]], np.float64)  # float64 weights, cast to float32 in the file
    nodes = [helper.make_node("Cast", ["W64"], ["W"], to=TensorProto.FLOAT), helper.make_node("MatMul", ["x", "W"], ["y"])]
    path = _save(tmp_path / "m.onnx", nodes, {"W64": w}, [1, 1])
    assert np.array_equal(nnverify.load_model(path).layers[0].W.reshape(-1), w.astype(np.float32).reshape(-1))


# review finding, fixed in b545666: Cast of the running tensor to FLOAT16 is read as the identity; float16
# saturates at 65504 (onnxruntime gives inf), a 2**-11 relative rounding
def test_a_cast_to_float16_of_the_running_tensor_is_refused(tmp_path):
    nodes = [helper.make_node("Mul", ["x", "k"], ["a"]), helper.make_node("Cast", ["a"], ["b"], to=TensorProto.FLOAT16),
             helper.make_node("Cast", ["b"], ["y"], to=TensorProto.FLOAT)]
    path = _save(tmp_path / "m.onnx", nodes, {"k": np.array(1000, np.float32)}, [1, 1])
    assert not np.isfinite(reference_output(path, np.array([100.0]), [1, 1])[0])  # the file computes inf
    with pytest.raises(ModelError, match="FLOAT16"):
        nnverify.load_model(path)


# ---------------------------------------------------------------- onnx_loader: output choice and pruning

def test_pruned_branches_and_chosen_outputs_compute_what_the_runtime_does(tmp_path, rng):
    W1, W2, W3 = rng.normal(size=(3, 5)), rng.normal(size=(5, 2)), rng.normal(size=(5, 1))
    nodes = [helper.make_node("MatMul", ["x", "W1"], ["h"]), helper.make_node("Relu", ["h"], ["r"]),
             helper.make_node("MatMul", ["r", "W2"], ["logits"]), helper.make_node("ArgMax", ["logits"], ["act"]),
             helper.make_node("MatMul", ["r", "W3"], ["value"]), helper.make_node("Softmax", ["logits"], ["p"])]
    g = helper.make_graph(nodes, "g", [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 3])],
                          [helper.make_tensor_value_info(n, TensorProto.FLOAT, None) for n in ("value", "p")]
                          + [helper.make_tensor_value_info("act", TensorProto.INT64, None)],
                          [numpy_helper.from_array(a.astype(np.float32), n) for a, n in ((W1, "W1"), (W2, "W2"), (W3, "W3"))])
    path = tmp_path / "m.onnx"
    onnx.save(helper.make_model(g, opset_imports=[helper.make_opsetid("", 13)]), str(path))
    W1, W2, W3 = (w.astype(np.float32).astype(np.float64) for w in (W1, W2, W3))
    x = rng.normal(size=3)
    h = x @ W1
    r = np.maximum(h, 0)
    for name, want in (("value", r @ W3), ("logits", r @ W2), ("h", h), ("r", r)):
        got = nnverify.load_model(path, output=name)(x)
        assert np.allclose(got, want, rtol=1e-12, atol=1e-12)
    with pytest.raises(ModelError):
        nnverify.load_model(path)  # three outputs: choose one
    p = nnverify.load_model(path, output="p")  # the softmax head is a layer of its own (folded for comparisons)
    assert type(p.layers[-1]).__name__ == "Softmax"
    want = np.exp(r @ W2) / np.exp(r @ W2).sum()
    assert np.allclose(p(x), want, rtol=1e-12, atol=1e-15)


# ---------------------------------------------------------------- torch

torch = pytest.importorskip("torch")


class _Branchy(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.l = torch.nn.Linear(2, 1)
        with torch.no_grad():
            self.l.weight[:] = torch.tensor([[1.0, 1.0]])
            self.l.bias[:] = 0.0

    def forward(self, x):
        h = self.l(x)
        return h if h.sum() > 0 else h * 3.0  # data-dependent control flow


# review finding, fixed in b545666: _via_onnx silences torch's TracerWarning; the branch taken at the example
# input is baked into the network for every input
def test_data_dependent_control_flow_is_refused():
    m = _Branchy().eval()
    try:
        net = nnverify.load_model(m, example_input=torch.tensor([[1.0, 1.0]]))
    except ModelError:
        return
    p = torch.tensor([[-1.0, -1.0]])
    assert float(net(p.numpy().reshape(-1))[0]) == pytest.approx(m(p).item())  # -6 by the module, -2 loaded


class _WithBN(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.bn, self.f, self.l = torch.nn.BatchNorm1d(2), torch.nn.Flatten(), torch.nn.Linear(6, 1)

    def forward(self, x):
        return self.l(self.f(self.bn(x)))


# review finding, fixed in b545666: _via_onnx calls module(x) in the module's own (training) mode to count
# outputs: BatchNorm's running statistics are updated, and exported
def test_loading_does_not_update_batchnorm_statistics():
    torch.manual_seed(0)
    b = _WithBN()  # training mode, as constructed
    before = copy.deepcopy(b).eval()
    nnverify.load_model(b, example_input=torch.randn(1, 2, 3) * 3 + 5)
    assert torch.equal(b.bn.running_mean, before.bn.running_mean)


class _Drop(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.l, self.d = torch.nn.Linear(3, 2), torch.nn.Dropout(0.5)

    def forward(self, x):
        return self.d(self.l(x))


# review finding, fixed in b545666: torch.onnx.export restores module.train(was) on the root only: submodules
# the user had put in eval mode come back in training mode
def test_loading_keeps_every_submodule_mode():
    m = _Drop()
    m.train()
    m.d.eval()
    nnverify.load_model(m, example_input=torch.zeros(1, 3))
    assert m.training and not m.d.training


# review finding, fixed in b545666: the SB3 head wrapper is a fresh module in training mode; the export restores
# it, which puts the user's policy in training mode
def test_loading_an_sb3_policy_keeps_its_mode():
    sb3 = pytest.importorskip("stable_baselines3")
    model = sb3.PPO("MlpPolicy", "CartPole-v1", device="cpu", seed=0)
    model.policy.set_training_mode(False)
    nnverify.load_model(model)
    assert not model.policy.training


def test_an_eval_module_read_through_onnx_matches_it(rng):
    m = _Drop().eval()
    net = nnverify.load_model(m, example_input=torch.zeros(1, 3))
    x = rng.normal(size=(20, 3))
    with torch.no_grad():
        want = m(torch.as_tensor(x, dtype=torch.float32)).numpy()
    assert np.allclose(net(x), want, rtol=1e-5, atol=1e-6)


# ---------------------------------------------------------------- normalize

def _check_normalization(mean, var, eps):
    d = mean.size
    net = Network((Dense(np.eye(d), np.zeros(d)),))
    layer = with_normalization(net, (mean, var, None, eps)).layers[0]
    mp.mp.prec = 400
    for j in range(d):
        S = 1 / mp.sqrt(mp.mpf(float(var[j])) + mp.mpf(float(eps)))
        assert abs(mp.mpf(float(layer.W[j, j])) - S) <= layer.w_err[j]
        assert abs(mp.mpf(float(layer.b[j])) + mp.mpf(float(mean[j])) * S) <= layer.b_err[j]


def test_normalization_error_terms_hold_in_400_bits(rng):
    for _ in range(200):
        mean = rng.normal(size=4) * 10.0 ** rng.integers(-300, 300, 4)
        var = np.abs(rng.normal(size=4)) * 10.0 ** rng.integers(-320, 300, 4)
        eps = float(rng.choice([0.0, 1e-8, 5e-324, 1e-300, 1.0]))
        try:
            _check_normalization(mean, var, eps)
        except ModelError:
            pass  # a bias that overflows is refused
    _check_normalization(np.array([1e-320, 0.0, -3.0]), np.array([1e300, 0.0, -0.5e-8]), 1e-8)


def test_the_clip_is_exact(rng):
    d, c = 3, 2.5
    net = Network((Dense(np.eye(d), np.zeros(d)),))
    full = with_normalization(net, (np.zeros(d), np.ones(d) - 1e-8, c, 1e-8))
    x = np.array([[-10.0, 0.5, 3.0], [-2.5, 2.5, 0.0]])
    assert np.array_equal(full(x), np.clip(x, -c, c))


# review finding, fixed in b545666: var + eps overflowing to inf gives s = 0 with w_err = 0, while the real 1 /
# sqrt(var + eps) is 7e-155: refuse non-finite var + eps
def test_an_overflowing_variance_is_refused():
    with pytest.raises(ModelError):
        _check_normalization(np.array([3.0]), np.array([1e308]), 1e308)


# ---------------------------------------------------------------- folded ties

@pytest.mark.parametrize("act", [Tanh, Sigmoid])
def test_violates_folded_confirms_only_genuine_violations(act, rng):
    """Points placed exactly on the folded rows' ends (z_j = theta, ties), and around them: whenever
    violates_folded says yes, the original property is violated in 200-digit arithmetic."""
    from nnverify.search.clock import Clock
    from nnverify.search.compiled import CompiledProperty
    from nnverify.search.falsify import Falsifier
    from nnverify.spec import Box, Polytope, Property

    mp.mp.dps = 200
    f = (lambda z: mp.tanh(z)) if act is Tanh else (lambda z: 1 / (1 + mp.exp(-z)))
    m = 3
    net = Network((Dense(np.eye(m), np.zeros(m)), act()))  # z = x exactly: ties are placed by hand
    confirmed = 0
    for _ in range(60):
        rows, rhs, strict = [], [], []
        for _ in range(rng.integers(1, 3)):
            a = np.zeros(m)
            if rng.random() < 0.4:  # a comparison
                i, j = rng.choice(m, 2, replace=False)
                c = float(rng.choice([1.0, 3.0, 0.1]))
                a[i], a[j] = c, -c
                rows.append(a), rhs.append(0.0)
            else:
                j = rng.integers(m)
                a[j] = float(rng.choice([1.0, -1.0, 3.0, -0.1, 7.0]))
                lo, hi = act.image
                t = lo + (hi - lo) * rng.random()
                rows.append(a), rhs.append(float(a[j] * t))
            strict.append(bool(rng.random() < 0.5))
        poly = Polytope(np.array(rows), np.array(rhs), np.array(strict))
        prop = Property("p", Box(np.full(m, -50.0), np.full(m, 50.0)), (poly,))
        compiled = CompiledProperty.of(net, prop)
        if not compiled.folded:
            continue
        fal = Falsifier(net, prop, compiled, (np.full((1, m), -50.0), np.full((1, m), 50.0)), rng, Clock.started(None))
        assert fal.exact_folded
        fp = compiled.unsafe[0]
        for _ in range(20):
            x = rng.uniform(-3, 3, m)
            for r, bb in zip(fp.A, fp.b):  # put a point on a row's end: z_j = theta exactly
                nz = np.flatnonzero(r)
                if nz.size == 1 and rng.random() < 0.7:
                    x[nz[0]] = bb / r[nz[0]]  # r is +-1: exact
                elif nz.size == 2 and rng.random() < 0.5:
                    x[nz[0]] = x[nz[1]]
            for p in (x, np.nextafter(x, np.inf), np.nextafter(x, -np.inf)):
                if fal.violates_folded(p):
                    confirmed += 1
                    y = [f(mp.mpf(Fraction(float(v)).numerator) / Fraction(float(v)).denominator) for v in p]
                    margins = [mp.fsum(mp.mpf(float(a)) * yy for a, yy in zip(row, y)) - mp.mpf(float(bb))
                               for row, bb in zip(poly.A, poly.b)]
                    assert all((mg < 0) if s else (mg <= 0) for mg, s in zip(margins, poly.strict)), (p, margins)
    assert confirmed > 0


_FALLBACK = r"""
import sys, importlib.abc
class Fail(importlib.abc.MetaPathFinder):  # the extension cannot be imported under the stand-in
    def find_spec(self, name, path=None, target=None):
        if name == "onnx.onnx_cpp2py_export" and getattr(sys.modules.get("onnx"), "__file__", None) is None:
            raise ImportError("simulated")
        return None
sys.meta_path.insert(0, Fail())
import nnverify
from nnverify.model import onnx_proto
nnverify.load_model(sys.argv[1])
import onnx
onnx.checker.check_model(onnx.load(sys.argv[1]))
print(onnx_proto._API.package is onnx and onnx_proto._API.ModelProto is onnx.ModelProto
      and not any(type(f).__name__ == "_Reattach" for f in sys.meta_path))
"""


def test_a_failed_light_import_falls_back_to_the_whole_package():
    out = subprocess.run([sys.executable, "-c", _FALLBACK, str(DATA / "test_small.onnx")], capture_output=True,
                         text=True, cwd=ROOT, check=True)
    assert out.stdout.strip().splitlines()[-1] == "True"
