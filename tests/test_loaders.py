"""ONNX and torch loading: every supported operator against a reference, and clear errors."""

import numpy as np
import pytest
from helpers import DATA, onnx_model, reference_output
from onnx import helper

from nnverify import compute_bounds, load_model
from nnverify.errors import ModelError
from nnverify.model.network import Dense, LeakyReLU, ReLU, Sigmoid, Tanh, describe

N = helper.make_node


def f32(a):
    return np.asarray(a, dtype=np.float32)


def check_against_reference(path, in_shape, d, rng, n=20):
    net = load_model(path)
    assert net.n_inputs == d
    for _ in range(n):
        x = rng.normal(size=d).astype(np.float32).astype(np.float64)
        ref = reference_output(path, x, in_shape)
        assert np.allclose(net(x), ref, rtol=1e-4, atol=1e-4)
        lo, hi = compute_bounds(net, x - 1e-3, x + 1e-3)
        assert np.all(lo <= ref + 1e-4) and np.all(ref - 1e-4 <= hi)
    return net


def test_gemm_variants(tmp_path, rng):
    W = f32(rng.normal(size=(4, 3)))  # (out, in) used with transB
    C = f32(rng.normal(size=4))
    for attrs in ({"transB": 1}, {"transB": 1, "alpha": 0.5, "beta": 2.0}):
        p = onnx_model(tmp_path / "g.onnx", [N("Gemm", ["x", "W", "C"], ["y"], **attrs)], {"W": W, "C": C}, [1, 3])
        check_against_reference(p, [1, 3], 3, rng)
    p = onnx_model(tmp_path / "g2.onnx", [N("Gemm", ["x", "Wt"], ["y"])], {"Wt": W.T.copy()}, [1, 3])
    check_against_reference(p, [1, 3], 3, rng)
    # the running tensor as B: y = A x (transA on the constant)
    p = onnx_model(tmp_path / "g3.onnx", [N("Gemm", ["A", "x"], ["y"], transA=1)], {"A": W.T.copy()}, [3, 1])
    check_against_reference(p, [3, 1], 3, rng)


def test_matmul_on_either_side(tmp_path, rng):
    W = f32(rng.normal(size=(3, 4)))
    p = onnx_model(tmp_path / "a.onnx", [N("MatMul", ["x", "W"], ["y"])], {"W": W}, [1, 3])
    check_against_reference(p, [1, 3], 3, rng)
    p = onnx_model(tmp_path / "b.onnx", [N("MatMul", ["W", "x"], ["y"])], {"W": W.T.copy()}, [3])
    check_against_reference(p, [3], 3, rng)


def test_elementwise_constants_and_activations(tmp_path, rng):
    W = f32(rng.normal(size=(3, 5)))
    nodes = [
        N("Sub", ["x", "mu"], ["a"]), N("Div", ["a", "sd"], ["b"]), N("Mul", ["b", "k"], ["c"]),
        N("Add", ["c", "off"], ["d"]), N("MatMul", ["d", "W"], ["e"]), N("LeakyRelu", ["e"], ["f"], alpha=0.2),
        N("Identity", ["f"], ["g"]), N("Tanh", ["g"], ["h"]), N("Sub", ["one", "h"], ["i"]),
        N("Sigmoid", ["i"], ["y"]),
    ]
    inits = {"mu": f32([0.5, -1, 2]), "sd": f32([3.0, 7.0, 0.1]), "k": f32(1.5), "off": f32([[1, 2, 3]]),
             "W": W, "one": f32(1.0)}
    p = onnx_model(tmp_path / "e.onnx", nodes, inits, [1, 3])
    net = check_against_reference(p, [1, 3], 3, rng)
    kinds = [type(l) for l in net.layers]
    assert kinds == [Dense, LeakyReLU, Tanh, Dense, Sigmoid]  # the affine runs are fused


def test_shapes_flatten_reshape_squeeze(tmp_path, rng):
    W = f32(rng.normal(size=(6, 2)))
    nodes = [
        N("Flatten", ["x"], ["a"], axis=1), N("Reshape", ["a", "shape"], ["b"]), N("Squeeze", ["b", "ax"], ["c"]),
        N("Unsqueeze", ["c", "ax"], ["d"]), N("Constant", [], ["W"], value=helper.make_tensor(
            "W", 1, [6, 2], W.reshape(-1).tolist())), N("MatMul", ["d", "W"], ["e"]), N("Relu", ["e"], ["y"]),
    ]
    inits = {"shape": np.array([1, 6], dtype=np.int64), "ax": np.array([0], dtype=np.int64)}
    p = onnx_model(tmp_path / "s.onnx", nodes, inits, [1, 2, 3])
    net = check_against_reference(p, [1, 2, 3], 6, rng)
    assert net.input_shape == (1, 2, 3)


