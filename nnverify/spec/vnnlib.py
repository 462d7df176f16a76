"""A reader for the VNN-COMP subset of VNN-LIB.

Supported: ``(declare-const X_i Real)`` / ``(declare-const Y_j Real)`` (inputs ``X_0 .. X_{n-1}`` and
outputs ``Y_0 .. Y_{m-1}``, each declared once), ``;`` comments, top-level asserts (conjoined),
``and``/``or`` nested up to ``MAX_DEPTH`` levels, and atoms ``(<= A B)``, ``(>= A B)``, ``(< A B)``,
``(> A B)`` between a variable and a number or between two outputs: on outputs ``<``/``>`` give strict
rows of the unsafe set, on an input they bound the (closed) box. Numbers are decimal
(``1``, ``-0.5``, ``.5``, ``1e-3``, ``(- 2)``) and finite. The formula states the **unsafe** set; it is
brought into disjunctive normal form, each alternative split into its input box and its output
constraints. Boxes that share their output constraints form one property.

The ``vnnlib`` package on PyPI (1.0.x) reads only VNN-LIB 2.0; its 0.0.1 release reads these files,
but a parser of a hundred lines is easier to keep correct and gives better messages. A 2.0 file (one with
``(vnnlib-version ...)`` or ``(declare-network ...)``) is read through that package, an optional extra
(``pip install 'nnverify[vnnlib]'``), by :mod:`nnverify.spec.vnnlib2`; 1.0 files never touch it.
"""

from __future__ import annotations

import math
import re
from itertools import product
from pathlib import Path

import numpy as np

from nnverify.errors import PropertyError
from nnverify.spec.property import MAX_ALTERNATIVES, Box, Polytope, Property
from nnverify.spec.yaml_reader import read_text

_TOKEN = re.compile(r"\(|\)|[^\s()]+")
_VAR = re.compile(r"^([XY])_(\d+)$")
_NUMBER = re.compile(r"^[-+]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]+)?$")
MAX_ATOMS = 10_000_000  #: atoms over all those alternatives (an input bound repeated in each counts each time)
MAX_DEPTH = 256  #: parentheses nested deeper than this are refused


class _Expr(list):
    """A parenthesised expression, with the line it starts on."""

    line = 0


def _parse(text, where):
    """The top-level expressions of ``text`` (comments removed), each a nested ``_Expr``; iterative."""
    text = re.sub(r";[^\n]*", "", text)
    stack, top = [], []
    line, pos = 1, 0
    for m in _TOKEN.finditer(text):
        line += text.count("\n", pos, m.start())
        pos = m.start()
        tok = m.group()
        if tok == "(":
            if len(stack) >= MAX_DEPTH:
                raise PropertyError(f"{where}:{line}: expressions are nested more than {MAX_DEPTH} levels deep")
            expr = _Expr()
            expr.line = line
            stack.append(expr)
        elif tok == ")":
            if not stack:
                raise PropertyError(f"{where}:{line}: unbalanced ')'")
            done = stack.pop()
            (stack[-1] if stack else top).append(done)
        else:
            if not stack:
                raise PropertyError(f"{where}:{line}: unexpected {tok[:40]!r} outside parentheses")
            stack[-1].append(tok)
    if stack:
        raise PropertyError(f"{where}:{stack[-1].line}: unbalanced '(' (the file ends inside an expression)")
    return top


def _number(tok, where):
    if not _NUMBER.match(tok):
        raise PropertyError(f"{where}: {tok[:40]!r} is not a number; expected a decimal such as 1, -0.5 or 1e-3")
    x = float(tok)
    if not math.isfinite(x):
        raise PropertyError(f"{where}: {tok[:40]!r} is not a finite number")
    return x


