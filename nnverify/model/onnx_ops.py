"""The ONNX operators the loader reads, one handler each, found through :data:`OPS`.

A handler is ``f(chain, node, pos, args, attrs)``: ``chain`` is the loader's running state (the current
tensor, its shape and the layers so far, see :mod:`nnverify.model.onnx_loader`), ``pos`` the position of
the running tensor among the node's inputs, ``args`` the constant inputs and ``attrs`` the node's
attributes. Each appends the exact layers of its operator to the chain, or refuses with the node named.
"""

from __future__ import annotations

import math

import numpy as np

from nnverify.fparith import SLACK, TINY, U
from nnverify.model.network import Dense, LeakyReLU, ReLU, Sigmoid, Softmax, Tanh

_EPSILON = float(np.float32(1e-5))  # ONNX attributes are float32: these are their defaults
_LEAK = float(np.float32(0.01))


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
    """``Y = alpha A' B' + beta C`` with ``A' = A^T`` if transA (``B'`` likewise); the running tensor is a
    row ``A`` (``A'`` of shape (1, k)) or a column ``B`` (``B'`` of shape (k, 1))."""
    if pos == 2:
        chain.fail(node, "the bias C must be a constant")
    const = args[1 - pos]
    a, b = (chain.shape, list(const.shape)) if pos == 0 else (list(const.shape), chain.shape)
    if len(a) != 2 or len(b) != 2:
        chain.fail(node, f"A and B must each be a matrix, got shapes {a} and {b}")
    ta, tb = bool(attrs.get("transA", 0)), bool(attrs.get("transB", 0))
    a, b = (a[::-1] if ta else a), (b[::-1] if tb else b)
    if a[1] != b[0]:
        chain.fail(node, f"A' of shape {a} and B' of shape {b} do not multiply (transA={int(ta)}, transB={int(tb)})")
    if (a[0] if pos == 0 else b[1]) != 1:
        chain.fail(node, f"the input of shape {chain.shape} is not a single row or column; "
                         "only batch-1 tensors are supported")
    W = (const.T if tb else const).T if pos == 0 else (const.T if ta else const)
    W, w_err = _scaled(W, float(attrs.get("alpha", 1.0)))
    out_shape = [a[0], b[1]]
    b_vec, b_err, beta = np.zeros(W.shape[0]), None, float(attrs.get("beta", 1.0))
    if len(args) > 2 and args[2] is not None:
        try:
            b_vec = beta * np.broadcast_to(args[2], out_shape).reshape(-1)
        except ValueError:
            chain.fail(node, f"bias of shape {list(args[2].shape)} does not broadcast to {out_shape}")
        if beta != 1.0:
            b_err = np.abs(b_vec) * (U * SLACK) + TINY
    chain.add(node, Dense, W, b_vec, w_err, b_err)
    chain.shape = out_shape


def _op_matmul(chain, node, pos, args, attrs):
    """``x W`` (the running tensor's last axis contracted) or ``W x`` (its second-to-last, or its only one)."""
    W, s = args[1 - pos], chain.shape
    if W.ndim != 2:
        chain.fail(node, f"weight must be a matrix, got shape {list(W.shape)}")
    k = W.shape[0] if pos == 0 else W.shape[1]
    inner = s[-1] if s and (pos == 0 or len(s) == 1) else (s[-2] if len(s) > 1 else None)
    if inner != k:
        chain.fail(node, f"input shape {s} does not fit weight shape {list(W.shape)}")
    _flat_dim(chain, node, k)
    if pos == 0:
        chain.add(node, Dense, W.T, np.zeros(W.shape[1]))
        chain.shape = s[:-1] + [W.shape[1]]
    else:
        chain.add(node, Dense, W, np.zeros(W.shape[0]))
        chain.shape = [W.shape[0]] if len(s) == 1 else s[:-2] + [W.shape[0], s[-1]]


