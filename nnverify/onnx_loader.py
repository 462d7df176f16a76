"""Read an ONNX file into the explicit network model.

The graph must be a chain: each node takes the running tensor (the one value that depends on the
input) and constants. Constants are initializers, ``Constant`` nodes, nodes whose inputs are all
constants (evaluated by ONNX's reference runtime) and ``Shape`` of the running tensor. Shapes are
tracked for batch-1 tensors only: a reshape never moves values, so the verifier works on the flat
vector. Weights are read with ``onnx.numpy_helper.to_array`` and widened to float64, which is exact.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nnverify.errors import ModelError
from nnverify.fparith import SLACK, TINY, U
from nnverify.network import Dense, LeakyReLU, Network, ReLU, Sigmoid, Tanh, simplify


def load_onnx(path) -> Network:
    import onnx
    from onnx import numpy_helper

    path = Path(path)
    if not path.exists():
        raise ModelError(f"{path}: no such file")
    try:
        model = onnx.load(str(path))
    except Exception as e:  # protobuf raises several kinds of errors on a file that is not ONNX
        raise ModelError(f"{path}: not a readable ONNX model ({type(e).__name__}: {str(e)[:120]})") from None
    graph = model.graph
    if not graph.node:
        raise ModelError(f"{path}: not a readable ONNX model (the graph has no nodes)")
    consts = {t.name: numpy_helper.to_array(t) for t in graph.initializer}
    inputs = [i for i in graph.input if i.name not in consts]
    if len(inputs) != 1:
        names = [i.name for i in inputs]
        raise ModelError(f"{path}: the graph must have exactly one non-constant input, it has {names}")
    if len(graph.output) != 1:
        raise ModelError(f"{path}: the graph must have exactly one output, it has {len(graph.output)}")
    x = inputs[0]
    dims = x.type.tensor_type.shape.dim
    shape = [d.dim_value if d.dim_value > 0 else 1 for d in dims]
    input_shape = tuple(shape)

    chain = _Chain(path, x.name, shape)
    for node in graph.node:
        chain.step(node, consts)
    if chain.cur != graph.output[0].name:
        raise ModelError(f"{path}: the graph output {graph.output[0].name!r} is not the end of the layer chain")
    layers = chain.layers
    if not layers or not isinstance(layers[0], Dense):
        layers.insert(0, Dense(np.eye(chain.size0), np.zeros(chain.size0)))
    return Network(simplify(layers), input_shape, x.name, graph.output[0].name, str(path))


class _Chain:
    """The running state of the loader: current tensor, its shape, the layers so far."""

    def __init__(self, path, name, shape):
        self.path, self.cur, self.shape = path, name, list(shape)
        self.size0 = int(np.prod(shape))
        self.layers = []

    @property
    def size(self):
        return int(np.prod(self.shape))

    def fail(self, node, msg):
        raise ModelError(f"{self.path}: node {node.name or node.output[0]!r} ({node.op_type}): {msg}")

    def step(self, node, consts):
        import onnx

        op = node.op_type
        attrs = {a.name: onnx.helper.get_attribute_value(a) for a in node.attribute}
        ins = list(node.input)
        if op == "Constant":
            if "value" not in attrs:
                self.fail(node, "only Constant nodes with a tensor 'value' are supported")
            consts[node.output[0]] = onnx.numpy_helper.to_array(attrs["value"])
            return
        if op == "Shape" and ins[0] == self.cur:
            consts[node.output[0]] = np.array(self.shape, dtype=np.int64)
            return
        var = [i for i in ins if i and i not in consts]
        if not var:
            consts[node.output[0]] = self._fold(node, consts)
            return
        if len(var) > 1 or var[0] != self.cur:
            other = [v for v in var if v != self.cur]
            self.fail(node, f"input {other[0]!r} is neither a constant nor the previous layer's output; "
                            "only chains of layers are supported (no branches, no non-constant weights)")
        handler = _OPS.get(op)
        if handler is None:
            hint = " (export the logits, without the final Softmax)" if op in ("Softmax", "LogSoftmax") else ""
            self.fail(node, f"unsupported operator {op}{hint}; supported: {', '.join(sorted(_OPS))}")
        pos = ins.index(self.cur)
        args = [consts.get(i) if i else None for i in ins]
        handler(self, node, pos, args, attrs)
        if len(node.output) != 1 and op != "Dropout" and op != "BatchNormalization":
            self.fail(node, "nodes with several outputs are not supported")
        self.cur = node.output[0]

    def _fold(self, node, consts):
        from onnx.reference import ReferenceEvaluator

        try:
            feeds = {i: consts[i] for i in node.input if i}
            return ReferenceEvaluator(node).run(None, feeds)[0]
        except Exception as e:
            self.fail(node, f"could not evaluate this constant expression ({type(e).__name__})")

    def add(self, *layers):
        self.layers.extend(layers)

    def constant_vector(self, node, c):
        """A constant broadcast to the running tensor's shape, as a flat vector."""
        c = np.asarray(c, dtype=np.float64)
        try:
            if np.broadcast_shapes(c.shape, tuple(self.shape)) != tuple(self.shape):
                raise ValueError
        except ValueError:
            self.fail(node, f"constant of shape {list(c.shape)} does not broadcast to {self.shape}")
        return np.broadcast_to(c, self.shape).reshape(-1)