class _Vars:
    """The declared variables, checked where they are used."""

    def __init__(self, where):
        self.where = where
        self.declared = {"X": set(), "Y": set()}

    def declare(self, cmd):
        where = f"{self.where}:{cmd.line}"
        m = _VAR.match(cmd[1]) if len(cmd) == 3 and isinstance(cmd[1], str) and cmd[2] == "Real" else None
        if not m:
            raise PropertyError(f"{where}: unsupported declaration {_show(cmd)}; expected (declare-const X_i Real) "
                                "or (declare-const Y_j Real)")
        kind, i = m.group(1), int(m.group(2))
        if i in self.declared[kind]:
            raise PropertyError(f"{where}: {kind}_{i} is declared twice")
        self.declared[kind].add(i)

    def count(self, kind):
        """How many of ``kind`` there are: ``kind_0 .. kind_{n-1}``, none skipped."""
        got = self.declared[kind]
        n = len(got)
        if got and max(got) != n - 1:
            missing = min(set(range(max(got) + 1)) - got)
            raise PropertyError(f"{self.where}: declares {kind}_{max(got)} but not {kind}_{missing}; "
                                f"the {'inputs' if kind == 'X' else 'outputs'} must be {kind}_0 .. {kind}_{{n-1}}")
        return n

    def term(self, tok, line):
        where = f"{self.where}:{line}"
        if isinstance(tok, list):
            if len(tok) == 2 and tok[0] == "-" and isinstance(tok[1], str):
                return ("num", -_number(tok[1], where))
            raise PropertyError(f"{where}: unsupported term {_show(tok)}; expected a variable or a number")
        m = _VAR.match(tok)
        if m:
            kind, i = m.group(1), int(m.group(2))
            if i not in self.declared[kind]:
                raise PropertyError(f"{where}: {kind}_{i} is used but not declared")
            return (kind, i)
        if tok[:1].isalpha() and tok.lower() not in ("nan", "inf", "infinity"):
            raise PropertyError(f"{where}: unknown name {tok[:40]!r}; expected X_i, Y_j or a number")
        return ("num", _number(tok, where))


def _show(expr, limit=80):
    """The expression as written, cut at ``limit`` characters (without building the whole text)."""
    out, size, todo = [], 0, [expr]
    while todo and size <= limit:
        e = todo.pop()
        if isinstance(e, list):
            todo.append(")")
            for k in range(len(e) - 1, -1, -1):
                todo += [e[k], " "] if k else [e[k]]
            e = "("
        out.append(e)
        size += len(e)
    text = "".join(out)
    return text if size <= limit and not todo else text[:limit] + "..."


def _dnf(expr, vars_, line, budget):
    """The formula as a list of alternatives, each a list of atoms (op, left, right, line). ``budget`` is
    [atoms left] over all alternatives made."""
    line = getattr(expr, "line", 0) or line
    where = f"{vars_.where}:{line}" if line else vars_.where
    if not isinstance(expr, list) or not expr:
        raise PropertyError(f"{where}: expected a formula, got {_show(expr)}")
    head = expr[0]
    if head == "and":
        out = [[]]
        for part in expr[1:]:
            sub = _dnf(part, vars_, line, budget)
            n = len(out) * len(sub)
            if n > MAX_ALTERNATIVES:
                raise PropertyError(f"{where}: the formula has more than {MAX_ALTERNATIVES} alternatives")
            if len(sub) == 1:  # the common case (a conjunction of atoms): extend in place, in linear time
                _spend(budget, len(out) * len(sub[0]), where)
                for alt in out:
                    alt.extend(sub[0])
            else:
                _spend(budget, sum(len(a) for a in out) * len(sub) + sum(len(b) for b in sub) * len(out), where)
                out = [a + b for a, b in product(out, sub)]
        return out
    if head == "or":
        out = []
        for part in expr[1:]:
            out += _dnf(part, vars_, line, budget)
            if len(out) > MAX_ALTERNATIVES:
                raise PropertyError(f"{where}: the formula has more than {MAX_ALTERNATIVES} alternatives")
        return out
    if head in ("<=", ">=", "<", ">") and len(expr) == 3:
        _spend(budget, 1, where)
        return [[(head, vars_.term(expr[1], line), vars_.term(expr[2], line), line)]]
    raise PropertyError(f"{where}: unsupported expression {_show(expr)}")


def _spend(budget, n, where):
    budget[0] -= n
    if budget[0] < 0:
        raise PropertyError(f"{where}: the formula's disjunctive normal form has more than {MAX_ATOMS} atoms")