def _op_add_sub_mul(chain, node, pos, args, attrs):
    """``x + c``, ``x - c``, ``c - x`` or ``c x``: a diagonal Dense layer."""
    c = chain.broadcast(node, args[1 - pos])
    one = np.ones(chain.size)
    diag, bias = {"Add": (one, c), "Sub": (one, -c) if pos == 0 else (-one, c), "Mul": (c, 0 * one)}[node.op_type]
    chain.add(node, Dense, np.diag(chain.square(node, diag)), bias)


def _op_div(chain, node, pos, args, attrs):
    if pos != 0:
        chain.fail(node, "division by the running tensor is not an affine map")
    c = chain.broadcast(node, args[1])
    if np.any(c == 0):
        chain.fail(node, "division by zero")
    inv = 1.0 / c  # rounded: off by at most half an ulp of 1/c
    chain.add(node, Dense, np.diag(chain.square(node, inv)), np.zeros(chain.size), np.abs(inv) * (U * SLACK) + TINY, None)


def _inference_only(chain, node, attrs):
    """Before opset 7, BatchNormalization and Dropout run in training mode unless ``is_test=1``."""
    if not attrs.get("is_test", 0 if chain.opset < 7 else 1):
        chain.fail(node, "is in training mode (is_test=0, the default before opset 7); set is_test=1 or "
                         "export the model in inference mode (model.eval())")


def _fold_batchnorm(scale, bias, mean, var, eps):
    """``y = s x + t`` with ``s = scale / sqrt(var + eps)``, ``t = bias - mean s``, computed in float64,
    and bounds ``e_s``, ``e_t`` of their distance to the exact ``S``, ``T`` (``u = 2**-53``, ``η`` the
    smallest subnormal).

    ``s = fl(scale / fl(sqrt(fl(var + eps))))``: a sum (exact when its result is subnormal), a square
    root (whose result is normal) and a quotient, each rounded once, so
    ``s = S (1 + d3) / (sqrt(1 + d1) (1 + d2)) + δ`` with ``|d_i| <= u`` and ``|δ| <= η/2`` (a subnormal
    quotient): ``|s - S| <= 3u |s| + η <= e_s = 8u |s| + TINY``.

    ``t = fl(bias - p)`` with ``p = fl(mean s)``: ``|p - mean s| <= u |p| + η/2`` and
    ``|t - (bias - p)| <= u |t|``, so ``|t - T| <= |mean| e_s + u (|p| + |t|) + η/2 <= e_t``; ``e_t``
    takes ``2u`` and ``SLACK`` for the rounding of its own computation and ``TINY`` for the η's.
    """
    s = scale / np.sqrt(var + eps)
    p = mean * s
    t = bias - p
    e_s = np.abs(s) * (8 * U) + TINY
    e_t = (np.abs(mean) * e_s + (np.abs(p) + np.abs(t)) * (2 * U)) * SLACK + TINY
    return s, t, e_s, e_t


def _per_channel(shape, v):
    """A per-channel vector broadcast along axis 1 of ``shape`` (N, C, ...), flattened row-major."""
    return np.broadcast_to(v.reshape([1, -1] + [1] * (len(shape) - 2)), shape).reshape(-1)