def _flat_dim(chain, node, axis_len):
    if chain.size != axis_len:
        chain.fail(node, f"expects {axis_len} input values, the previous layer gives {chain.size} "
                         f"(shape {chain.shape}); only batch-1 tensors are supported")


def _scaled(W, s):
    """``s * W`` and the row sums of its rounding error (zero when s is 1)."""
    if s == 1.0:
        return W, None
    sW = s * W
    return sW, np.abs(sW).sum(axis=1) * (U * SLACK) + TINY


def _op_gemm(chain, node, pos, args, attrs):
    alpha, beta = float(attrs.get("alpha", 1.0)), float(attrs.get("beta", 1.0))
    ta, tb = attrs.get("transA", 0), attrs.get("transB", 0)
    C = args[2] if len(args) > 2 else None
    if pos == 0:
        B = np.asarray(args[1], dtype=np.float64)
        B = B.T if tb else B  # (k, m)
        _flat_dim(chain, node, B.shape[0])
        W, w_err = _scaled(B.T, alpha)
        out_shape = [1, B.shape[1]]
    elif pos == 1:
        A = np.asarray(args[0], dtype=np.float64)
        A = A.T if ta else A  # (m, k)
        _flat_dim(chain, node, A.shape[1])
        W, w_err = _scaled(A, alpha)
        out_shape = [A.shape[0], 1]
    else:
        chain.fail(node, "the bias C must be a constant")
    m = W.shape[0]
    b, b_err = np.zeros(m), None
    if C is not None:
        Cv = np.asarray(C, dtype=np.float64)
        try:
            bc = np.broadcast_to(Cv, out_shape).reshape(-1)
        except ValueError:
            chain.fail(node, f"bias of shape {list(Cv.shape)} does not broadcast to {out_shape}")
        b = beta * bc
        if beta != 1.0:
            b_err = np.abs(b) * (U * SLACK) + TINY
    chain.add(Dense(W, b, w_err, b_err))
    chain.shape = out_shape


def _op_matmul(chain, node, pos, args, attrs):
    if pos == 0:  # x · W
        W = np.asarray(args[1], dtype=np.float64)
        if W.ndim != 2:
            chain.fail(node, f"weight must be a matrix, got shape {list(W.shape)}")
        if chain.shape[-1] != W.shape[0]:
            chain.fail(node, f"input shape {chain.shape} does not fit weight shape {list(W.shape)}")
        _flat_dim(chain, node, W.shape[0])
        chain.add(Dense(W.T, np.zeros(W.shape[1])))
        chain.shape = chain.shape[:-1] + [W.shape[1]]
    else:  # W · x
        W = np.asarray(args[0], dtype=np.float64)
        if W.ndim != 2:
            chain.fail(node, f"weight must be a matrix, got shape {list(W.shape)}")
        _flat_dim(chain, node, W.shape[1])
        chain.add(Dense(W, np.zeros(W.shape[0])))
        chain.shape = [W.shape[0]] if len(chain.shape) == 1 else [W.shape[0], 1]


def _op_add(chain, node, pos, args, attrs):
    c = chain.constant_vector(node, args[1 - pos])
    chain.add(Dense(np.eye(chain.size), c))


