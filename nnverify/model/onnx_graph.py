"""Graphs that are not chains, lifted exactly into the chain model.

A graph with branches (a residual ``x + f(x)``, two heads concatenated, ``Max`` of two tensors, a
``Slice`` of a hidden layer) is still a composition of affine maps and element-wise activations, so it
becomes a :class:`~nnverify.model.network.Network` like any other, without any relaxation:

* a **state** vector ``s`` runs through the layers (at first the input). Every tensor of the graph that
  is affine in ``s`` is kept as ``T = W s + b`` with the error terms of a :class:`Dense` layer
  (``w_err``, ``b_err``); affine operators compose into it with :func:`~nnverify.model.network.compose`,
  which bounds the rounding of the fused weights, or exactly where the step is a selection (``Slice``,
  ``Concat``, ``Gather`` move values; nothing is rounded);
* the activations are scheduled as early as they can run (their **stage**: one more than the stage of
  their input). At each stage one Dense layer maps ``s`` to the new state, ``[what later stages still
  need; the activations' inputs]``, and one activation layer per kind acts on its own block of it (its
  ``units`` mask), passing everything else through unchanged. What is still needed (**liveness**) is
  carried either as the coordinates of ``s`` the live tensors depend on (exact rows of the identity)
  or as the live tensors themselves, whichever is smaller;
* ``max(a, b) = a + relu(b - a)`` and ``min(a, b) = a - relu(a - b)``, exactly;
* a last Dense layer maps the state to the output (none when the output is the last activation's
  block as it stands, so that a trailing tanh or softmax can be folded out of a property).

Dropping coordinates of ``s`` is exact: each tensor carries a structural support ``S`` (a boolean
matrix, composed as 0/1 matrices are) outside which both its stored and its real weights are zero, so
``w_err`` (a bound of the row sums of the real weights' distance to the stored ones) bounds them over
the kept coordinates as well.

What cannot be written this way is refused with the node named: products of two tensors that depend
on the input, indices that do, operators outside the loader's table. The single-tensor operators are
read by the chain loader's own handlers (:mod:`nnverify.model.onnx_ops`), with every check they make.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from nnverify.errors import ModelError
from nnverify.model.layers import ACTIVATIONS, Dense, ReLU, Softmax
from nnverify.model.network import FusionOverflow, compose
from nnverify.model.onnx_ops import OPS

# operators that only move values (their other inputs are constant indices, shapes or axes): read by
# running them on the indices of their input's values
MOVES = frozenset({"Slice", "Split", "Gather", "GatherElements", "Transpose", "Expand", "Tile", "Concat"})
# operators that combine several tensors that depend on the input, affinely or through ReLUs
COMBINE = frozenset({"Add", "Sub", "Sum", "Max", "Min"})
MAX_ENTRIES = 1 << 27  # values of one matrix of the lifting (1 GiB in float64)


@dataclass
class _Op:
    """One step of the lowered graph: ``aff`` (``out = dense(src)``), ``act`` (``out = layer(src)``,
    element-wise or a softmax of the whole tensor) or ``lin`` (``out_i = sum_t coef_t src[idx_t[i]] +
    const_i`` over the stacked sources, ``idx_t[i] = -1`` for no term)."""

    kind: str
    out: str
    srcs: tuple
    node: object
    dense: Dense | None = None
    layer: object = None
    terms: tuple = ()
    const: np.ndarray | None = None


@dataclass
class _Val:
    """A tensor affine in the state (of ``n`` values): ``W s + b`` with the error terms of a Dense layer
    and a structural support ``S``; or ``sel``, the rows of the identity it picks (kept unbuilt)."""

    n: int
    W: np.ndarray | None = None
    b: np.ndarray | None = None
    w_err: np.ndarray | None = None
    b_err: np.ndarray | None = None
    S: np.ndarray | None = None
    sel: np.ndarray | None = None
    size: int = field(init=False, default=0)

    def __post_init__(self):
        self.size = len(self.sel) if self.sel is not None else self.W.shape[0]
        if self.sel is not None:
            self.b = np.zeros(self.size)
            self.w_err = self.b_err = np.zeros(self.size)

    @classmethod
    def of(cls, n, dense: Dense, S):
        return cls(n, dense.W, dense.b, dense.w_err, dense.b_err, S)

    def matrix(self, where):
        """``W`` and ``S`` (built for a selection)."""
        if self.W is None:
            _entries(where, self.size, self.n)
            self.W = np.zeros((self.size, self.n))
            self.W[np.arange(self.size), self.sel] = 1.0
            self.S = self.W != 0
        return self.W, self.S

    def support(self, where) -> np.ndarray:
        """The coordinates of the state it may depend on (for its real weights too)."""
        if self.sel is not None:
            return np.unique(self.sel)
        return np.flatnonzero(self.matrix(where)[1].any(axis=0))

    def dense(self, where) -> Dense:
        return Dense(self.matrix(where)[0], self.b, self.w_err, self.b_err)

    def distinct_selection(self) -> bool:
        return self.sel is not None and np.unique(self.sel).size == self.sel.size

    def rows(self, idx, sign):
        """The rows ``idx`` times ``sign`` (+-1), exactly; a row ``-1`` is zero."""
        pick = np.maximum(idx, 0)
        zero = idx < 0
        if self.sel is not None and not np.any(zero) and np.all(sign == 1):
            return _Val(self.n, sel=self.sel[pick])
        W, S = self.matrix(None)
        keep = np.where(zero, 0.0, sign)
        return _Val(self.n, W[pick] * keep[:, None], self.b[pick] * keep, np.where(zero, 0.0, self.w_err[pick]),
                    np.where(zero, 0.0, self.b_err[pick]), S[pick] & ~zero[:, None])


def _entries(where, rows, cols):
    if rows * cols > MAX_ENTRIES:
        at = f"{where}: " if where else ""
        raise ModelError(f"{at}lifting this graph needs a {rows} x {cols} matrix; at most {MAX_ENTRIES} "
                         "values are supported")


def _stack(vals, n) -> _Val:
    if all(v.sel is not None for v in vals):
        return _Val(n, sel=np.concatenate([v.sel for v in vals]).astype(np.int64))
    mats = [v.matrix(None) for v in vals]
    return _Val(n, np.vstack([m[0] for m in mats]), np.concatenate([v.b for v in vals]),
                np.concatenate([v.w_err for v in vals]), np.concatenate([v.b_err for v in vals]),
                np.vstack([m[1] for m in mats]))


def _structure(dense: Dense) -> np.ndarray:
    """Where a layer's real weights may be non-zero: its non-zero weights, and every weight of a row
    whose weights carry an error term (a weight may have been rounded to 0)."""
    return (dense.W != 0) | (dense.w_err > 0)[:, None]


def _after(val: _Val, dense: Dense, where) -> _Val:
    """``dense`` applied to the tensor ``val``: exactly when ``val`` picks distinct coordinates of the
    state (the weights are moved, not multiplied; ``max|val| <= max|s|`` keeps ``w_err`` valid), else by
    :func:`~nnverify.model.network.compose`."""
    if val.distinct_selection():
        _entries(where, dense.out_size, val.n)
        W = np.zeros((dense.out_size, val.n))
        W[:, val.sel] = dense.W
        S = np.zeros(W.shape, dtype=bool)
        S[:, val.sel] = _structure(dense)
        return _Val(val.n, W, dense.b, dense.w_err, dense.b_err, S)
    first = val.dense(where)
    _entries(where, dense.out_size, val.n)
    try:
        fused = compose(first, dense)
    except FusionOverflow as e:
        raise ModelError(f"{where}: {e}") from None
    S = (_structure(dense).astype(np.float64) @ val.S.astype(np.float64)) > 0  # counts of paths: exact
    return _Val.of(val.n, fused, S)


class _Graph:
    """The lowered graph (:class:`_Op` steps) and the shapes of the tensors that depend on the input."""

    def __init__(self, path, opset, functions, chain_type):
        self.path, self.opset, self.functions, self.Chain = path, opset, functions, chain_type
        self.ops, self.shapes, self.fresh = [], {}, 0

    def chain(self, name):
        """A chain loader positioned on ``name``: its handlers read a single-tensor node."""
        return self.Chain(self.path, name, self.shapes[name], self.opset, self.functions)

    def temp(self, out):
        self.fresh += 1
        return f"{out}\x00{self.fresh}"

    def fail(self, node, msg):
        self.Chain(self.path, "", [], self.opset, self.functions).fail(node, msg)

    # ---- lowering one node ----
    def lower(self, node, consts):
        """Append the steps of ``node``; constants are folded into ``consts`` as the chain loader does."""
        probe = self.Chain(self.path, "", [], self.opset, self.functions)
        probe._check_node(node)
        var = [i for i in node.input if i and i not in consts]
        op = node.op_type
        unknown = [i for i in var if i not in self.shapes]
        if unknown:
            self.fail(node, f"input {unknown[0]!r} is neither a constant nor computed by a node nnverify reads")
        if not var:
            probe._fold(node, consts)
        elif op in MOVES:
            self._move(node, consts, var)
        elif op == "Neg" and len(var) == 1:
            self._lin(node, [var[0]], [(self._broadcast_index(var[0], self.shapes[var[0]]), -1.0)],
                      np.zeros(math.prod(self.shapes[var[0]])), self.shapes[var[0]])
        elif op in COMBINE and (len(var) > 1 or op in ("Sum",)):
            self._combine(node, consts)
        elif len(var) == 1 and list(node.input).count(var[0]) == 1:
            self._single(node, consts, var[0])
        elif op in ("Mul", "Div", "MatMul", "Gemm", "Pow", "Einsum"):
            self.fail(node, f"multiplies two tensors that depend on the model input ({' and '.join(var)}); a product "
                            "of such tensors is not an affine map, and nnverify bounds affine maps and activations only")
        elif op in OPS:
            self.fail(node, f"takes {len(var)} inputs that depend on the model input ({', '.join(var)}); of the "
                            f"operators on such tensors only {', '.join(sorted(COMBINE | {'Concat'}))} combine several")
        else:
            self.fail(node, f"unsupported operator {op}; supported: {', '.join(sorted(set(OPS) | MOVES | COMBINE))}")

    def _single(self, node, consts, src):
        """A node on one tensor, read by the chain loader's handler: its layers become steps."""
        chain = self.chain(src)
        chain.step(node, consts)
        if node.op_type == "Shape" and chain.cur == src:  # a constant now
            return
        out, cur, layers = node.output[0], src, chain.layers
        for j, layer in enumerate(layers):
            last = j == len(layers) - 1
            name = out if last else self.temp(out)
            size = layer.out_size if layer.is_affine else math.prod(self.shapes[cur])
            shape = chain.shape if last else [size]
            if layer.is_affine:
                cur = self._step("aff", name, cur, node, shape, dense=layer)
            else:
                cur = self._step("act", name, cur, node, shape, layer=layer)
        if not layers:  # a reshape, a cast, the identity
            n = math.prod(chain.shape)
            self._lin(node, [cur], [(np.arange(n), 1.0)], np.zeros(n), chain.shape, out=out)

    def _step(self, kind, out, src, node, shape, **kw):
        self.ops.append(_Op(kind, out, (src,), node, **kw))
        self.shapes[out] = list(shape)
        return out

    def _lin(self, node, srcs, terms, const, shape, out=None):
        out = node.output[0] if out is None else out
        self.ops.append(_Op("lin", out, tuple(srcs), node, terms=tuple(terms), const=np.asarray(const, np.float64)))
        self.shapes[out] = list(shape)
        return out

    def _broadcast_index(self, name, shape, offset=0):
        """The index of each value of ``name`` broadcast to ``shape`` (plus ``offset``)."""
        own = self.shapes[name]
        return np.broadcast_to(np.arange(math.prod(own)).reshape(own), shape).reshape(-1) + offset

    def _combine(self, node, consts):
        """``Add``/``Sub``/``Sum`` of tensors (exact sums of rows), ``Max``/``Min`` of tensors through ReLUs."""
        op = node.op_type
        probe = self.Chain(self.path, "", [], self.opset, self.functions)
        probe.check_schema(node, {"broadcast"} if op in ("Add", "Sub") else set())
        ins = [i for i in node.input if i]
        shapes = [list(consts[i].shape) if i in consts else self.shapes[i] for i in ins]
        try:
            shape = list(np.broadcast_shapes(*[tuple(s) for s in shapes]))
        except ValueError:
            self.fail(node, f"inputs of shapes {shapes} do not broadcast together")
        if self.opset < (8 if op in ("Max", "Min", "Sum") else 7) and any(s != shape for s in shapes):
            self.fail(node, f"inputs of shapes {shapes}: at opset {self.opset} {op} does not broadcast")
        n = math.prod(shape)
        _entries(f"{self.path}: node {node.name or node.output[0]!r}", n, 1)
        cvals = [np.broadcast_to(probe.constant(node, i, consts[i]), shape).reshape(-1) for i in ins if i in consts]
        var = [i for i in ins if i not in consts]
        if op in ("Add", "Sub", "Sum"):
            signs = [1.0] + [(-1.0 if op == "Sub" else 1.0)] * (len(ins) - 1)
            if cvals:
                # one constant and one tensor is the chain handler's own case; with several tensors the
                # constants join the last sum
                c_signs = [s for i, s in zip(ins, signs) if i in consts]
                if len(cvals) > 1:
                    self.fail(node, "sums several constants with tensors; store their sum as one weight")
                const = c_signs[0] * cvals[0]
            else:
                const = np.zeros(n)
            terms, off = [], 0
            for i, s in zip(ins, signs):
                if i in consts:
                    continue
                terms.append((self._broadcast_index(i, shape, off), s))
                off += math.prod(self.shapes[i])
            self._lin(node, var, terms, const, shape)
            return
        is_max = op == "Max"
        out = node.output[0]
        acc = var[0]
        for k, other in enumerate(var[1:]):
            last = k == len(var) - 2 and not cvals
            acc = self._max2(node, acc, other, shape, is_max, out if last else self.temp(out))
        if cvals:
            c = np.max(cvals, axis=0) if is_max else np.min(cvals, axis=0)
            self._max_const(node, acc, c, shape, is_max, out)

    def _max2(self, node, a, b, shape, is_max, out):
        """``max(a, b) = a + relu(b - a)``, ``min(a, b) = a - relu(a - b)`` (both broadcast to ``shape``)."""
        n = math.prod(shape)
        ia, ib = self._broadcast_index(a, shape), self._broadcast_index(b, shape, math.prod(self.shapes[a]))
        sign = 1.0 if is_max else -1.0
        d = self._lin(node, [a, b], [(ia, -sign), (ib, sign)], np.zeros(n), shape, out=self.temp(out))
        r = self._step("act", self.temp(out), d, node, shape, layer=ReLU())
        return self._lin(node, [a, r], [(ia, 1.0), (np.arange(n) + math.prod(self.shapes[a]), sign)], np.zeros(n),
                         shape, out=out)

    def _max_const(self, node, a, c, shape, is_max, out):
        """``max(a, c) = c + relu(a - c)``, ``min(a, c) = c - relu(c - a)`` (``-c`` is exact)."""
        n = math.prod(shape)
        ia = self._broadcast_index(a, shape)
        sign = 1.0 if is_max else -1.0
        d = self._lin(node, [a], [(ia, sign)], -sign * c, shape, out=self.temp(out))
        r = self._step("act", self.temp(out), d, node, shape, layer=ReLU())
        self._lin(node, [r], [(np.arange(n), sign)], c, shape, out=out)

    def _move(self, node, consts, var):
        """An operator that moves values: run on the indices of its input's values (by ONNX's reference
        runtime, exact on integers), it says where each output value comes from."""
        from nnverify.model.onnx_loader import _evaluate, _schema

        op = node.op_type
        probe = self.Chain(self.path, "", [], self.opset, self.functions)
        schema = _schema(op, self.opset)  # cached: check_schema below reads it too
        if schema is None:
            self.fail(node, f"is not an operator of opset {self.opset}")
        probe.check_schema(node, set(schema[2]))
        if op == "Concat":
            self._concat(node, consts, probe)
            return
        data = node.input[0]
        bad = [i for i in node.input[1:] if i and i not in consts]
        if data in consts or bad:
            self.fail(node, f"input {(bad or [data])[0]!r} is an index, shape or axis that depends on the model input; "
                            f"nnverify reads {op} with constant indices only")
        n = math.prod(self.shapes[data])
        feeds = {i: consts[i] for i in node.input[1:] if i}
        feeds[data] = np.arange(n, dtype=np.int64).reshape(self.shapes[data])
        try:
            outs = _evaluate(node, feeds, self.opset)
        except Exception as e:
            self.fail(node, f"could not read it on constant indices ({type(e).__name__}: {str(e)[:120]})")
        for name, idx in zip([o for o in node.output], outs):
            if not name:
                continue
            idx = np.asarray(idx)
            self._lin(node, [data], [(idx.reshape(-1).astype(np.int64), 1.0)], np.zeros(idx.size), list(idx.shape),
                      out=name)

    def _concat(self, node, consts, probe):
        axis = probe.check_schema(node, {"axis"}).get("axis")
        if axis is None:
            self.fail(node, "needs its axis")
        parts, srcs, const, off, coff = [], [], [], 0, 0
        for i in node.input:
            if not i:
                continue
            if i in consts:
                c = probe.constant(node, i, consts[i])
                parts.append(-1 - (coff + np.arange(c.size)).reshape(c.shape))
                const.append(c.reshape(-1))
                coff += c.size
            else:
                shape = self.shapes[i]
                parts.append(off + np.arange(math.prod(shape)).reshape(shape))
                srcs.append(i)
                off += math.prod(shape)
        try:
            codes = np.concatenate(parts, axis=int(axis))
        except (ValueError, IndexError) as e:
            self.fail(node, f"cannot concatenate these inputs ({e})")
        flat = codes.reshape(-1)
        cvec = np.concatenate(const) if const else np.zeros(0)
        value = np.where(flat < 0, cvec[np.maximum(-1 - flat, 0)] if cvec.size else 0.0, 0.0)
        self._lin(node, srcs, [(np.where(flat >= 0, flat, -1), 1.0)], value, list(codes.shape))


