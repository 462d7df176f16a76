"""Properties: an input region (a union of boxes) and an output condition.

Every output condition, however it was written, is turned into one internal form: the **unsafe set**
as a disjunction of conjunctions of linear constraints on the outputs ``y``::

    unsafe = OR_k { y : A_k y <= b_k }      (rows marked strict: A_k y < b_k)

(the form VNN-LIB files state, and nnenum's ``Specification(mat, rhs)``). The condition *holds* at a
point iff the point lies in no alternative.

Equality, decided once: comparisons between outputs are strict (``greater``: ``y_j > y_i``, so a tie
``y_j == y_i`` violates it; ``argmax`` is the strict argmax; ``not_argmax`` needs another output
strictly above), ``linear`` is strict (``a · y > b``), and ``range`` is closed (``c <= y <= d``: ``y ==
c`` holds). So the unsafe sets of the first three are closed (``<=`` rows) and those of ``range`` open
(strict ``<`` rows). VNN-LIB states the unsafe set itself: its ``<=`` atoms are closed rows and its
``<`` atoms strict ones. The engine honours both kinds when it proves a box safe or violated and when
it confirms a counterexample (exactly, in rational arithmetic, when floating point cannot tell a tie).
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import product

import numpy as np

from nnverify.errors import PropertyError
from nnverify.spec.indices import check_index
from nnverify.spec.volume import volumes

MAX_ALTERNATIVES = 100_000  #: alternatives of a property's unsafe set, however it is written (YAML, VNN-LIB)


def _frozen(a) -> np.ndarray:
    a = np.array(a, dtype=np.float64)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Box:
    """An axis-aligned box ``lower <= x <= upper`` (a zero-width side fixes that input)."""

    lower: np.ndarray
    upper: np.ndarray

    def __post_init__(self):
        lo, hi = _frozen(self.lower).reshape(-1), _frozen(self.upper).reshape(-1)
        if lo.shape != hi.shape:
            raise PropertyError(f"box bounds have {lo.size} lower and {hi.size} upper values")
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            bad = int(np.flatnonzero(~(np.isfinite(lo) & np.isfinite(hi)))[0])
            raise PropertyError(f"input {bad}: bounds must be finite numbers, got [{lo[bad]}, {hi[bad]}]")
        if np.any(lo > hi):
            bad = int(np.flatnonzero(lo > hi)[0])
            raise PropertyError(f"input {bad}: lower bound {lo[bad]} is above upper bound {hi[bad]}")
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", hi)

    @property
    def dim(self) -> int:
        return self.lower.size

    @property
    def volume(self) -> float:
        """Volume over the non-degenerate sides (1.0 for a point), without overflow or underflow on
        the way (:func:`nnverify.spec.volume.volumes`)."""
        return float(volumes(self.lower[None], self.upper[None])[0])

    def to_list(self) -> list:
        return [[float(a), float(b)] for a, b in zip(self.lower, self.upper)]


@dataclass(frozen=True, eq=False)
class Polytope:
    """The set ``{y : A y <= b}``, where the rows marked in ``strict`` are ``A y < b`` instead; with no
    rows it is every ``y``."""

    A: np.ndarray
    b: np.ndarray
    strict: np.ndarray = None

    def __post_init__(self):
        A, b = _frozen(self.A), _frozen(self.b).reshape(-1)
        if A.ndim != 2 or A.shape[0] != b.size:
            raise PropertyError(f"constraint matrix {A.shape} does not match {b.size} right-hand sides")
        strict = np.zeros(b.size, dtype=bool) if self.strict is None else np.array(self.strict, dtype=bool).reshape(-1)
        if strict.size != b.size:
            raise PropertyError(f"{strict.size} strictness flags for {b.size} constraints")
        strict.setflags(write=False)
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "b", b)
        object.__setattr__(self, "strict", strict)

    @classmethod
    def meet(cls, polys) -> Polytope:
        """The intersection of several polytopes: all their rows."""
        return cls(np.vstack([p.A for p in polys]), np.concatenate([p.b for p in polys]),
                   np.concatenate([p.strict for p in polys]))

    def without_constants(self):
        """The same set with its constant rows (``0 · y <= b``) decided: None when one fails (the set is
        empty), else the polytope of the other rows."""
        zero = ~np.any(self.A != 0, axis=1)
        if not zero.any():
            return self
        holds = np.where(self.strict[zero], 0.0 < self.b[zero], 0.0 <= self.b[zero])
        if not holds.all():
            return None
        keep = ~zero
        return Polytope(self.A[keep], self.b[keep], self.strict[keep])

    def contains(self, y) -> np.ndarray:
        """For a batch ``y`` (n, m): True where every constraint holds (in float64: a candidate only)."""
        with np.errstate(over="ignore", invalid="ignore"):  # NaN compares False: not a violation
            v = np.atleast_2d(y) @ self.A.T
            return np.all(np.where(self.strict, v < self.b, v <= self.b), axis=1)

    def to_list(self) -> list:
        return [{"a": [float(v) for v in row], "b": float(v), **({"strict": True} if s else {})}
                for row, v, s in zip(self.A, self.b, self.strict)]


def _poly(rows, rhs, m, strict=False) -> Polytope:
    rhs = np.array(rhs, dtype=np.float64)
    return Polytope(np.array(rows, dtype=np.float64).reshape(-1, m), rhs, np.full(rhs.size, strict))


def _unit(m, i):
    e = np.zeros(m)
    e[i] = 1.0
    return e


# ---- output conditions (what must hold); each gives its unsafe set for a model with m outputs ----


@dataclass(frozen=True)
class Greater:
    """``y[j] > y[i]``: the paper's decision property (output ``j`` beats output ``i``)."""

    j: int
    i: int

    def unsafe(self, m):
        j, i = check_index(self.j, m), check_index(self.i, m)
        return (_poly([_unit(m, j) - _unit(m, i)], [0.0], m),)


