"""VNN-LIB 2.0 property files, read through the optional ``vnnlib`` package (``pip install 'nnverify[vnnlib]'``).

A file is VNN-LIB 2.0 when, outside comments, it has a ``(vnnlib-version ...)`` or ``(declare-network ...)``
command (neither exists in 1.0); :func:`nnverify.spec.vnnlib.read_vnnlib` sends such files here. The
package parses and type-checks the file; the formula is then brought into disjunctive normal form here,
under the same limits as the 1.0 reader, with every number taken exactly (a ``Fraction`` of its lexeme)
and each final coefficient rounded once to the nearest double. The package's own reachability transform
(``vnnlib.compat.transform``) is not used: in 1.0.2 it drops strictness (``<`` becomes ``<=``) and loses
input bounds stated inside an ``and``.

Supported: one network with one input and one output (any float type, any shape, flattened in
row-major order), ``and``/``or``, and comparisons ``<= < >= > ==`` between linear expressions (``+ - *``
with at most one variable in a product). The package (1.0.2) types ``Real`` variables as unknown and
then refuses them in products (``(* 2.0 Y[0])``); declare ``float64`` (and write ``2.0``, not ``2``)
there. Refused, with a PropertyError naming the file: ``!=``, a product of variables, hidden variables,
several networks, inputs or outputs, non-float types, and an input constraint that is not a bound on a
single input (the input region must be a union of boxes).
"""

from __future__ import annotations

import json
import math
import re
from fractions import Fraction

import numpy as np

from nnverify.errors import PropertyError
from nnverify.spec.property import MAX_ALTERNATIVES, Polytope

_HEADER = re.compile(r"\(\s*(?:vnnlib-version|declare-network)(?=[\s()<])")
_DECIMAL = re.compile(r"^[-+]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)$")
# the package (1.0.2) types Real as Unknown: its grammar admits no other type name that would
_FLOAT_TYPES = {"Real", "Unknown", "F16", "F32", "F64", "BF16", "F8E4M3FN", "F8E5M2", "F8E4M3FNUZ", "F8E5M2FNUZ", "F4E2M1"}
INSTALL = "pip install 'nnverify[vnnlib]'"


def is_vnnlib2(text) -> bool:
    """Whether ``text`` is VNN-LIB 2.0: a ``(vnnlib-version`` or ``(declare-network`` outside comments."""
    return bool(_HEADER.search(re.sub(r";[^\n]*", "", text)))


def _import(where):
    try:
        import vnnlib
    except ImportError:
        raise PropertyError(f"{where}: a VNN-LIB 2.0 file (it has (vnnlib-version ...) or (declare-network ...)); "
                            f"reading it needs the optional vnnlib package: {INSTALL}") from None
    return vnnlib


def _parse_error(where, exc):
    text = str(exc)
    try:
        report = json.loads(text)
        errors = report["errors"]
        first = errors[0]
        more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
        hint = f": {first['hint']}" if first.get("hint") else ""
        return PropertyError(f"{where}:{first.get('line', '?')}: {first.get('message', 'error')}{hint}{more}")
    except (ValueError, KeyError, IndexError, TypeError, AttributeError):
        return PropertyError(f"{where}: {text[:300]}")


def _line(node):
    """The line of the first variable or number under ``node`` (0 if none)."""
    todo = [node]
    while todo:
        n = todo.pop()
        line = getattr(n, "line", None)
        if isinstance(line, int) and line > 0:
            return line
        todo.extend(reversed(n.children()))
    return 0