def lift(path, nodes, consts, x_name, shape, opset, functions, out, chain_type) -> list:
    """The layers of the graph ``nodes`` from the input ``x_name`` (of ``shape``) to ``out``."""
    g = _Graph(path, opset, functions, chain_type)
    g.shapes[x_name] = list(shape)
    for node in nodes:
        g.lower(node, consts)
    if out not in g.shapes:
        raise ModelError(f"{path}: the graph output {out!r} is a constant: it does not depend on the input")
    empty = [t for t, s in g.shapes.items() if 0 in s]
    if empty:
        op = next((o for o in g.ops if o.out == empty[0]), None)
        label = f"node {op.node.name or op.node.output[0]!r} ({op.node.op_type}): " if op else ""
        raise ModelError(f"{path}: {label}tensor {empty[0]!r} has no values (shape {g.shapes[empty[0]]})")
    ops = _needed(g.ops, out)
    try:
        return _Lifting(path, ops, x_name, math.prod(shape), out).run()
    except ModelError as e:
        if str(e).startswith(f"{path}:"):
            raise
        raise ModelError(f"{path}: {e}") from None


def _needed(ops, out):
    """The steps ``out`` depends on, in order."""
    need, keep = {out}, []
    for op in reversed(ops):
        if op.out in need:
            keep.append(op)
            need.update(op.srcs)
    return keep[::-1]


