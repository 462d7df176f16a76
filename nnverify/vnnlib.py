"""A reader for the VNN-COMP subset of VNN-LIB.

Supported: ``(declare-const X_i Real)`` / ``(declare-const Y_j Real)``, ``;`` comments, top-level
asserts (conjoined), ``and``/``or`` nested freely, and atoms ``(<= A B)``, ``(>= A B)`` (``<``/``>``
read as their closures) between a variable and a number or between two outputs. The formula states the
**unsafe** set; it is brought into disjunctive normal form, each alternative split into its input box
and its output constraints. Boxes that share their output constraints form one property.

The ``vnnlib`` package on PyPI (1.0.x) reads only VNN-LIB 2.0; its 0.0.1 release reads these files,
but a parser of a hundred lines is easier to keep correct and gives better messages.
"""

from __future__ import annotations

import re
from itertools import product
from pathlib import Path

import numpy as np

from nnverify.errors import PropertyError
from nnverify.spec import Box, Polytope, Property

_TOKEN = re.compile(r"\(|\)|[^\s()]+")
_VAR = re.compile(r"^([XY])_(\d+)$")
MAX_ALTERNATIVES = 100_000


def _parse(text, where):
    tokens = _TOKEN.findall(re.sub(r";[^\n]*", "", text))
    stack, top = [], []
    for tok in tokens:
        if tok == "(":
            stack.append([])
        elif tok == ")":
            if not stack:
                raise PropertyError(f"{where}: unbalanced ')'")
            done = stack.pop()
            (stack[-1] if stack else top).append(done)
        else:
            if not stack:
                raise PropertyError(f"{where}: unexpected {tok!r} outside parentheses")
            stack[-1].append(tok)
    if stack:
        raise PropertyError(f"{where}: unbalanced '(' (the file ends inside an expression)")
    return top


def _term(tok, where):
    if isinstance(tok, list):
        if len(tok) == 2 and tok[0] == "-" and isinstance(tok[1], str):
            return ("num", -float(tok[1]))
        raise PropertyError(f"{where}: unsupported term {_show(tok)}; expected a variable or a number")
    m = _VAR.match(tok)
    if m:
        return (m.group(1), int(m.group(2)))
    try:
        return ("num", float(tok))
    except ValueError:
        raise PropertyError(f"{where}: unknown name {tok!r}; expected X_i, Y_j or a number") from None


def _show(expr):
    return expr if isinstance(expr, str) else "(" + " ".join(_show(e) for e in expr) + ")"


def _dnf(expr, where):
    """The formula as a list of alternatives, each a list of atoms (op, left, right)."""
    if not isinstance(expr, list) or not expr:
        raise PropertyError(f"{where}: expected a formula, got {_show(expr)}")
    head = expr[0]
    if head == "and":
        out = [[]]
        for part in expr[1:]:
            out = [a + b for a, b in product(out, _dnf(part, where))]
            if len(out) > MAX_ALTERNATIVES:
                raise PropertyError(f"{where}: the formula has more than {MAX_ALTERNATIVES} alternatives")
        return out
    if head == "or":
        return [alt for part in expr[1:] for alt in _dnf(part, where)]
    if head in ("<=", ">=", "<", ">") and len(expr) == 3:
        return [[(head.rstrip("="), _term(expr[1], where), _term(expr[2], where))]]
    raise PropertyError(f"{where}: unsupported expression {_show(expr)[:80]}")


def read_vnnlib(path, n_inputs=None, n_outputs=None) -> tuple:
    """Read a VNN-LIB file into properties (usually one). Sizes are checked when given."""
    path = Path(path)
    if not path.exists():
        raise PropertyError(f"{path}: no such file")
    where = str(path)
    n_x = n_y = 0
    clauses = []
    for cmd in _parse(path.read_text(), where):
        if not cmd or not isinstance(cmd[0], str):
            raise PropertyError(f"{where}: expected a command, got {_show(cmd)[:80]}")
        if cmd[0] == "declare-const":
            m = _VAR.match(cmd[1]) if len(cmd) == 3 and isinstance(cmd[1], str) else None
            if not m:
                raise PropertyError(f"{where}: unsupported declaration {_show(cmd)}; expected (declare-const X_i Real)")
            if m.group(1) == "X":
                n_x = max(n_x, int(m.group(2)) + 1)
            else:
                n_y = max(n_y, int(m.group(2)) + 1)
        elif cmd[0] == "assert" and len(cmd) == 2:
            clauses.append(cmd[1])
        else:
            raise PropertyError(f"{where}: unsupported command {_show(cmd)[:80]}")
    if n_x == 0:
        raise PropertyError(f"{where}: declares no input variable X_0")
    if n_inputs is not None and n_x != n_inputs:
        raise PropertyError(f"{where}: declares {n_x} inputs but the model takes {n_inputs}")
    if n_outputs is not None and n_y != n_outputs:
        raise PropertyError(f"{where}: declares {n_y} outputs but the model has {n_outputs}")
    alternatives = _dnf(["and"] + clauses, where)
    by_box = {}
    for alt in alternatives:
        split = _alternative(alt, n_x, n_y, where)
        if split is None:
            continue
        lo, hi, poly = split
        key = (lo.tobytes(), hi.tobytes())
        entry = by_box.setdefault(key, (lo, hi, []))
        if not any(np.array_equal(poly.A, p.A) and np.array_equal(poly.b, p.b) for p in entry[2]):
            entry[2].append(poly)
    if not by_box:
        raise PropertyError(f"{where}: the formula has no satisfiable alternative (every input box is empty)")
    groups = {}
    for lo, hi, polys in by_box.values():
        key = tuple((p.A.tobytes(), p.b.tobytes()) for p in polys)
        groups.setdefault(key, ([], polys))[0].append(Box(lo, hi))
    name = path.stem
    out = []
    for k, (boxes, polys) in enumerate(groups.values()):
        label = name if len(groups) == 1 else f"{name}#{k}"
        out.append(Property(label, tuple(boxes), tuple(polys), f"VNN-LIB {path.name}"))
    return tuple(out)


def _alternative(atoms, n_x, n_y, where):
    lo, hi = np.full(n_x, -np.inf), np.full(n_x, np.inf)
    rows, rhs = [], []
    for op, a, b in atoms:
        if op == ">":  # a >= b  <=>  b <= a
            a, b = b, a
        kinds = (a[0], b[0])
        for t in (a, b):
            if t[0] == "X" and t[1] >= n_x or t[0] == "Y" and t[1] >= n_y:
                raise PropertyError(f"{where}: {t[0]}_{t[1]} is used but not declared")
        if kinds == ("X", "num"):
            hi[a[1]] = min(hi[a[1]], b[1])
        elif kinds == ("num", "X"):
            lo[b[1]] = max(lo[b[1]], a[1])
        elif kinds == ("num", "num"):
            if not a[1] <= b[1]:
                return None
        elif "X" in kinds:
            raise PropertyError(f"{where}: atoms may compare an input only with a number, not {a[0]}_{a[1]} "
                                f"with {b[0]}_{b[1]}")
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
    if np.any(np.isinf(lo)) or np.any(np.isinf(hi)):
        i = int(np.flatnonzero(np.isinf(lo) | np.isinf(hi))[0])
        side = "lower" if np.isinf(lo[i]) else "upper"
        raise PropertyError(f"{where}: input X_{i} has no {side} bound; every input needs both")
    if np.any(lo > hi):
        return None
    return lo, hi, Polytope(np.array(rows).reshape(-1, n_y), np.array(rhs))