def _op_batchnorm(chain, node, pos, args, attrs):
    if attrs.get("training_mode", 0):
        chain.fail(node, "training_mode=1: it normalises with the batch's own statistics, which is not a fixed "
                         "affine map; export the model in inference mode (model.eval())")
    _inference_only(chain, node, attrs)
    if not attrs.get("spatial", 1):
        chain.fail(node, "spatial=0 (statistics per activation, not per channel) is not supported")
    if any(a is None for a in args[1:5]):
        chain.fail(node, "scale, bias, mean and variance must be constants")
    if len(chain.shape) < 2:
        chain.fail(node, f"needs a (batch, channels, ...) input, got shape {chain.shape}")
    eps = float(attrs.get("epsilon", _EPSILON))
    scale, bias, mean, var = (a.reshape(-1) for a in args[1:5])
    channels = chain.shape[1]
    if any(v.size != channels for v in (scale, bias, mean, var)):
        chain.fail(node, f"has parameters of sizes {[v.size for v in (scale, bias, mean, var)]}, "
                         f"the input has {channels} channels")
    if np.any(var + eps <= 0):  # the sign of the rounded sum is the exact one
        chain.fail(node, "variance + epsilon is not positive for every channel")
    s, t, e_s, e_t = (_per_channel(chain.shape, v) for v in _fold_batchnorm(scale, bias, mean, var, eps))
    chain.add(node, Dense, np.diag(chain.square(node, s)), t, e_s, e_t)


def _op_dropout(chain, node, pos, args, attrs):
    _inference_only(chain, node, attrs)
    if len(args) > 2 and args[2] is not None and np.any(args[2]):
        chain.fail(node, "training_mode is true: it drops values at random; export the model in inference mode")


def _activation(kind, attr=None, default=None):
    def op(chain, node, pos, args, attrs):
        chain.add(node, kind, *([float(attrs.get(attr, default))] if attr else []))
    return op


def _op_softmax(chain, node, pos, args, attrs):
    """``Softmax``/``LogSoftmax`` over all the values of the running tensor (a policy's head: a batch-1
    tensor normalised along its one non-trivial axis). ONNX normalises along ``axis`` (default -1) since
    opset 13, and before it over the tensor flattened from ``axis`` (default 1) on; a softmax of several
    groups (a batch, or rows of a matrix) is refused."""
    rank = len(chain.shape)
    axis = int(attrs.get("axis", -1 if chain.opset >= 13 else 1))
    if not -rank <= axis < max(rank, 1):
        chain.fail(node, f"axis {axis} is out of range for a tensor of rank {rank}")
    axis %= max(rank, 1)
    group = (chain.shape[axis] if rank else 1) if chain.opset >= 13 else math.prod(chain.shape[axis:])
    if group != chain.size:
        chain.fail(node, f"normalises {chain.size // max(group, 1)} groups of {group} values (shape {chain.shape}, "
                         f"axis {axis}); nnverify reads a softmax over all the values of its input")
    chain.add(node, Softmax, node.op_type == "LogSoftmax")


def _op_flatten(chain, node, pos, args, attrs):
    rank, axis = len(chain.shape), int(attrs.get("axis", 1))
    if not -rank <= axis <= rank:
        chain.fail(node, f"axis {axis} is out of range for a tensor of rank {rank}")
    axis = axis + rank if axis < 0 else axis
    chain.shape = [math.prod(chain.shape[:axis]), math.prod(chain.shape[axis:])]


