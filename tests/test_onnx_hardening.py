"""Loader hardening: ONNX (and torch) models that used to load wrongly or crash.

Each test builds its model in-test with ``onnx.helper``. Where semantics are involved the loaded
network is compared with onnxruntime, or with the exact real-number value of the stored weights
(``decimal`` at 100 digits), which the bounds must contain.
"""

from decimal import Decimal, localcontext

import numpy as np
import onnx
import pytest
from helpers import reference_output
from onnx import TensorProto, helper, numpy_helper

from nnverify import compute_bounds, load_model
from nnverify.errors import ModelError
from nnverify.model.network import LeakyReLU

N = helper.make_node
FLOAT = TensorProto.FLOAT


def f32(a):
    return np.asarray(a, dtype=np.float32)


def write(path, nodes, inits=None, in_shape=(1, 3), opset=13, in_type=FLOAT, extra_inputs=(), out="y",
          functions=(), domains=()):
    """Save a one-input model; ``in_shape`` None leaves the input without a shape."""
    inits = inits or {}
    tensors = [v if isinstance(v, onnx.TensorProto) else numpy_helper.from_array(np.asarray(v), name=k)
               for k, v in inits.items()]
    x = helper.make_tensor_value_info("x", in_type, None if in_shape is None else list(in_shape))
    graph = helper.make_graph(nodes, "g", [x, *extra_inputs], [helper.make_tensor_value_info(out, FLOAT, None)],
                              tensors)
    opsets = [helper.make_opsetid("", opset)] if opset else []
    opsets += [helper.make_opsetid(d, 1) for d in domains]
    onnx.save(helper.make_model(graph, opset_imports=opsets, functions=list(functions)), str(path))
    return path


def agrees_with_onnxruntime(path, in_shape, rng, n=10):
    """The loaded network computes what onnxruntime does, and its bounds contain it."""
    net = load_model(path)
    for _ in range(n):
        x = rng.normal(size=int(np.prod(in_shape))).astype(np.float32).astype(np.float64)
        ref = reference_output(path, x, in_shape)
        assert np.allclose(net(x), ref, rtol=1e-5, atol=1e-5)
        lo, hi = compute_bounds(net, x, x)
        assert np.all(lo <= ref + 1e-5) and np.all(ref - 1e-5 <= hi)
    return net


def contains_exact(net, x, exact):
    """``compute_bounds(net, x, x)`` contains the real outputs ``exact(x)`` (Decimals, computed at 100 digits)."""
    lo, hi = compute_bounds(net, x, x)
    with localcontext() as ctx:
        ctx.prec = 100
        values = exact(x)
    assert all(Decimal(float(a)) <= e <= Decimal(float(b)) for a, b, e in zip(lo, hi, values))


def refused(path, *patterns):
    with pytest.raises(ModelError) as err:
        load_model(path)
    msg = str(err.value)
    assert str(path) in msg and "np." not in msg
    for p in patterns:
        assert p in msg, msg
    return msg


# 1. BatchNormalization on (N, C, ...) tensors with N > 1


@pytest.mark.parametrize("shape", [[2, 3], [2, 3, 2]])
def test_batchnorm_on_a_batch_matches_onnxruntime(tmp_path, rng, shape):
    bn = {"s": f32([1.0, 2, -0.5]), "b": f32([0.1, -3, 0.2]), "m": f32([0.5, -0.5, 4]), "v": f32([1.0, 4, 0.25])}
    p = write(tmp_path / "bn.onnx", [N("BatchNormalization", ["x", "s", "b", "m", "v"], ["y"])], bn, shape)
    agrees_with_onnxruntime(p, shape, rng)


# 2. BatchNormalization's default epsilon is float32(1e-5); the folding's rounding is covered


