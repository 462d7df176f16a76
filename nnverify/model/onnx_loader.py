"""Read an ONNX file into the explicit network model.

The graph must be a chain: each node takes the running tensor (the one value that depends on the
input) and constants. Constants are initializers, ``Constant`` nodes, nodes whose inputs are all
constants (evaluated by ONNX's reference runtime, only where that is exact) and ``Shape`` of the
running tensor. Shapes are tracked for batch-1 tensors only: a reshape never moves values, so the
verifier works on the flat vector. Weights are read as ``onnx.numpy_helper.to_array`` reads them (through
:mod:`nnverify.model.onnx_proto`, which spares the package's import time) and widened to float64, which
is exact. Anything that cannot be read exactly is refused: operators of other domains,
attributes the loader does not read, training-mode nodes, constants computed with rounding.
"""

from __future__ import annotations

import math
from functools import lru_cache
from pathlib import Path

import numpy as np

from nnverify.errors import ModelError
from nnverify.model.load import file_sha256
from nnverify.model.network import Dense, Network, simplify
from nnverify.model.onnx_graph import lift
from nnverify.model.onnx_ops import EITHER_SIDE, OPS
from nnverify.model.onnx_proto import api

_STANDARD = ("", "ai.onnx")
MAX_INPUTS = 10_000_000  # input values of a model
MAX_SQUARE = 16_384  # element-wise ops become diagonal n x n layers (2 GiB at this size)
_FLOAT_INPUTS = ("FLOAT", "DOUBLE", "FLOAT16", "BFLOAT16")
# Constant expressions that are exact whatever the element type (data movement, comparisons, ...);
# any other one is folded only when all its inputs and outputs are integers.
_EXACT_FOLDS = frozenset({
    "Constant", "Identity", "Cast", "CastLike", "Reshape", "Flatten", "Squeeze", "Unsqueeze", "Transpose",
    "Concat", "Split", "Slice", "Gather", "GatherElements", "Expand", "Tile", "Shape", "Size",
    "ConstantOfShape", "Neg", "Abs", "Max", "Min", "Relu", "Sign", "Floor", "Ceil", "Round", "Equal", "Less",
    "Greater", "LessOrEqual", "GreaterOrEqual", "Not", "And", "Or", "Where",
})


def load_onnx(path, output: str | None = None) -> Network:
    """The network of an ONNX file, from its input to ``output``: the graph's one output when it has
    one, else the output (or any tensor) of that name. Nodes that do not feed it are dropped unread
    (a policy's value head, its log-probabilities, dead branches)."""
    path = Path(path)
    model = _read(path)
    graph = model.graph
    out = _chosen_output(path, graph, output)
    consts = _initializers(path, graph)
    nodes = _feeding(_static_shapes(model, consts), out)
    x, shape = _the_input(path, graph, consts)
    opset = _opset(path, model)
    _single_assignment(path, graph)
    given = dict(consts)
    try:
        layers = _chain(path, nodes, consts, x.name, shape, opset, model.functions, out)
    except ModelError:  # not a chain, or a chain with a step only the graph reader takes (Slice, Concat ...)
        layers = lift(path, nodes, given, x.name, shape, opset, model.functions, out, _Chain)
    return Network(layers, tuple(shape), x.name, out, str(path), file_sha256(path))


def _chain(path, nodes, consts, name, shape, opset, functions, out) -> tuple:
    """The layers of a graph that is a chain (every node on the running tensor and constants), fused."""
    chain = _Chain(path, name, shape, opset, functions)
    for node in nodes:
        chain.step(node, consts)
    if chain.cur != out:
        why = "is a constant: it does not depend on the input" if out in consts else "is not the end of the layer chain"
        raise ModelError(f"{path}: the graph output {out!r} {why}")
    layers = chain.layers
    if not layers or not isinstance(layers[0], Dense):
        layers.insert(0, Dense(np.eye(_square(path, chain.size0, "the identity before the first activation")),
                               np.zeros(chain.size0)))
    try:
        return simplify(layers)
    except ModelError as e:
        raise ModelError(f"{path}: fusing consecutive affine layers: {e}") from None