class _Reader:
    def __init__(self, vnnlib, where):
        self.v, self.where = vnnlib, where
        self.sizes = {}  # SymbolKind -> (name, shape)

    def fail(self, node, message):
        line = _line(node) if node is not None else 0
        return PropertyError(f"{self.where}:{line}: {message}" if line else f"{self.where}: {message}")

    def number(self, node):
        lexeme = node.lexeme.strip()
        if not _DECIMAL.match(lexeme):
            raise self.fail(node, f"{lexeme[:40]!r} is not a decimal number")
        return Fraction(lexeme)

    def var(self, node):
        v = self.v
        if node.kind == v.SymbolKind.Input:
            kind = "X"
        elif node.kind == v.SymbolKind.Output:
            kind = "Y"
        else:
            raise self.fail(node, f"{node.name} is not a network input or output (hidden variables are not supported)")
        shape = list(node.shape)
        idx = list(node.indices)
        if len(idx) != len(shape) or any(not 0 <= i < s for i, s in zip(idx, shape)):
            raise self.fail(node, f"{node.name}{idx} is outside its shape {shape}")
        flat = 0
        for i, s in zip(idx, shape):
            flat = flat * s + i
        return kind, flat

    def linear(self, node):
        """``(coefficients {("X"|"Y", i): Fraction}, constant Fraction)`` of an arithmetic expression."""
        v = self.v
        if isinstance(node, v.Var):
            return {self.var(node): Fraction(1)}, Fraction(0)
        if isinstance(node, (v.Float, v.Int)):
            return {}, self.number(node)
        if isinstance(node, v.Negate):
            c, k = self.linear(node.expr)
            return {x: -a for x, a in c.items()}, -k
        if isinstance(node, v.Plus):
            return self._sum([self.linear(a) for a in node.args])
        if isinstance(node, v.Minus):
            head = self.linear(node.head)
            rest = [self.linear(a) for a in node.rest]
            if not rest:
                return {x: -a for x, a in head[0].items()}, -head[1]
            c, k = self._sum(rest)
            return self._sum([head, ({x: -a for x, a in c.items()}, -k)])
        if isinstance(node, v.Multiply):
            coeffs, scale = None, Fraction(1)
            for part in (self.linear(a) for a in node.args):
                if part[0]:
                    if coeffs is not None:
                        raise self.fail(node, f"non-linear term {str(node)[:80]}: a product of variables")
                    coeffs = part
                else:
                    scale *= part[1]
            if coeffs is None:
                return {}, scale
            return {x: a * scale for x, a in coeffs[0].items()}, coeffs[1] * scale
        raise self.fail(node, f"unsupported expression {str(node)[:80]}")

    @staticmethod
    def _sum(parts):
        coeffs, const = {}, Fraction(0)
        for c, k in parts:
            for x, a in c.items():
                coeffs[x] = coeffs.get(x, 0) + a
            const += k
        return coeffs, const

    def atoms(self, node):
        """``[(coefficients, constant, strict, node)]`` meaning ``coefficients . v + constant (<|<=) 0``."""
        v = self.v
        if isinstance(node, v.NotEqual):
            raise self.fail(node, f"unsupported comparison {str(node)[:80]}: '!=' is not a linear constraint")
        ops = ((v.LessEqual, 1, False), (v.LessThan, 1, True), (v.GreaterEqual, -1, False),
               (v.GreaterThan, -1, True), (v.Equal, 0, False))
        found = [(sign, strict) for cls, sign, strict in ops if isinstance(node, cls)]
        if not found:
            raise self.fail(node, f"unsupported expression {str(node)[:80]}")
        sign, strict = found[0]
        (cl, kl), (cr, kr) = self.linear(node.lhs), self.linear(node.rhs)
        diff = {x: cl.get(x, 0) - cr.get(x, 0) for x in {**cl, **cr}}
        diff = {x: a for x, a in diff.items() if a != 0}
        k = kl - kr
        neg = ({x: -a for x, a in diff.items()}, -k)
        if sign == 1:
            return [(diff, k, strict, node)]
        if sign == -1:
            return [(*neg, strict, node)]
        return [(diff, k, False, node), (*neg, False, node)]

    def dnf(self, node, budget, depth=0):
        v = self.v
        if depth > 256:
            raise self.fail(node, "and/or are nested more than 256 levels deep")
        if isinstance(node, v.And):
            out = [[]]
            for part in node.args:
                sub = self.dnf(part, budget, depth + 1)
                if len(out) * len(sub) > MAX_ALTERNATIVES:
                    raise self.fail(node, f"the formula has more than {MAX_ALTERNATIVES} alternatives")
                _spend(budget, sum(len(a) for a in out) * len(sub) + sum(len(b) for b in sub) * len(out), self)
                out = [a + b for a in out for b in sub]
            return out
        if isinstance(node, v.Or):
            out = []
            for part in node.args:
                out += self.dnf(part, budget, depth + 1)
                if len(out) > MAX_ALTERNATIVES:
                    raise self.fail(node, f"the formula has more than {MAX_ALTERNATIVES} alternatives")
            return out
        atoms = self.atoms(node)
        _spend(budget, len(atoms), self)
        return [atoms]

    def alternative(self, atoms, n_x, n_y):
        """``(lo, hi, Polytope)`` of one alternative, or None where it is empty."""
        lo, hi = [None] * n_x, [None] * n_x
        rows, rhs, strict = [], [], []
        for coeffs, const, is_strict, node in atoms:
            xs = [x for x in coeffs if x[0] == "X"]
            if not coeffs:
                if not (const < 0 if is_strict else const <= 0):
                    return None
            elif xs:
                if len(coeffs) > 1:
                    raise self.fail(node, f"input constraint {str(node)[:80]} is not a bound on one input; "
                                          "the input region must be a union of boxes")
                (_, i), a = xs[0], coeffs[xs[0]]
                bound = -const / a
                if a > 0:
                    hi[i] = bound if hi[i] is None else min(hi[i], bound)
                else:
                    lo[i] = bound if lo[i] is None else max(lo[i], bound)
            else:
                row = np.zeros(n_y)
                for (_, j), a in coeffs.items():
                    row[j] = self.real(a, node)
                rows.append(row)
                rhs.append(self.real(-const, node))
                strict.append(is_strict)
        for i in range(n_x):
            if lo[i] is None or hi[i] is None:
                side = "lower" if lo[i] is None else "upper"
                raise PropertyError(f"{self.where}: input {i} has no {side} bound; every input needs both")
        if any(a > b for a, b in zip(lo, hi)):
            return None
        lo_f = np.array([self.real(a, None) for a in lo])
        hi_f = np.array([self.real(b, None) for b in hi])
        return lo_f, hi_f, Polytope(np.array(rows).reshape(-1, n_y), np.array(rhs), np.array(strict, dtype=bool))

    def real(self, q, node):
        try:
            x = float(q)
        except OverflowError:
            x = math.inf
        if not math.isfinite(x):
            raise self.fail(node, f"the number {str(q)[:40]} is too large to be a finite double")
        return x