def _exact_batchnorm(scale, bias, mean, var, eps):
    def exact(x):
        D = lambda v: Decimal(float(v))  # noqa: E731 -- exact: every float is a Decimal
        return [D(s) * (D(xi) - D(m)) / (D(v) + D(eps)).sqrt() + D(b) for xi, s, b, m, v in zip(x, scale, bias, mean, var)]
    return exact


def test_batchnorm_default_epsilon_is_float32_and_rounding_is_covered(tmp_path, rng):
    c = 6
    scale, bias = f32(rng.normal(size=c) * 3), f32(rng.normal(size=c))
    mean = f32([0.0, 1e4, -3.0, 0.5, 7.0, 1e-3])
    var = f32([0.0, 1e-7, 2.0, 0.3, 1e-30, 5.0])  # small variances make epsilon matter
    bias[1] = np.float32(scale[1] / np.sqrt(var[1] + 1e-5) * mean[1])  # cancellation in t = bias - mean s
    p = write(tmp_path / "bn.onnx", [N("BatchNormalization", ["x", "s", "b", "m", "v"], ["y"])],
              {"s": scale, "b": bias, "m": mean, "v": var}, [1, c])
    net = load_model(p)
    for _ in range(20):
        x = rng.normal(size=c) * 10
        contains_exact(net, x, _exact_batchnorm(scale, bias, mean, var, np.float32(1e-5)))
    # float64 parameters: s is subnormal (rounded by up to half its last place, far more than u |s|),
    # the mean huge, and t = bias - mean s cancels to 0, so all of t's error is mean (s - S)
    scale, var, mean = np.array([3e-318, 1e-320]), np.array([0.7, 3.0]), np.array([1e300, -3e299])
    bias = mean * (scale / np.sqrt(var + 1e-3))
    p = write(tmp_path / "bn64.onnx", [N("BatchNormalization", ["x", "s", "b", "m", "v"], ["y"], epsilon=1e-3)],
              {"s": scale, "b": bias, "m": mean, "v": var}, [1, 2])
    x = np.array([0.5, -2.0])
    contains_exact(load_model(p), x, _exact_batchnorm(scale, bias, mean, var, np.float32(1e-3)))


# 3. training mode is refused, inference Dropout is the identity


def test_batchnorm_training_mode_is_refused(tmp_path):
    bn = {k: f32(np.ones(3)) for k in "sbmv"}
    node = N("BatchNormalization", ["x", "s", "b", "m", "v"], ["y"], training_mode=1, name="bn1")
    refused(write(tmp_path / "t.onnx", [node], bn, opset=15), "'bn1'", "training_mode")
    outs = N("BatchNormalization", ["x", "s", "b", "m", "v"], ["y", "rm", "rv"], name="bn2")
    refused(write(tmp_path / "o.onnx", [outs], bn, opset=15), "'bn2'", "several outputs")


def test_dropout_training_mode(tmp_path, rng):
    ratio = {"r": f32(0.5)}
    on = {**ratio, "t": np.array(True)}
    refused(write(tmp_path / "on.onnx", [N("Dropout", ["x", "r", "t"], ["y"], name="drop")], on),
            "'drop'", "training_mode")
    off = {**ratio, "t": np.array(False)}
    agrees_with_onnxruntime(write(tmp_path / "off.onnx", [N("Dropout", ["x", "r", "t"], ["y", "mask"])], off),
                            [1, 3], rng)
    agrees_with_onnxruntime(write(tmp_path / "absent.onnx", [N("Dropout", ["x"], ["y"])], {}), [1, 3], rng)
    flag = helper.make_tensor_value_info("train", TensorProto.BOOL, [])
    refused(write(tmp_path / "var.onnx", [N("Dropout", ["x", "r", "train"], ["y"])], ratio, extra_inputs=[flag]),
            "exactly one non-constant input")