def _stages(ops, x_name):
    stage = {x_name: 0}
    for op in ops:
        k = max((stage[s] for s in op.srcs), default=0)
        stage[op.out] = k + 1 if op.kind == "act" else k
    return stage


class _Lifting:
    """The evaluation of the steps in stage order, emitting the layers (see the module docstring)."""

    def __init__(self, path, ops, x_name, n, out):
        self.path, self.ops, self.out = path, ops, out
        self.stage = _stages(ops, x_name)
        self.val = {x_name: _Val(n, sel=np.arange(n))}
        self.n = n
        self.layers = []

    def where(self, op):
        return f"{self.path}: node {op.node.name or op.node.output[0]!r} ({op.node.op_type})"

    def run(self) -> list:
        order = sorted(range(len(self.ops)), key=lambda i: (self.stage[self.ops[i].out], i))
        done = 0
        for i in order:
            op = self.ops[i]
            k = self.stage[op.out]
            if k > done:
                self.flush(k)
                done = k
            if op.kind == "aff":
                self.val[op.out] = _after(self.val[op.srcs[0]], op.dense, self.where(op))
            elif op.kind == "lin":
                self.val[op.out] = self.linear(op)
        last = self.val[self.out]
        if not (self.layers and last.sel is not None and last.size == self.n
                and np.array_equal(last.sel, np.arange(self.n))):
            self.layers.append(last.dense(f"{self.path}: the output {self.out!r}"))
        return self.layers

    def linear(self, op) -> _Val:
        where = self.where(op)
        vals = [self.val[s] for s in op.srcs]
        n_out = op.const.size
        if not vals:  # constants only (a Concat of constants is folded before; kept for safety)
            return _Val(self.n, np.zeros((n_out, self.n)), op.const, np.zeros(n_out), np.zeros(n_out),
                        np.zeros((n_out, self.n), dtype=bool))
        stacked = _stack(vals, self.n) if len(vals) > 1 else vals[0]
        idx = np.array([t[0] for t in op.terms])  # (terms, out)
        coef = np.array([t[1] for t in op.terms])
        used = idx >= 0
        if np.any(idx >= stacked.size):
            raise ModelError(f"{where}: an index is out of range")
        if np.all(used.sum(axis=0) <= 1) and not np.any(op.const[used.any(axis=0)]):
            # every value comes from one source value (times +-1) or is a constant: moved exactly
            pick = np.where(used.any(axis=0), idx.max(axis=0), -1)
            sign = np.where(used, coef[:, None], 0.0).sum(axis=0)
            got = stacked.rows(pick, np.where(pick >= 0, sign, 1.0))
            if np.any(op.const):
                got.b = np.where(pick < 0, op.const, got.b)
            return got
        _entries(where, n_out, stacked.size)
        P = np.zeros((n_out, stacked.size))
        rows = np.arange(n_out)
        for t in range(idx.shape[0]):
            ok = used[t]
            np.add.at(P, (rows[ok], idx[t][ok]), coef[t])
        return _after(stacked, Dense(P, op.const), where)

    def flush(self, k):
        """Stage ``k``: one Dense layer to ``[carried; the activations' inputs]`` and the activations."""
        acts = [op for op in self.ops if op.kind == "act" and self.stage[op.out] == k]
        acts.sort(key=lambda a: ACTIVATIONS.index(type(a.layer)))
        live = []
        for op in self.ops:
            if self.stage[op.out] >= k and not (op.kind == "act" and self.stage[op.out] == k):
                live += [s for s in op.srcs if self.stage[s] < k and s not in live]
        if self.stage[self.out] < k and self.out not in live:
            live.append(self.out)
        where = self.where(acts[0])
        vals = [self.val[t] for t in live]
        cols = np.unique(np.concatenate([v.support(where) for v in vals])) if vals else np.zeros(0, np.int64)
        by_coords = cols.size <= sum(v.size for v in vals)
        carry = _Val(self.n, sel=cols) if by_coords else (_stack(vals, self.n) if vals else _Val(self.n, sel=cols))
        inputs = [self.val[a.srcs[0]] for a in acts]
        new = _stack([carry, *inputs], self.n)
        size = new.size
        _entries(where, size, self.n)
        self.layers.append(new.dense(where))
        at = carry.size
        blocks = []
        for a, v in zip(acts, inputs):
            blocks.append((a, np.arange(at, at + v.size)))
            at += v.size
        val = {}
        if by_coords:
            for t, v in zip(live, vals):
                val[t] = _restrict(v, cols, size)
        else:
            at = 0
            for t, v in zip(live, vals):
                val[t] = _Val(size, sel=np.arange(at, at + v.size))
                at += v.size
        groups = {}
        for a, block in blocks:
            val[a.out] = _Val(size, sel=block)
            key = id(a) if isinstance(a.layer, Softmax) else a.layer  # a softmax normalises its own block
            groups.setdefault(key, (a.layer, []))[1].append(block)
        for layer, parts in groups.values():
            mask = np.zeros(size, dtype=bool)
            mask[np.concatenate(parts)] = True
            self.layers.append(dataclasses.replace(layer, units=mask))
        self.val, self.n = val, size


def _restrict(v: _Val, cols, size) -> _Val:
    """``v`` on the new state, whose first coordinates are the old ones ``cols`` (``v``'s support)."""
    if v.sel is not None:
        return _Val(size, sel=np.searchsorted(cols, v.sel))
    W, S = v.matrix(None)
    Wn = np.zeros((v.size, size))
    Sn = np.zeros((v.size, size), dtype=bool)
    Wn[:, :cols.size] = W[:, cols]
    Sn[:, :cols.size] = S[:, cols]
    return _Val(size, Wn, v.b, v.w_err, v.b_err, Sn)