def _spend(budget, n, reader):
    """The 1.0 reader's atom budget (:func:`nnverify.spec.vnnlib._spend`), charged for ``reader``'s file."""
    from nnverify.spec.vnnlib import _spend as spend

    spend(budget, n, reader.where)


def read_alternatives(text, where, n_inputs=None, n_outputs=None):
    """The alternatives ``(lo, hi, Polytope)`` of a VNN-LIB 2.0 file's text (empty ones dropped)."""
    from nnverify.spec.vnnlib import MAX_ATOMS, _parse

    _parse(text, where)  # balance and nesting depth, checked before the package's parser sees the text
    vnnlib = _import(where)
    try:
        query = vnnlib.parse_query_string(text)
    except vnnlib.VNNLibException as e:
        raise _parse_error(where, e) from None
    reader = _Reader(vnnlib, where)
    if len(query.networks) != 1:
        raise PropertyError(f"{where}: declares {len(query.networks)} networks; exactly one is supported")
    net = query.networks[0]
    if net.hidden:
        raise PropertyError(f"{where}: declares hidden variables ({net.hidden[0].name}); they are not supported")
    sizes = []
    for kind, decls in (("inputs", net.inputs), ("outputs", net.outputs)):
        if len(decls) != 1:
            raise PropertyError(f"{where}: network {net.name} declares {len(decls)} {kind}; exactly one is supported")
        d = decls[0]
        if d.dtype.name not in _FLOAT_TYPES:
            raise PropertyError(f"{where}: {d.name} has type {d.dtype.name}; only real and floating-point "
                                "variables are supported")
        sizes.append(math.prod(d.shape))
    n_x, n_y = sizes
    if n_inputs is not None and n_x != n_inputs:
        raise PropertyError(f"{where}: declares {n_x} inputs but the model takes {n_inputs}")
    if n_outputs is not None and n_y != n_outputs:
        raise PropertyError(f"{where}: declares {n_y} outputs but the model has {n_outputs}")
    budget = [MAX_ATOMS]
    alternatives = [[]]
    for assertion in query.assertions:
        sub = reader.dnf(assertion.expr, budget)
        if len(alternatives) * len(sub) > MAX_ALTERNATIVES:
            raise PropertyError(f"{where}: the formula has more than {MAX_ALTERNATIVES} alternatives")
        _spend(budget, sum(len(a) for a in alternatives) * len(sub), reader)
        alternatives = [a + b for a in alternatives for b in sub]
    return [s for s in (reader.alternative(a, n_x, n_y) for a in alternatives) if s is not None]