def test_before_opset_7_is_test_must_be_set(tmp_path):
    refused(write(tmp_path / "d.onnx", [N("Dropout", ["x"], ["y"], name="drop")], opset=6), "'drop'", "is_test")
    net = load_model(write(tmp_path / "d1.onnx", [N("Dropout", ["x"], ["y"], is_test=1)], opset=6))
    assert np.array_equal(net(np.array([1.0, -2, 3])), [1.0, -2, 3])
    bn = {k: f32(np.ones(3)) for k in "sbmv"}
    node = N("BatchNormalization", ["x", "s", "b", "m", "v"], ["y"], name="bn")
    refused(write(tmp_path / "b.onnx", [node], bn, opset=6), "'bn'", "is_test")
    node = N("BatchNormalization", ["x", "s", "b", "m", "v"], ["y"], is_test=1, spatial=0, name="bn")
    refused(write(tmp_path / "s.onnx", [node], bn, opset=6), "'bn'", "spatial")


# 4. nodes of other domains, model-local functions


def test_node_of_another_domain_is_refused(tmp_path, rng):
    neg = helper.make_function("custom", "Relu", ["X"], ["Y"], [N("Neg", ["X"], ["Y"])],
                               [helper.make_opsetid("", 13)])
    node = N("Relu", ["x"], ["y"], domain="custom", name="r")
    p = write(tmp_path / "c.onnx", [node], functions=[neg], domains=["custom"])
    assert np.allclose(reference_output(p, np.array([1.0, -2, 3]), [1, 3]), [-1, 2, -3])  # not a ReLU
    refused(p, "'r'", "domain 'custom'")
    shadow = helper.make_function("", "Relu", ["X"], ["Y"], [N("Neg", ["X"], ["Y"])], [helper.make_opsetid("", 13)])
    refused(write(tmp_path / "s.onnx", [N("Relu", ["x"], ["y"], name="r")], functions=[shadow]), "'r'", "function")
    agrees_with_onnxruntime(write(tmp_path / "a.onnx", [N("Relu", ["x"], ["y"], domain="ai.onnx")]), [1, 3], rng)


# 5. crashes turned into clear errors


@pytest.mark.parametrize("op", ["Mul", "MatMul"])
def test_running_tensor_used_twice_in_a_product_is_a_clear_error(tmp_path, op):
    refused(write(tmp_path / "t.onnx", [N(op, ["x", "x"], ["y"], name="twice")]), "'twice'", "multiplies two tensors")


@pytest.mark.parametrize("op", ["Add", "Sub", "Concat"])
def test_running_tensor_used_twice_in_a_sum_or_concat_is_read(tmp_path, rng, op):
    attrs = {"axis": 1} if op == "Concat" else {}
    agrees_with_onnxruntime(write(tmp_path / "t.onnx", [N(op, ["x", "x"], ["y"], name="twice", **attrs)]), [1, 3], rng)


def test_input_shape_must_be_known(tmp_path, rng):
    relu = [N("Relu", ["x"], ["y"])]
    refused(write(tmp_path / "n.onnx", relu, in_shape=None), "'x'", "no shape")
    refused(write(tmp_path / "d.onnx", relu, in_shape=["batch", "d"]), "'x'", "dimension 1")
    refused(write(tmp_path / "v.onnx", relu, in_shape=["d"]), "'x'", "dimension 0")
    W = f32(rng.normal(size=(2, 3)))
    net = load_model(write(tmp_path / "b.onnx", [N("Gemm", ["x", "W"], ["y"], transB=1)], {"W": W}, ["batch", 3]))
    assert net.n_inputs == 3 and net.input_shape == (1, 3)


def test_reshape_with_zero_and_minus_one_matches_onnxruntime(tmp_path, rng):
    W = f32(rng.normal(size=(3, 2)))
    nodes = [N("Reshape", ["x", "s"], ["a"]), N("MatMul", ["a", "W"], ["y"])]
    p = write(tmp_path / "r.onnx", nodes, {"s": np.array([0, 0, -1], dtype=np.int64), "W": W}, [1, 1, 3])
    agrees_with_onnxruntime(p, [1, 1, 3], rng)
    nodes = [N("Reshape", ["x"], ["a"], shape=[1, 3]), N("Relu", ["a"], ["y"])]  # opset 1: shape is an attribute
    assert load_model(write(tmp_path / "r1.onnx", nodes, opset=1, in_shape=[3])).n_outputs == 3