def _read(path):
    if not path.exists():
        raise ModelError(f"{path}: no such file")
    if path.is_dir():
        raise ModelError(f"{path}: is a directory, not an ONNX file")
    if path.stat().st_size == 0:
        raise ModelError(f"{path}: the file is empty (0 bytes)")
    try:
        model = api().load(path)
    except Exception as e:
        raise ModelError(f"{path}: not a readable ONNX model ({type(e).__name__}: {str(e)[:120]})") from None
    graph = model.graph
    if not graph.node:
        raise ModelError(f"{path}: not a readable ONNX model (the graph has no nodes)")
    if not graph.output:
        raise ModelError(f"{path}: the graph has no output")
    if graph.sparse_initializer:
        names = [t.values.name for t in graph.sparse_initializer]
        raise ModelError(f"{path}: sparse initializers ({names}) are not supported; store the weights densely")
    return model


def _chosen_output(path, graph, output) -> str:
    """The name of the tensor to verify: ``output``, or the graph's only output."""
    names = [o.name for o in graph.output]
    listed = ", ".join(repr(n) for n in names)
    produced = {o for node in graph.node for o in node.output if o} | {t.name for t in graph.initializer}
    if output is None:
        if len(names) != 1:
            raise ModelError(f"{path}: the graph has {len(names)} outputs ({listed}); choose the one to verify "
                             "with --output NAME (load_model(path, output=NAME))")
        output = names[0]
    elif output not in names and output not in produced:
        raise ModelError(f"{path}: no output or tensor named {output!r}; the graph's outputs are {listed}")
    if output not in produced and output not in {i.name for i in graph.input}:
        raise ModelError(f"{path}: no node computes the output {output!r}")
    return output


def _static_shapes(model, consts) -> list:
    """The graph's nodes, with every ``Shape`` of a tensor off the input's path whose shape ONNX's
    shape inference fixes (every dimension known) replaced by that constant: the branch it measured
    is then not read. (Torch's exporter measures a distribution's scale that way to broadcast the mean
    of a deterministic action.)"""
    nodes = list(model.graph.node)
    inputs = {i.name for i in model.graph.input}
    shapes = [n for n in nodes if n.op_type == "Shape" and n.input and n.input[0] not in inputs]
    if not shapes:
        return nodes
    try:
        onnx = api().full()
        clean = onnx.ModelProto()
        clean.CopyFrom(model)
        del clean.graph.value_info[:]  # the file's own shape annotations are not trusted: inferred afresh
        for o in clean.graph.output:
            o.type.tensor_type.ClearField("shape")
        inferred = onnx.shape_inference.infer_shapes(clean, strict_mode=True, data_prop=True)
    except Exception:  # inference is an aid: without it (or when it finds a conflict) the nodes stay as they are
        return nodes
    chosen = {id(n) for n in shapes}  # the node objects of ``nodes`` (protobuf == would compare whole messages)
    known = {}
    for v in [*inferred.graph.value_info, *inferred.graph.output, *inferred.graph.input]:
        t = v.type.tensor_type
        if t.HasField("shape") and all(d.HasField("dim_value") and d.dim_value > 0 for d in t.shape.dim):
            known[v.name] = [int(d.dim_value) for d in t.shape.dim]
    out = []
    for n in nodes:
        src = n.input[0] if n.op_type == "Shape" and n.input else None
        if id(n) in chosen and src in known and not n.attribute and n.output and n.output[0]:
            consts[n.output[0]] = np.array(known[src], dtype=np.int64)
        else:
            out.append(n)
    return out


def _feeding(nodes, out) -> list:
    """The nodes that ``out`` depends on, in the graph's order."""
    needed, keep = {out}, []
    for node in reversed(nodes):
        if any(o in needed for o in node.output):
            keep.append(node)
            needed.update(i for i in node.input if i)
    return keep[::-1]