def _op_reshape(chain, node, pos, args, attrs):
    """ONNX's Reshape: a 0 copies the input's dimension (unless allowzero), one -1 takes what is left."""
    given = attrs.get("shape", args[1] if len(args) > 1 else None)  # an attribute before opset 5
    if given is None:
        chain.fail(node, "the target shape must be a constant")
    given = [int(t) for t in np.asarray(given).reshape(-1)]
    target = given if attrs.get("allowzero", 0) else \
        [chain.shape[i] if t == 0 and i < len(chain.shape) else t for i, t in enumerate(given)]
    rest = math.prod(t for t in target if t != -1)
    free = target.count(-1)
    if free > 1 or min(target, default=0) < -1 or rest == 0 or chain.size % rest or (not free and rest != chain.size):
        chain.fail(node, f"cannot reshape {chain.shape} to {given}")
    chain.shape = [chain.size // rest if t == -1 else t for t in target]


def _axes(attrs, args):
    """The ``axes`` attribute (before opset 13) or input, as ints; None if absent."""
    axes = attrs.get("axes", args[1] if len(args) > 1 else None)
    return None if axes is None else [int(a) for a in np.asarray(axes).reshape(-1)]


def _normal_axes(chain, node, axes, rank):
    bad = [a for a in axes if not -rank <= a < rank]
    if bad:
        chain.fail(node, f"axis {bad[0]} is out of range for rank {rank}")
    axes = [a % rank for a in axes]
    if len(set(axes)) != len(axes):
        chain.fail(node, f"axes {axes} name an axis twice")
    return axes


def _op_squeeze(chain, node, pos, args, attrs):
    axes = _axes(attrs, args)
    if axes == []:  # onnxruntime squeezes every axis of size 1, the reference runtime none
        chain.fail(node, "an empty axes list is read differently by different runtimes; give the axes")
    if axes is None:
        chain.shape = [d for d in chain.shape if d != 1]
        return
    axes = _normal_axes(chain, node, axes, len(chain.shape))
    wide = [a for a in axes if chain.shape[a] != 1]
    if wide:
        chain.fail(node, f"axis {wide[0]} has size {chain.shape[wide[0]]}, not 1")
    chain.shape = [d for i, d in enumerate(chain.shape) if i not in axes]


def _op_unsqueeze(chain, node, pos, args, attrs):
    axes = _axes(attrs, args)
    if not axes:
        chain.fail(node, "needs the axes to insert")
    shape = list(chain.shape)
    for a in sorted(_normal_axes(chain, node, axes, len(shape) + len(axes))):
        shape.insert(a, 1)
    chain.shape = shape


def _op_identity(chain, node, pos, args, attrs):
    pass


def _clamp(chain, node, lo, hi):
    """``min(max(x, lo), hi)`` element-wise (``lo``/``hi`` flat vectors, or None for no bound) as a
    chain of exact layers: ``max(x, lo) = lo + relu(x - lo)``, ``min(x, hi) = hi - relu(hi - x)`` and
    both ``hi - relu(hi - lo - relu(x - lo))``. The one rounded quantity, ``hi - lo``, carries its
    error (half an ulp) as the bias error of its layer."""
    n = chain.size
    eye = np.eye(chain.square(node, np.ones(n)).size)
    if lo is not None and hi is not None:
        if np.any(lo > hi):
            chain.fail(node, "has a lower bound above its upper bound")
        span = hi - lo
        chain.add(node, Dense, eye, -lo)
        chain.add(node, ReLU)
        chain.add(node, Dense, -eye, span, None, np.abs(span) * (U * SLACK) + TINY)
        chain.add(node, ReLU)
        chain.add(node, Dense, -eye, hi)
    elif lo is not None:
        chain.add(node, Dense, eye, -lo)
        chain.add(node, ReLU)
        chain.add(node, Dense, eye, lo)
    elif hi is not None:
        chain.add(node, Dense, -eye, hi)
        chain.add(node, ReLU)
        chain.add(node, Dense, -eye, hi)


def _op_clip(chain, node, pos, args, attrs):
    """``Clip(x, min, max)`` (inputs since opset 11, attributes before): :func:`_clamp`."""
    if chain.opset < 11:
        lo, hi = attrs.get("min"), attrs.get("max")
    else:
        lo = None if len(args) < 2 or args[1] is None else args[1]
        hi = None if len(args) < 3 or args[2] is None else args[2]
    bounds = []
    for v in (lo, hi):
        if v is None:
            bounds.append(None)
            continue
        v = np.asarray(v, dtype=np.float64).reshape(-1)
        if v.size != 1:
            chain.fail(node, f"min and max must be scalars, got {v.size} values")
        bounds.append(None if np.isinf(v[0]) else np.full(chain.size, v[0]))
    _clamp(chain, node, *bounds)


def _op_max_min(chain, node, pos, args, attrs):
    """``Max``/``Min`` of the running tensor and constants (their own maximum/minimum, exact, broadcast
    to it): :func:`_clamp` with one side."""
    consts = [chain.broadcast(node, a) for i, a in enumerate(args) if i != pos]
    if not consts:
        return  # Max(x) is x
    c = np.max(consts, axis=0) if node.op_type == "Max" else np.min(consts, axis=0)
    _clamp(chain, node, c if node.op_type == "Max" else None, c if node.op_type == "Min" else None)


def _op_expand(chain, node, pos, args, attrs):
    """``Expand`` of the running tensor to a constant shape it already has (broadcasting that does not
    repeat a value): the identity. Any real expansion repeats values: refused."""
    shape = [int(v) for v in np.asarray(args[1]).reshape(-1)]
    try:
        out = list(np.broadcast_shapes(tuple(chain.shape), tuple(shape)))
    except ValueError:
        out = None
    if out is None or math.prod(out) != chain.size:
        chain.fail(node, f"expands a tensor of shape {chain.shape} to {shape}, which repeats its values; "
                         "nnverify reads expansions that keep the number of values only")
    chain.shape = out


_REAL_TYPES = {1: "FLOAT", 11: "DOUBLE"}  # TensorProto.DataType codes


def _op_cast(chain, node, pos, args, attrs):
    """A cast of the running tensor to float32 or float64 (SB3's ``obs.float()``): the identity in the
    real-number semantics nnverify verifies (the rounding of a float32 inference is not modelled
    anywhere). A cast to float16 or bfloat16 saturates (float16 overflows past 65504) and rounds far
    more coarsely, and one to integers or booleans rounds or thresholds: refused."""
    to = attrs.get("to")
    if to not in _REAL_TYPES:
        from nnverify.model.onnx_proto import api

        try:
            kind = api().TensorProto.DataType.Name(to)
        except ValueError:
            kind = str(to)
        chain.fail(node, f"casts to element type {kind}; nnverify reads casts of the running tensor to FLOAT or "
                         "DOUBLE only (a cast to float16, bfloat16 or integers changes the values it verifies)")


EITHER_SIDE = frozenset({"Gemm", "MatMul", "Add", "Sub", "Mul", "Div", "Max", "Min"})
# operator -> (handler, the attributes it reads or knows to be harmless)
OPS = {
    "Gemm": (_op_gemm, {"alpha", "beta", "transA", "transB", "broadcast"}),
    "MatMul": (_op_matmul, set()),
    "Add": (_op_add_sub_mul, {"broadcast"}),  # broadcast=1 without axis (before opset 7): numpy's suffix rule
    "Sub": (_op_add_sub_mul, {"broadcast"}),
    "Mul": (_op_add_sub_mul, {"broadcast"}),
    "Div": (_op_div, {"broadcast"}),
    "BatchNormalization": (_op_batchnorm, {"epsilon", "momentum", "training_mode", "is_test", "spatial"}),
    "Relu": (_activation(ReLU), set()),
    "LeakyRelu": (_activation(LeakyReLU, "alpha", _LEAK), {"alpha"}),
    "Tanh": (_activation(Tanh), set()),
    "Sigmoid": (_activation(Sigmoid), set()),
    "Softmax": (_op_softmax, {"axis"}),
    "LogSoftmax": (_op_softmax, {"axis"}),
    "Flatten": (_op_flatten, {"axis"}),
    "Reshape": (_op_reshape, {"shape", "allowzero"}),
    "Squeeze": (_op_squeeze, {"axes"}),
    "Unsqueeze": (_op_unsqueeze, {"axes"}),
    "Identity": (_op_identity, set()),
    "Cast": (_op_cast, {"to", "saturate", "round_mode"}),
    "Expand": (_op_expand, set()),
    "Clip": (_op_clip, {"min", "max"}),
    "Max": (_op_max_min, set()),
    "Min": (_op_max_min, set()),
    "Dropout": (_op_dropout, {"ratio", "is_test", "seed"}),
}