@dataclass(frozen=True)
class Argmax:
    """Output ``j`` is the strict argmax over ``among`` (all outputs when empty)."""

    j: int
    among: tuple = ()

    def unsafe(self, m):
        j = check_index(self.j, m)
        group = _group(self.among, m, j)
        return tuple(_poly([_unit(m, j) - _unit(m, i)], [0.0], m) for i in group if i != j)


@dataclass(frozen=True)
class NotArgmax:
    """Output ``i`` is not the argmax over ``among``: some other output of the group beats it."""

    i: int
    among: tuple = ()

    def unsafe(self, m):
        i = check_index(self.i, m)
        group = _group(self.among, m, i)
        return (_poly([_unit(m, j) - _unit(m, i) for j in group if j != i], [0.0] * (len(group) - 1), m),)


@dataclass(frozen=True)
class InRange:
    """``lo <= y[k] <= hi``, closed: ``y[k] == lo`` holds (either end may be None for a one-sided
    threshold)."""

    k: int
    lo: float = None
    hi: float = None

    def unsafe(self, m):
        k = check_index(self.k, m)
        if self.lo is None and self.hi is None:
            raise PropertyError(f"a range on output {k} needs a min, a max or both")
        out = []
        if self.lo is not None:
            out.append(_poly([_unit(m, k)], [self.lo], m, strict=True))  # y_k < lo violates y_k >= lo
        if self.hi is not None:
            out.append(_poly([-_unit(m, k)], [-self.hi], m, strict=True))
        return tuple(out)


@dataclass(frozen=True)
class Linear:
    """``a · y > b``."""

    a: tuple
    b: float = 0.0

    def unsafe(self, m):
        a = np.asarray(self.a, dtype=np.float64).reshape(-1)
        if a.size != m:
            raise PropertyError(f"a linear condition has {a.size} coefficients but the model has {m} outputs")
        return (_poly([a], [self.b], m),)


@dataclass(frozen=True)
class All:
    """Every condition holds: the unsafe set is the union of theirs."""

    conditions: tuple

    def unsafe(self, m):
        return tuple(p for c in self.conditions for p in c.unsafe(m))