def _opset(path, model) -> int:
    versions = [int(o.version) for o in model.opset_import if o.domain in _STANDARD]
    if not versions:
        raise ModelError(f"{path}: the model declares no opset version for the standard ONNX domain "
                         "(opset_import); the meaning of its operators depends on it")
    latest = api().opset_version()
    if versions[0] > latest:
        raise ModelError(f"{path}: opset {versions[0]} is newer than the opsets this onnx package knows "
                         f"(up to {latest}); upgrade onnx")
    return versions[0]


def _initializers(path, graph) -> dict:
    consts = {}
    for t in graph.initializer:
        try:
            consts[t.name] = api().to_array(t)
        except Exception as e:
            raise ModelError(f"{path}: initializer {t.name!r} cannot be read "
                             f"({type(e).__name__}: {str(e)[:120]})") from None
    return consts


def _the_input(path, graph, consts):
    """The one non-constant input and its shape; an unknown first dimension (of a matrix or larger) is
    the batch: 1."""
    inputs = [i for i in graph.input if i.name not in consts]
    if len(inputs) != 1:
        raise ModelError(f"{path}: the graph must have exactly one non-constant input, "
                         f"it has {[i.name for i in inputs]}")
    x = inputs[0]
    where = f"{path}: input {x.name!r}"
    if not x.type.HasField("tensor_type"):
        raise ModelError(f"{where} is not a tensor")
    t = x.type.tensor_type
    kind = api().TensorProto.DataType.Name(t.elem_type)
    if kind not in _FLOAT_INPUTS:
        raise ModelError(f"{where} has element type {kind}; nnverify reads models of real-valued inputs "
                         f"({', '.join(_FLOAT_INPUTS)})")
    if not t.HasField("shape"):
        raise ModelError(f"{where} has no shape; export the model with its input shape")
    dims = [d.dim_value if d.HasField("dim_value") and d.dim_value > 0 else None for d in t.shape.dim]
    if len(dims) >= 2 and dims[0] is None:
        dims[0] = 1
    for i, (d, proto) in enumerate(zip(dims, t.shape.dim)):
        if d is None:
            name = f" ({proto.dim_param!r})" if proto.dim_param else ""
            raise ModelError(f"{where}: dimension {i}{name} is unknown; nnverify needs the input shape, "
                             "with every dimension fixed but the first (batch) one")
    if math.prod(dims) > MAX_INPUTS:
        raise ModelError(f"{where} has {math.prod(dims)} values; nnverify verifies at most {MAX_INPUTS} inputs")
    return x, dims


def _single_assignment(path, graph):
    """ONNX graphs assign each name once (onnxruntime refuses ``Relu(y) -> y``): so must ours."""
    seen = {i.name for i in graph.input} | {t.name for t in graph.initializer}
    for node in graph.node:
        for name in node.output:
            if name and name in seen:
                raise ModelError(f"{path}: node {node.name or name!r} ({node.op_type}) assigns {name!r}, which "
                                 "is already defined; an ONNX graph assigns each name once")
            seen.add(name)


def _square(where, n, what):
    """``n``, when an ``n x n`` matrix for ``what`` fits MAX_SQUARE; else a ModelError."""
    if n > MAX_SQUARE:
        raise ModelError(f"{where}: {what} on {n} values would be a {n} x {n} matrix; at most {MAX_SQUARE} "
                         "values are supported there")
    return n


