"""Helpers the tests share: small random networks, an exact forward pass, an ONNX graph builder,
onnxruntime's reference output, and the paths of test data. (Fixtures live in conftest.py.)"""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import numpy as np

from nnverify.model.network import Dense, LeakyReLU, Network, ReLU, Sigmoid, Tanh

DATA = Path(__file__).parent / "data"
SHARED = Path(__file__).resolve().parents[1].parent / "shared"
ACASXU = SHARED / "benchmarks" / "acasxu"

ACTIVATIONS = {"relu": ReLU, "tanh": Tanh, "sigmoid": Sigmoid, "leaky": lambda: LeakyReLU(0.1)}


def random_net(rng, sizes, act="relu", scale=1.0) -> Network:
    """A dense network with the given layer sizes and one activation kind (or a list, per layer)."""
    layers = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(Dense(rng.normal(size=(b, a)) * scale / np.sqrt(a), rng.normal(size=b) * 0.5))
        if i < len(sizes) - 2:
            kind = act[i % len(act)] if isinstance(act, (list, tuple)) else act
            layers.append(ACTIVATIONS[kind]())
    return Network(tuple(layers))


def random_box(rng, d, width=1.0):
    c = rng.normal(size=d)
    r = rng.random(d) * width
    return c - r, c + r


def uniform(rng, lower, upper, n):
    return lower + rng.random((n, lower.size)) * (upper - lower)


def exact_forward(layers, x):
    """Exact rational forward pass of Dense/ReLU layers (the real-number semantics of the weights)."""
    h = [Fraction(float(v)) for v in x]
    for layer in layers:
        if isinstance(layer, Dense):
            h = [sum((Fraction(float(w)) * v for w, v in zip(row, h)), Fraction(float(bias)))
                 for row, bias in zip(layer.W, layer.b)]
        elif isinstance(layer, ReLU):
            h = [max(v, Fraction(0)) for v in h]
        else:
            raise TypeError(layer)
    return h


def onnx_model(path, nodes, inits, in_shape, out_name="y", in_name="x", out_shape=None):
    """Write a small ONNX model: ``nodes`` (onnx NodeProto), ``inits`` a dict name -> array."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    graph = helper.make_graph(
        nodes, "g",
        [helper.make_tensor_value_info(in_name, TensorProto.FLOAT, list(in_shape))],
        [helper.make_tensor_value_info(out_name, TensorProto.FLOAT, out_shape)],
        [numpy_helper.from_array(np.asarray(v), name=k) for k, v in inits.items()],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    onnx.save(model, str(path))
    return path


def reference_output(path, x, in_shape):
    """What onnxruntime computes for ``x`` (float32, as the file means it)."""
    import onnxruntime as ort

    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    name = sess.get_inputs()[0].name
    return np.asarray(sess.run(None, {name: np.asarray(x, dtype=np.float32).reshape(in_shape)})[0]).reshape(-1)