def _op_sub(chain, node, pos, args, attrs):
    c = chain.constant_vector(node, args[1 - pos])
    if pos == 0:  # x - c
        chain.add(Dense(np.eye(chain.size), -c))
    else:  # c - x
        chain.add(Dense(-np.eye(chain.size), c))


def _op_mul(chain, node, pos, args, attrs):
    c = chain.constant_vector(node, args[1 - pos])
    chain.add(Dense(np.diag(c), np.zeros(chain.size)))


def _op_div(chain, node, pos, args, attrs):
    if pos != 0:
        chain.fail(node, "division by the running tensor is not an affine map")
    c = chain.constant_vector(node, args[1])
    if np.any(c == 0):
        chain.fail(node, "division by zero")
    inv = 1.0 / c  # rounded: off by at most half an ulp of 1/c
    chain.add(Dense(np.diag(inv), np.zeros(chain.size), np.abs(inv) * (U * SLACK) + TINY, None))


def _op_batchnorm(chain, node, pos, args, attrs):
    if pos != 0 or any(a is None for a in args[1:5]):
        chain.fail(node, "scale, bias, mean and variance must be constants")
    if len(chain.shape) < 2:
        chain.fail(node, f"needs a (batch, channels, ...) input, got shape {chain.shape}")
    eps = float(attrs.get("epsilon", 1e-5))
    scale, bias, mean, var = (np.asarray(a, dtype=np.float64).reshape(-1) for a in args[1:5])
    channels = chain.shape[1]
    if scale.size != channels:
        chain.fail(node, f"has {scale.size} channels, the input has {channels}")
    s = scale / np.sqrt(var + eps)  # three rounded operations: relative error below 4u
    t = bias - mean * s
    per = chain.size // channels
    s_f, t_f = np.repeat(s, per), np.repeat(t, per)
    w_err = np.abs(s_f) * (8 * U) + TINY
    b_err = (np.abs(np.repeat(mean, per) * s_f) * (10 * U) + np.abs(t_f) * (2 * U)) * SLACK + TINY
    chain.add(Dense(np.diag(s_f), t_f, w_err, b_err))


def _activation(layer_of):
    def op(chain, node, pos, args, attrs):
        chain.add(layer_of(attrs))
    return op


def _op_flatten(chain, node, pos, args, attrs):
    axis = attrs.get("axis", 1)
    axis = axis if axis >= 0 else len(chain.shape) + axis
    chain.shape = [int(np.prod(chain.shape[:axis])), int(np.prod(chain.shape[axis:]))]


def _op_reshape(chain, node, pos, args, attrs):
    target = args[1]
    if target is None:
        chain.fail(node, "the target shape must be a constant")
    try:
        chain.shape = list(np.empty(chain.shape).reshape([int(t) for t in target]).shape)
    except ValueError:
        chain.fail(node, f"cannot reshape {chain.shape} to {list(target)}")


def _op_squeeze(chain, node, pos, args, attrs):
    axes = attrs.get("axes", args[1] if len(args) > 1 else None)
    dummy = np.empty(chain.shape)
    chain.shape = list(np.squeeze(dummy, axis=None if axes is None else tuple(int(a) for a in axes)).shape)


def _op_unsqueeze(chain, node, pos, args, attrs):
    axes = attrs.get("axes", args[1] if len(args) > 1 else None)
    dummy = np.empty(chain.shape)
    for a in sorted(int(a) if a >= 0 else int(a) + len(chain.shape) + len(axes) for a in axes):
        dummy = np.expand_dims(dummy, a)
    chain.shape = list(dummy.shape)


def _op_identity(chain, node, pos, args, attrs):
    pass


_OPS = {
    "Gemm": _op_gemm,
    "MatMul": _op_matmul,
    "Add": _op_add,
    "Sub": _op_sub,
    "Mul": _op_mul,
    "Div": _op_div,
    "BatchNormalization": _op_batchnorm,
    "Relu": _activation(lambda a: ReLU()),
    "LeakyRelu": _activation(lambda a: LeakyReLU(float(a.get("alpha", 0.01)))),
    "Tanh": _activation(lambda a: Tanh()),
    "Sigmoid": _activation(lambda a: Sigmoid()),
    "Flatten": _op_flatten,
    "Reshape": _op_reshape,
    "Squeeze": _op_squeeze,
    "Unsqueeze": _op_unsqueeze,
    "Identity": _op_identity,
    "Dropout": _op_identity,
}