def test_malformed_nodes_are_clear_errors(tmp_path):
    cases = {
        "gemm_vector_b": ([N("Gemm", ["x", "B"], ["y"], name="n")], {"B": f32([1, 2, 3])}, "matrix"),
        "unsqueeze_no_axes": ([N("Unsqueeze", ["x"], ["y"], name="n")], {}, "axes"),
        "squeeze_non_1": ([N("Squeeze", ["x", "ax"], ["y"], name="n")], {"ax": np.array([1])}, "size 3"),
        "squeeze_out_of_range": ([N("Squeeze", ["x", "ax"], ["y"], name="n")], {"ax": np.array([5])}, "axis 5"),
        "flatten_axis": ([N("Flatten", ["x"], ["y"], axis=3, name="n")], {}, "axis 3"),
        "reshape_bad": ([N("Reshape", ["x", "s"], ["y"], name="n")], {"s": np.array([4, -1])}, "[4, -1]"),
        "reshape_two_unknown": ([N("Reshape", ["x", "s"], ["y"], name="n")], {"s": np.array([-1, -1])}, "-1"),
        "gemm_one_input": ([N("Gemm", ["x"], ["y"], name="n")], {}, "1 inputs"),
        "alpha_string": ([N("LeakyRelu", ["x"], ["y"], alpha="big", name="n")], {}, "STRING"),
    }
    for key, (nodes, inits, pattern) in cases.items():
        refused(write(tmp_path / f"{key}.onnx", nodes, inits), "'n'", pattern)
    refused(write(tmp_path / "no_outputs.onnx", [N("Relu", ["x"], [])]), "no node computes the output 'y'")


def test_weights_must_be_exact_real_numbers(tmp_path):
    broken = onnx.TensorProto(name="W", data_type=FLOAT, dims=[3, 2])  # dims but no data
    refused(write(tmp_path / "b.onnx", [N("MatMul", ["x", "W"], ["y"])], {"W": broken}), "'W'")
    refused(write(tmp_path / "e.onnx", [N("Add", ["x", "c"], ["y"], name="n")], {"c": f32([])}), "'n'", "[0]")
    text = helper.make_tensor("c", TensorProto.STRING, [3], [b"a", b"b", b"c"])
    refused(write(tmp_path / "s.onnx", [N("Add", ["x", "c"], ["y"], name="n")], {"c": text}), "'n'", "not real numbers")
    refused(write(tmp_path / "c.onnx", [N("Add", ["x", "c"], ["y"], name="n")], {"c": np.ones(3, np.complex64)}),
            "'n'", "complex64", "not real numbers")
    big = np.array([2**60 + 1, 0, 0], dtype=np.int64)
    refused(write(tmp_path / "i.onnx", [N("Add", ["x", "c"], ["y"], name="n")], {"c": big}), "'n'", "exactly")
    ints = np.array([[1, -2], [3, 4], [0, 7]], dtype=np.int64)
    net = load_model(write(tmp_path / "ok.onnx", [N("MatMul", ["x", "W"], ["y"])], {"W": ints}))
    assert np.array_equal(net(np.array([1.0, 2, 3])), np.array([1.0, 2, 3]) @ ints)