def test_batchnorm_is_folded(tmp_path, rng):
    W = f32(rng.normal(size=(3, 4)))
    nodes = [N("MatMul", ["x", "W"], ["a"]),
             N("BatchNormalization", ["a", "s", "b", "m", "v"], ["c"], epsilon=1e-3), N("Relu", ["c"], ["y"])]
    inits = {"W": W, "s": f32([1.0, 2, 0.5, -1]), "b": f32([0.1, 0, -0.2, 0.3]), "m": f32([0.5, -0.5, 0, 1]),
             "v": f32([1.0, 4, 0.25, 2])}
    p = onnx_model(tmp_path / "bn.onnx", nodes, inits, [1, 3])
    net = check_against_reference(p, [1, 3], 3, rng)
    assert [type(l) for l in net.layers] == [Dense, ReLU]


def test_acas_like_benchmark_file_loads():
    net = load_model(DATA / "test_sat.onnx")
    assert net.n_inputs == 5 and net.n_outputs == 5 and net.input_shape == (1, 1, 1, 5)
    assert sum(isinstance(l, ReLU) for l in net.layers) == 6
    text = describe(net)
    assert "parameters: 13305" in text and "Dense" in text
    tiny = load_model(DATA / "test_tiny.onnx")  # W·x with the weight first
    assert tiny.n_inputs == 1 and tiny.n_outputs == 1


def test_unsupported_op_names_node_and_op(tmp_path):
    p = onnx_model(tmp_path / "u.onnx", [N("ArgMax", ["x"], ["y"], name="pick")], {}, [1, 3])
    with pytest.raises(ModelError, match=r"'pick' \(ArgMax\).*unsupported operator ArgMax.*logits"):
        load_model(p)
    p = onnx_model(tmp_path / "s.onnx", [N("Softplus", ["x"], ["y"], name="soft")], {}, [1, 3])
    with pytest.raises(ModelError, match=r"'soft' \(Softplus\).*unsupported operator Softplus"):
        load_model(p)


def test_branching_graph_loads(tmp_path):
    """A residual (two branches joined) is read as a graph (tests/test_graphs.py has the rest)."""
    nodes = [N("Relu", ["x"], ["a"]), N("Add", ["a", "x"], ["y"], name="residual")]
    p = onnx_model(tmp_path / "r.onnx", nodes, {}, [1, 3])
    x = np.array([1.5, -2.0, 0.25])
    assert np.array_equal(load_model(p)(x), x + np.maximum(x, 0.0))


def test_non_constant_weight_is_rejected(tmp_path):
    import onnx
    from onnx import TensorProto

    graph = helper.make_graph(
        [N("MatMul", ["x", "w"], ["y"])], "g",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 2]),
         helper.make_tensor_value_info("w", TensorProto.FLOAT, [2, 2])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, None)])
    onnx.save(helper.make_model(graph), str(tmp_path / "w.onnx"))
    with pytest.raises(ModelError, match="exactly one non-constant input"):
        load_model(tmp_path / "w.onnx")


def test_missing_and_non_onnx_files(tmp_path):
    with pytest.raises(ModelError, match="no such file"):
        load_model(tmp_path / "nope.onnx")
    bad = tmp_path / "bad.onnx"
    bad.write_text("this is not a protobuf")
    with pytest.raises(ModelError, match="not a readable ONNX model"):
        load_model(bad)
    with pytest.raises(ModelError, match="expected an .onnx file"):
        load_model(tmp_path / "model.pt")


def test_torch_sequential_nested(rng):
    torch = pytest.importorskip("torch")
    nn = torch.nn
    torch.manual_seed(0)
    model = nn.Sequential(nn.Flatten(), nn.Sequential(nn.Linear(4, 8), nn.ReLU()), nn.Linear(8, 8),
                          nn.LeakyReLU(0.05), nn.Identity(), nn.Linear(8, 6), nn.Tanh(), nn.Linear(6, 3),
                          nn.Sigmoid(), nn.Linear(3, 2, bias=False))
    net = load_model(model)
    assert net.n_inputs == 4 and net.n_outputs == 2
    x = rng.normal(size=(50, 4))
    with torch.no_grad():
        ref = model(torch.tensor(x, dtype=torch.float32)).double().numpy()
    assert np.allclose(net(x), ref, atol=1e-5)
    lo, hi = compute_bounds(net, x.min(axis=0), x.max(axis=0))
    assert np.all(lo <= ref + 1e-5) and np.all(ref - 1e-5 <= hi)


def test_torch_unsupported_module_suggests_onnx():
    torch = pytest.importorskip("torch")
    model = torch.nn.Sequential(torch.nn.Linear(2, 2), torch.nn.Softmax(dim=-1))
    with pytest.raises(ModelError, match="Softmax is not supported.*torch.onnx.export"):
        load_model(model)