class _Chain:
    """The running state of the loader: current tensor, its shape, the layers so far."""

    def square(self, node, diag):
        """``diag``, when a diagonal layer of its size fits (element-wise ops become n x n matrices)."""
        _square(self.path, diag.size, f"node {node.name or node.output[0]!r} ({node.op_type})")
        return diag

    def __init__(self, path, name, shape, opset, functions):
        self.path, self.cur, self.shape, self.opset = path, name, list(shape), opset
        self.shape0, self.size0 = tuple(shape), math.prod(shape)
        self.functions = {("" if f.domain in _STANDARD else f.domain, f.name) for f in functions}
        self.layers = []

    @property
    def size(self):
        return math.prod(self.shape)

    def fail(self, node, msg):
        label = node.name or next((o for o in node.output if o), "(unnamed)")
        raise ModelError(f"{self.path}: node {label!r} ({node.op_type}): {msg}")

    def step(self, node, consts):
        self._check_node(node)
        if node.op_type == "Shape" and node.input and node.input[0] == self.cur:
            attrs = self.check_schema(node, {"start", "end"})
            consts[node.output[0]] = np.array(self.shape[attrs.get("start", 0):attrs.get("end")], dtype=np.int64)
        elif all(not i or i in consts for i in node.input):
            self._fold(node, consts)
        else:
            handler, known = self._link(node, consts)
            attrs = self.check_schema(node, known)
            args = [None if not i or i == self.cur else self.constant(node, i, consts[i]) for i in node.input]
            with np.errstate(over="ignore", invalid="ignore"):  # a weight that overflows is refused by Dense
                handler(self, node, list(node.input).index(self.cur), args, attrs)
            self.cur = node.output[0]

    def _link(self, node, consts):
        """The handler of a node on the running tensor, once the node is checked to be a link of the chain."""
        op, ins = node.op_type, list(node.input)
        other = [i for i in ins if i and i not in consts and i != self.cur]
        if other:
            self.fail(node, f"input {other[0]!r} is neither a constant nor the previous layer's output; "
                            "only chains of layers are supported (no branches, no non-constant weights)")
        if ins.count(self.cur) > 1:
            self.fail(node, f"uses the running tensor {self.cur!r} more than once (x {op} x); "
                            "only one input of a node may depend on the model input")
        if op not in OPS:
            hint = ""
            if op in ("ArgMax", "ReduceLogSumExp") and node.input:  # a policy head: the logits
                hint = (f" (comparisons of its outputs are those of its input, the logits: verify that tensor with "
                        f"--output {node.input[0]})")
            self.fail(node, f"unsupported operator {op}{hint}; supported: {', '.join(sorted(OPS))}")
        if len([o for o in node.output if o]) > 1 and op != "Dropout":
            bn = op == "BatchNormalization"
            hint = " (a BatchNormalization with statistics outputs is in training mode)" if bn else ""
            self.fail(node, f"nodes with several outputs are not supported{hint}")
        if ins.index(self.cur) != 0 and op not in EITHER_SIDE:
            self.fail(node, "the running tensor must be the first input")
        return OPS[op]

    def _check_node(self, node):
        if node.domain not in _STANDARD:
            self.fail(node, f"is in domain {node.domain!r}; nnverify reads operators of the standard ONNX domain "
                            "only (custom operators and model-local functions are not interpreted)")
        if ("", node.op_type) in self.functions:
            self.fail(node, "calls a model-local function of that name, which nnverify does not interpret")
        if not node.output or not node.output[0]:
            self.fail(node, "has no output")

    def check_schema(self, node, known) -> dict:
        """The node's attributes, once checked: refuse every attribute the loader does not read
        (``consumed_inputs`` is a legacy memory hint) and a node that its opset does not define as
        written (number of inputs, attribute names and types)."""
        onnx = api()
        unknown = sorted({a.name for a in node.attribute} - set(known) - {"consumed_inputs"})
        if unknown:
            read = ", ".join(sorted(known)) or "none"
            self.fail(node, f"attribute {unknown[0]!r} is not supported (nnverify reads: {read})")
        schema = _schema(node.op_type, self.opset)
        if schema is None:
            self.fail(node, f"is not an operator of opset {self.opset}")
        min_input, max_input, attributes = schema
        if not min_input <= len(node.input) <= max_input:
            self.fail(node, f"has {len(node.input)} inputs; at opset {self.opset} it takes {min_input} "
                            f"to {max_input}")
        for a in node.attribute:
            declared = attributes.get(a.name)
            if declared is None:
                self.fail(node, f"attribute {a.name!r} is not defined for {node.op_type} at opset {self.opset}")
            if declared[0] != a.type:
                got = onnx.AttributeProto.AttributeType.Name(a.type)
                self.fail(node, f"attribute {a.name!r} is a {got}, {node.op_type} expects a {declared[1]}")
        try:
            return {a.name: onnx.attribute_value(a) for a in node.attribute}
        except ValueError as e:  # a reference to a function's attribute, an unknown attribute type
            self.fail(node, str(e))

    def constant(self, node, name, value) -> np.ndarray:
        """A constant input as float64, refused unless that is exact and finite."""
        a = np.asarray(value)
        kind = a.dtype.kind
        if kind not in "fiubV":  # V: the 4- to 16-bit types of ml_dtypes (bfloat16, float8, int4)
            self.fail(node, f"input {name!r} has element type {a.dtype.name}, not real numbers")
        if kind in "iu" and a.size and (a.min() < -2**53 or a.max() > 2**53):
            self.fail(node, f"input {name!r} holds integers beyond 2**53, which float64 does not represent exactly")
        w = a.astype(np.float64)
        if not np.all(np.isfinite(w)):
            self.fail(node, f"input {name!r} has NaN or infinite values")
        return w

    def _fold(self, node, consts):
        feeds = {i: consts[i] for i in node.input if i}
        try:
            outs = _evaluate(node, feeds, self.opset)
        except Exception as e:
            self.fail(node, f"could not evaluate this constant expression ({type(e).__name__}: {str(e)[:120]})")
        integer = all(np.asarray(v).dtype.kind in "iub" for v in [*feeds.values(), *outs])
        if node.op_type not in _EXACT_FOLDS and not integer:
            self.fail(node, "computes a constant with floating-point arithmetic, whose rounding nnverify does not "
                            "bound; store the result as a weight (torch.onnx.export folds constants, so does onnxsim)")
        consts.update(zip([o for o in node.output if o], outs))

    def add(self, node, kind, *args):
        """Append the layer ``kind(*args)``; its own complaints (a NaN weight ...) name the node."""
        try:
            layer = kind(*args)
        except ModelError as e:
            self.fail(node, str(e))
        self.layers.append(layer)

    def broadcast(self, node, c):
        """A constant broadcast with the running tensor, as a flat vector; the values must not repeat."""
        try:
            out = list(np.broadcast_shapes(c.shape, tuple(self.shape)))
        except ValueError:
            out = None
        if out is None or math.prod(out) != self.size:
            self.fail(node, f"constant of shape {list(c.shape)} does not broadcast to {self.shape}")
        self.shape = out
        return np.broadcast_to(c, out).reshape(-1)