def test_files_and_graphs_that_are_not_models(tmp_path):
    empty = tmp_path / "empty.onnx"
    empty.write_bytes(b"")
    refused(empty, "empty")
    folder = tmp_path / "dir.onnx"
    folder.mkdir()
    refused(folder, "directory")
    refused(write(tmp_path / "k.onnx", [N("Relu", ["x"], ["a"])], {"y": f32([1, 2, 3])}), "'y'", "constant")
    refused(write(tmp_path / "o.onnx", [N("Relu", ["x"], ["y"])], opset=None), "opset")
    refused(write(tmp_path / "new.onnx", [N("Relu", ["x"], ["y"])], opset=99), "opset 99")
    ints = write(tmp_path / "int.onnx", [N("Div", ["x", "two"], ["y"])], {"two": np.array(2, np.int64)},
                 in_type=TensorProto.INT64)
    refused(ints, "'x'", "INT64")  # integer division is not x / 2


# 6. errors from the network model name the file and node


def test_non_finite_weight_and_negative_slope_name_file_and_node(tmp_path):
    W = f32([[1, np.nan, 0]] * 2)
    refused(write(tmp_path / "n.onnx", [N("Gemm", ["x", "W"], ["y"], transB=1, name="fc1")], {"W": W}),
            "'fc1'", "NaN")
    refused(write(tmp_path / "l.onnx", [N("LeakyRelu", ["x"], ["y"], alpha=-0.5, name="act")]), "'act'", "alpha")
    huge = np.array([[1e300, 0, 0]] * 3)
    refused(write(tmp_path / "h.onnx", [N("Gemm", ["x", "W"], ["y"], alpha=1e10, name="fc2")], {"W": huge}),
            "'fc2'", "infinite")


# 7. neighbours: attributes that were ignored, semantics that were approximated


def test_gemm_and_matmul_orientation_is_checked(tmp_path, rng):
    B, C = f32(rng.normal(size=(3, 4))), f32(rng.normal(size=4))
    p = write(tmp_path / "a.onnx", [N("Gemm", ["x", "B", "C"], ["y"], transA=1)], {"B": B, "C": C}, [3, 1])
    agrees_with_onnxruntime(p, [3, 1], rng)
    A = f32(rng.normal(size=(4, 3)))
    p = write(tmp_path / "b.onnx", [N("Gemm", ["A", "x"], ["y"], transB=1)], {"A": A}, [1, 3])
    agrees_with_onnxruntime(p, [1, 3], rng)
    p = write(tmp_path / "c.onnx", [N("Gemm", ["x", "B"], ["y"], name="g")], {"B": B}, [3, 1])  # (3,1)(3,4)
    refused(p, "'g'", "[3, 1]")
    p = write(tmp_path / "d.onnx", [N("MatMul", ["A", "x"], ["y"], name="m")], {"A": A}, [1, 3])  # (4,3)(1,3)
    refused(p, "'m'", "[1, 3]")


def test_shape_start_end_is_read(tmp_path, rng):
    bn = {"s": f32([1.0, 2, 3]), "b": f32([0, 1, 2]), "m": f32([1, 0, -1]), "v": f32([1, 2, 3])}
    nodes = [N("Shape", ["x"], ["sh"], start=1), N("Reshape", ["x", "sh"], ["a"]),
             N("BatchNormalization", ["a", "s", "b", "m", "v"], ["y"])]
    agrees_with_onnxruntime(write(tmp_path / "s.onnx", nodes, bn, [1, 2, 3], opset=15), [1, 2, 3], rng)


def test_unread_attributes_are_refused(tmp_path):
    refused(write(tmp_path / "a.onnx", [N("Add", ["x", "c"], ["y"], broadcast=1, axis=1, name="n")],
                  {"c": f32([1, 2, 3])}, opset=6), "'n'", "'axis'")
    refused(write(tmp_path / "r.onnx", [N("Relu", ["x"], ["y"], name="n", foo=1)]), "'n'", "'foo'")