def read_vnnlib(path, n_inputs=None, n_outputs=None) -> tuple:
    """Read a VNN-LIB file into properties (usually one). Sizes are checked when given."""
    path = Path(path)
    where = str(path)
    text = read_text(path)
    from nnverify.spec.vnnlib2 import is_vnnlib2, read_alternatives

    if is_vnnlib2(text):
        return _properties(path, read_alternatives(text, where, n_inputs, n_outputs))
    commands = _parse(text, where)
    if not commands:
        raise PropertyError(f"{where}: the file is empty; expected (declare-const X_0 Real) ... and (assert ...)")
    vars_ = _Vars(where)
    clauses = _Expr(["and"])
    for cmd in commands:
        if not cmd or not isinstance(cmd[0], str):
            raise PropertyError(f"{where}:{cmd.line}: expected a command, got {_show(cmd)}")
        if cmd[0] == "declare-const":
            vars_.declare(cmd)
        elif cmd[0] == "assert" and len(cmd) == 2:
            clauses.append(cmd[1])
        else:
            raise PropertyError(f"{where}:{cmd.line}: unsupported command {_show(cmd)}")
    n_x, n_y = vars_.count("X"), vars_.count("Y")
    if n_x == 0:
        raise PropertyError(f"{where}: declares no input variable X_0")
    if n_inputs is not None and n_x != n_inputs:
        raise PropertyError(f"{where}: declares {n_x} inputs but the model takes {n_inputs}")
    if n_outputs is not None and n_y != n_outputs:
        raise PropertyError(f"{where}: declares {n_y} outputs but the model has {n_outputs}")
    alternatives = _dnf(clauses, vars_, 0, [MAX_ATOMS])
    splits = (_alternative(alt, n_x, n_y, where) for alt in alternatives)
    return _properties(path, [s for s in splits if s is not None])


def _properties(path, splits):
    """The properties of a file's non-empty alternatives ``(lo, hi, Polytope)``: boxes that share their
    output constraints form one property."""
    where = str(path)
    by_box = {}
    for lo, hi, poly in splits:
        key = (lo.tobytes(), hi.tobytes())
        entry = by_box.setdefault(key, (lo, hi, {}))
        entry[2].setdefault((poly.A.tobytes(), poly.b.tobytes(), poly.strict.tobytes()), poly)
    if not by_box:
        raise PropertyError(f"{where}: the formula has no satisfiable alternative (every input box is empty)")
    groups = {}
    for lo, hi, polys in by_box.values():
        groups.setdefault(tuple(polys), ([], tuple(polys.values())))[0].append(Box(lo, hi))
    name = path.stem
    out = []
    for k, (boxes, polys) in enumerate(groups.values()):
        label = name if len(groups) == 1 else f"{name}#{k}"
        out.append(Property(label, tuple(boxes), polys, f"VNN-LIB {path.name}"))
    return tuple(out)


def _alternative(atoms, n_x, n_y, where):
    lo, hi = np.full(n_x, -np.inf), np.full(n_x, np.inf)
    rows, rhs, strict = [], [], []
    for op, a, b, line in atoms:
        if op[0] == ">":  # a >= b  <=>  b <= a
            a, b = b, a
        kinds = (a[0], b[0])
        if kinds == ("X", "num"):
            hi[a[1]] = min(hi[a[1]], b[1])
        elif kinds == ("num", "X"):
            lo[b[1]] = max(lo[b[1]], a[1])
        elif kinds == ("num", "num"):
            if not (a[1] < b[1] if op in ("<", ">") else a[1] <= b[1]):
                return None
        elif "X" in kinds:
            raise PropertyError(f"{where}:{line}: atoms may compare an input only with a number, not "
                                f"{a[0]}_{a[1]} with {b[0]}_{b[1]}")
        else:
            row = np.zeros(n_y)
            c = 0.0
            for t, sign in ((a, 1.0), (b, -1.0)):
                if t[0] == "Y":
                    row[t[1]] += sign
                else:
                    c -= sign * t[1]
            rows.append(row)
            rhs.append(c)
            strict.append(op in ("<", ">"))
    if np.any(np.isinf(lo)) or np.any(np.isinf(hi)):
        i = int(np.flatnonzero(np.isinf(lo) | np.isinf(hi))[0])
        side = "lower" if np.isinf(lo[i]) else "upper"
        raise PropertyError(f"{where}: input X_{i} has no {side} bound; every input needs both")
    if np.any(lo > hi):
        return None
    return lo, hi, Polytope(np.array(rows).reshape(-1, n_y), np.array(rhs), np.array(strict, dtype=bool))