@lru_cache(maxsize=None)
def _schema(op_type: str, opset: int):
    """``(min_input, max_input, {attribute: (type number, type name)})`` of an operator at an opset, or
    None when the opset does not define it (looked up once: a lookup costs about a millisecond)."""
    onnx = api()
    try:
        schema = onnx.get_schema(op_type, opset)
    except onnx.SchemaError:
        return None
    return (schema.min_input, schema.max_input,
            {name: (int(a.type), a.type.name) for name, a in schema.attributes.items()})


def _evaluate(node, feeds, opset) -> list:
    """The outputs of one node on constant inputs: a ``Constant`` holding a tensor or numbers is read
    as it is; any other node is run by ONNX's reference runtime at the model's opset."""
    if node.op_type == "Constant" and len(node.attribute) == 1:
        a = node.attribute[0]
        value = api().attribute_value(a)
        if a.name == "value":
            return [api().to_array(value)]
        if a.name in ("value_float", "value_floats"):
            return [np.array(value, dtype=np.float32)]
        if a.name in ("value_int", "value_ints"):
            return [np.array(value, dtype=np.int64)]
    api().full()
    from onnx import NodeProto, helper
    from onnx.reference import ReferenceEvaluator

    plain = NodeProto()
    plain.CopyFrom(node)
    plain.domain = ""
    graph = helper.make_graph([plain], "fold", [helper.make_empty_tensor_value_info(i) for i in feeds],
                              [helper.make_empty_tensor_value_info(o) for o in node.output if o])
    return ReferenceEvaluator(graph, opsets={"": opset}).run(None, feeds)