def test_leaky_relu_default_alpha_is_float32(tmp_path):
    net = load_model(write(tmp_path / "l.onnx", [N("LeakyRelu", ["x"], ["y"])]))
    assert next(l for l in net.layers if isinstance(l, LeakyReLU)).alpha == float(np.float32(0.01))
    x = np.array([-1.0, -3.0, -7.0])
    contains_exact(net, x, lambda x: [Decimal(float(np.float32(0.01))) * Decimal(v) for v in x])


def test_constant_folding_is_exact_or_refused(tmp_path, rng):
    W = f32(rng.normal(size=(3, 2)))
    nodes = [N("Div", ["W", "c"], ["W3"], name="scale"), N("MatMul", ["x", "W3"], ["y"])]
    refused(write(tmp_path / "d.onnx", nodes, {"W": W, "c": f32(3.0)}), "'scale'", "rounding")
    nodes = [N("Transpose", ["Wt"], ["W"]), N("Shape", ["x"], ["sh"]), N("Gather", ["sh", "i"], ["n"]),
             N("Mul", ["n", "k"], ["nk"]), N("Concat", ["nk", "m1"], ["s"], axis=0), N("Reshape", ["x", "s"], ["a"]),
             N("Split", ["W"], ["W1", "W2"], axis=1), N("MatMul", ["a", "W2"], ["y"])]
    inits = {"Wt": W.T.copy(), "i": np.array([0]), "k": np.array([1]), "m1": np.array([-1])}
    agrees_with_onnxruntime(write(tmp_path / "s.onnx", nodes, inits, [1, 3]), [1, 3], rng)


# torch


def test_torch_modules_that_would_be_misread_are_refused():
    torch = pytest.importorskip("torch")
    nn = torch.nn

    class Scaled(nn.Linear):
        def forward(self, x):
            return 2 * super().forward(x)

    with pytest.raises(ModelError, match=r"'0'.*Scaled.*forward"):
        load_model(nn.Sequential(Scaled(2, 2)))
    hooked = nn.Sequential(nn.Linear(2, 2), nn.ReLU())
    hooked[1].register_forward_hook(lambda m, i, o: -o)
    with pytest.raises(ModelError, match=r"'1'.*hook"):
        load_model(hooked)
    drop = nn.Sequential(nn.Linear(2, 2), nn.Dropout(0.5))
    with pytest.raises(ModelError, match=r"'1'.*training mode.*eval"):
        load_model(drop)
    assert load_model(drop.eval()).n_outputs == 2


def test_torch_errors_name_the_module():
    torch = pytest.importorskip("torch")
    nn = torch.nn
    bad = nn.Sequential(nn.Linear(2, 2), nn.Sequential(nn.ReLU(), nn.Linear(2, 1)))
    with torch.no_grad():
        bad[1][1].weight[0, 0] = float("inf")
    with pytest.raises(ModelError, match=r"'1\.1' \(Linear\).*infinite"):
        load_model(bad)
    with pytest.raises(ModelError, match=r"'1' \(LeakyReLU\).*alpha"):
        load_model(nn.Sequential(nn.Linear(2, 2), nn.LeakyReLU(-0.1)))


def test_a_name_assigned_twice_is_refused(tmp_path):
    """onnxruntime refuses ``MatMul -> y`` then ``Relu(y) -> y`` (not single assignment); so do we."""
    nodes = [helper.make_node("MatMul", ["x", "W"], ["y"]), helper.make_node("Relu", ["y"], ["y"])]
    refused(write(tmp_path / "m.onnx", nodes, {"W": f32(np.eye(3))}), "assigns 'y'", "once")


def test_sizes_that_cannot_be_held_are_refused(tmp_path):
    refused(write(tmp_path / "big.onnx", [helper.make_node("Relu", ["x"], ["y"])], in_shape=(1, 10**12)),
            "at most")
    nodes = [helper.make_node("Add", ["x", "c"], ["y"])]
    refused(write(tmp_path / "wide.onnx", nodes, {"c": f32(np.ones(20000))}, in_shape=(1, 20000)),
            "20000 x 20000")