@dataclass(frozen=True)
class Any:
    """At least one condition holds: the unsafe set is the intersection of theirs.

    The intersection of unions is a union with the product of their numbers of alternatives; above
    :data:`MAX_ALTERNATIVES` (the cap the property readers share) it is refused before it is built."""

    conditions: tuple

    def unsafe(self, m):
        parts = [c.unsafe(m) for c in self.conditions]
        count = 1
        for part in parts:
            count *= len(part)
        if count > MAX_ALTERNATIVES:
            raise PropertyError(f"an 'any' of {len(parts)} conditions has {count} alternatives in its unsafe set "
                                f"(the product of theirs), more than {MAX_ALTERNATIVES}")
        out = []
        for combo in product(*parts):
            out.append(Polytope.meet(combo))
        return tuple(out)


def _group(among, m, member):
    group = tuple(range(m)) if not among else tuple(check_index(i, m) for i in among)
    if member not in group:
        raise PropertyError(f"output {member} is not in the group {list(group)} it is compared within")
    if len(group) < 2:
        raise PropertyError(f"an argmax over {list(group)} needs at least two outputs")
    return group


@dataclass(frozen=True, eq=False)
class Property:
    """A named property: over every box of ``domain``, the outputs avoid every set in ``unsafe``."""

    name: str
    domain: tuple
    unsafe: tuple
    description: str = ""

    def __post_init__(self):
        domain = tuple(self.domain) if not isinstance(self.domain, Box) else (self.domain,)
        # constant rows (y_0 < y_0, 0 <= 1) are decided here, exactly: no bound could prove them
        unsafe = tuple(q for q in (p.without_constants() for p in self.unsafe) if q is not None)
        if not domain:
            raise PropertyError(f"property {self.name!r} has no input box")
        if len({b.dim for b in domain}) != 1:
            raise PropertyError(f"property {self.name!r}: its input boxes have different dimensions")
        if len({p.A.shape[1] for p in unsafe}) > 1:
            raise PropertyError(f"property {self.name!r}: its output constraints have different widths")
        object.__setattr__(self, "domain", domain)
        object.__setattr__(self, "unsafe", unsafe)

    @classmethod
    def of(cls, name, domain, condition, n_outputs, description=""):
        """Build a property from a condition (``Greater(2, 0)``, ``NotArgmax(1)`` …)."""
        return cls(name, domain if not isinstance(domain, Box) else (domain,), condition.unsafe(n_outputs), description)

    @property
    def n_inputs(self) -> int:
        return self.domain[0].dim

    @property
    def n_outputs(self):
        return self.unsafe[0].A.shape[1] if self.unsafe else None

    def in_domain(self, x) -> np.ndarray:
        """For a batch of inputs (n, d): True where the input is a finite point of one of the boxes."""
        x = np.atleast_2d(x)
        ok = np.zeros(x.shape[0], dtype=bool)
        for b in self.domain:
            ok |= np.all((x >= b.lower) & (x <= b.upper), axis=1)
        return ok & np.all(np.isfinite(x), axis=1)

    def violates(self, y) -> np.ndarray:
        """For a batch of outputs (n, m): True where the output lies in the unsafe set."""
        y = np.atleast_2d(y)
        hit = np.zeros(y.shape[0], dtype=bool)
        for p in self.unsafe:
            hit |= p.contains(y)
        return hit

    def check_model(self, net) -> None:
        """Raise a PropertyError when the property does not fit ``net``'s input and output sizes."""
        if self.n_inputs != net.n_inputs:
            raise PropertyError(
                f"property {self.name!r} bounds {self.n_inputs} inputs but the model takes {net.n_inputs}"
            )
        if self.n_outputs is not None and self.n_outputs != net.n_outputs:
            raise PropertyError(
                f"property {self.name!r} constrains {self.n_outputs} outputs but the model has {net.n_outputs}"
            )

    def to_json(self) -> dict:
        return {
            "name": self.name,
            "description": self.description,
            "domain": [b.to_list() for b in self.domain],
            "unsafe": [p.to_list() for p in self.unsafe],
        }
