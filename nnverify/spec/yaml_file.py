"""Read properties from a YAML file (the format is documented field by field in docs/properties.md).

    input_names: [g, x, y, z]         # optional: names for the model's inputs
    output_names: [left, stay, right] # optional: names for its outputs
    properties:
      - name: never_left_at_the_wall
        description: at the left wall the policy never moves further left
        inputs: {default: [-1, 1], g: [0, 0], x: [-1, -0.9]}
        output: {not_argmax: left}

Each kind of output condition is read by one small parser, found by its key in :data:`CONDITIONS`:
a new kind is a parser and an entry there. Errors name the file, the line, the property and the
field, and suggest the nearest known key; an index out of range names the valid range
(:func:`nnverify.spec.indices.check_index`).
Whatever a file says, the work of reading it is bounded: the file's size, the nesting of its
conditions, what its YAML aliases expand to and the alternatives of its unsafe sets are capped
(the constants below; docs/properties.md, "Limits").
"""

from __future__ import annotations

import difflib
import math
from pathlib import Path

import numpy as np

from nnverify.errors import PropertyError
from nnverify.spec.indices import check_index
from nnverify.spec.property import (
    MAX_ALTERNATIVES,
    All,
    Any,
    Argmax,
    Box,
    Greater,
    InRange,
    Linear,
    NotArgmax,
    Property,
)
from nnverify.spec.yaml_reader import MAX_VALUES, load_yaml, show

FILE_KEYS = ("input_names", "output_names", "properties")
PROPERTY_KEYS = ("name", "description", "inputs", "boxes", "output")

MAX_DEPTH = 64  #: output conditions nested deeper than this (all/any in all/any ...) are refused
MAX_CONDITIONS = 100_000  #: conditions in one property's output, counted after YAML aliases
MAX_NAME = 200  #: characters of a property name
MAX_DESCRIPTION = 10_000  #: characters of a description


# ---- the format ----


class _Ctx:
    def __init__(self, path, n_inputs, n_outputs, input_names, output_names):
        self.path, self.n_in, self.n_out = path, n_inputs, n_outputs
        self.in_names, self.out_names = input_names, output_names
        self.prop, self.line = None, 0
        self.values = MAX_VALUES  # left to read in this file
        self.conditions = 0  # read in this property

    def fail(self, msg, line=None):
        where = f"{self.path}"
        line = line or self.line
        if line:
            where += f":{line}"
        if self.prop:
            where += f": property {self.prop!r}"
        raise PropertyError(f"{where}: {msg}")

    def spend(self, n):
        self.values -= n
        if self.values < 0:
            self.fail(f"the file expands to more than {MAX_VALUES} input bounds and conditions "
                      "(YAML aliases repeat what they name)")

    def keys(self, mapping, allowed, what):
        for key in mapping:
            if key not in allowed:
                near = difflib.get_close_matches(str(key), allowed, n=1)
                hint = f"; did you mean {near[0]!r}?" if near else f"; expected one of {', '.join(allowed)}"
                self.fail(f"unknown key {show(key)} in {what}{hint}", getattr(mapping, "line", 0))

    def names(self, data, key, size):
        names = data.get(key, [])
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            self.fail(f"'{key}' must be a list of names, got {show(names)}")
        dup = _first_duplicate(names)
        if dup is not None:
            self.fail(f"'{key}' names {dup!r} twice")
        if names and len(names) != size:
            self.fail(f"'{key}' lists {len(names)} names but the model has {size}")
        if key == "input_names" and "default" in names:
            self.fail("'default' cannot be an input name: in 'inputs' it stands for the inputs not named")
        return names

    def index(self, ref, names, size, what):
        if isinstance(ref, bool) or not isinstance(ref, (int, str)):
            self.fail(f"{what} {show(ref)} must be an index or a name")
        if isinstance(ref, str):
            if ref not in names:
                near = difflib.get_close_matches(ref, names, n=1)
                hint = f"; did you mean {near[0]!r}?" if near else (
                    f"; known names: {', '.join(names)}" if names else f"; no {what}_names are declared")
                self.fail(f"unknown {what} name {show(ref)}{hint}")
            return names.index(ref)
        try:
            return check_index(ref, size, what)
        except PropertyError as e:
            self.fail(str(e))

    def indices(self, refs, names, size, what):
        """Indices of a mapping's keys or a list's items, none given twice (by name and by index)."""
        seen = {}
        for ref in refs:
            i = self.index(ref, names, size, what)
            if i in seen:
                how = "" if seen[i] == ref else f" (as {show(seen[i])} and as {show(ref)})"
                self.fail(f"{what} {i} is given twice{how}")
            seen[i] = ref
            yield i, ref

    def number(self, v, what):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            self.fail(f"{what} must be a number, got {show(v)}")
        try:
            x = float(v)
        except OverflowError:
            x = math.inf
        if not math.isfinite(x):
            self.fail(f"{what} must be finite, got {show(v, limit=20)}")
        return x

    def interval(self, v, what):
        if not (isinstance(v, (list, tuple)) and len(v) == 2):
            self.fail(f"{what} must be a pair [lo, hi], got {show(v)}")
        lo, hi = self.number(v[0], f"{what} lower bound"), self.number(v[1], f"{what} upper bound")
        if lo > hi:
            self.fail(f"{what}: lower bound {lo} is above upper bound {hi}")
        return lo, hi

    # ---- inputs ----
    def box(self, spec) -> Box:
        self.spend(self.n_in)
        lo, hi = np.full(self.n_in, np.nan), np.full(self.n_in, np.nan)
        if isinstance(spec, list):
            if len(spec) != self.n_in:
                self.fail(f"inputs lists {len(spec)} intervals but the model takes {self.n_in} inputs")
            for i, v in enumerate(spec):
                lo[i], hi[i] = self.interval(v, f"input {i}")
        elif isinstance(spec, dict):
            default = spec.get("default")
            for i, key in self.indices((k for k in spec if k != "default"), self.in_names, self.n_in, "input"):
                lo[i], hi[i] = self.interval(spec[key], f"input {key}")
            if default is not None:
                d = self.interval(default, "default")
                lo[np.isnan(lo)], hi[np.isnan(hi)] = d
            missing = np.flatnonzero(np.isnan(lo))
            if missing.size:
                shown = ", ".join(str(int(i)) for i in missing[:10]) + (", ..." if missing.size > 10 else "")
                self.fail(f"inputs [{shown}] have no bounds; give them or a 'default'")
        else:
            self.fail(f"inputs must be a list of [lo, hi] or a mapping from input to [lo, hi], got {show(spec)}")
        return Box(lo, hi)

    # ---- outputs ----
    def out(self, ref):
        return self.index(ref, self.out_names, self.n_out, "output")

    def condition(self, spec, depth=1):
        """The condition and the number of alternatives of its unsafe set (computed before it is built),
        read by the parser :data:`CONDITIONS` has for its kind."""
        self.conditions += 1
        if self.conditions > MAX_CONDITIONS:
            self.fail(f"its output condition expands to more than {MAX_CONDITIONS} conditions "
                      "(YAML aliases repeat what they name)")
        self.spend(1)
        if not isinstance(spec, dict) or len(spec) != 1:
            self.fail(f"an output condition is a mapping with one of the keys {', '.join(CONDITION_KEYS)}, "
                      f"got {show(spec)}")
        self.keys(spec, CONDITION_KEYS, "the output condition")
        (kind, v), = spec.items()
        self.line = getattr(spec, "line", self.line)
        return CONDITIONS[kind](self, v, depth)

    def counted(self, cond):
        """A condition without sub-conditions and the number of alternatives of its unsafe set."""
        try:
            return cond, len(cond.unsafe(self.n_out))
        except PropertyError as e:
            self.fail(str(e))

    def text(self, spec, key, limit):
        v = spec[key]
        if not isinstance(v, str):
            self.fail(f"'{key}' must be a string, got {show(v)}; quote it to write a number as one")
        if len(v) > limit:
            self.fail(f"'{key}' is {len(v)} characters long; at most {limit} are allowed")
        return v

    def parse_property(self, spec, k):
        self.prop, self.line, self.conditions = None, getattr(spec, "line", 0), 0
        if not isinstance(spec, dict):
            self.fail(f"property {k} must be a mapping with name, inputs and output, got {show(spec)}")
        if "name" in spec:
            name = self.text(spec, "name", MAX_NAME)
            if not name.strip():
                self.fail("'name' must not be empty")
            if any(c in name for c in "\r\n\t"):
                self.fail(f"'name' {show(name)} must be on one line")
        else:
            name = f"property_{k}"
        self.prop = name
        self.keys(spec, PROPERTY_KEYS, "a property")
        description = self.text(spec, "description", MAX_DESCRIPTION) if "description" in spec else ""
        if ("inputs" in spec) == ("boxes" in spec):
            self.fail("give either 'inputs' (one box) or 'boxes' (a list of boxes)")
        if "output" not in spec:
            self.fail("has no 'output' condition")
        if "inputs" in spec:
            boxes = (self.box(spec["inputs"]),)
        else:
            if not isinstance(spec["boxes"], list) or not spec["boxes"]:
                self.fail(f"'boxes' must be a non-empty list of input boxes, got {show(spec['boxes'])}")
            boxes = tuple(self.box(b) for b in spec["boxes"])
        cond, _ = self.condition(spec["output"])
        try:
            return Property.of(self.prop, boxes, cond, self.n_out, description)
        except PropertyError as e:
            self.fail(str(e))


# ---- output conditions: one parser per kind, ``(ctx, value, depth) -> (condition, alternatives)`` ----


def _leaf(parse):
    """The parser of a kind without sub-conditions from ``parse(ctx, value) -> condition``."""

    def parser(ctx, v, depth):
        return ctx.counted(parse(ctx, v))

    return parser


def _ranked(ctx, v, kind, cls):
    """``argmax``/``not_argmax``: an output, or ``{output: j, among: [...]}``."""
    among = ()
    if isinstance(v, dict):
        ctx.keys(v, ("output", "among"), f"'{kind}'")
        if "output" not in v:
            ctx.fail(f"'{kind}' needs an 'output'")
        refs = v.get("among", [])
        if not isinstance(refs, list):
            ctx.fail(f"'among' must be a list of outputs, got {show(refs)}")
        ctx.spend(len(refs))
        among = tuple(i for i, _ in ctx.indices(refs, ctx.out_names, ctx.n_out, "output"))
        v = v["output"]
    return cls(ctx.out(v), among)


def _argmax(ctx, v):
    return _ranked(ctx, v, "argmax", Argmax)


def _not_argmax(ctx, v):
    return _ranked(ctx, v, "not_argmax", NotArgmax)


def _greater(ctx, v):
    """``{output: j, than: i}``: ``y_j > y_i``."""
    if not isinstance(v, dict):
        ctx.fail("'greater' needs {output: j, than: i}, meaning y_j > y_i")
    ctx.keys(v, ("output", "than"), "'greater'")
    if "output" not in v or "than" not in v:
        ctx.fail("'greater' needs both 'output' and 'than'")
    return Greater(ctx.out(v["output"]), ctx.out(v["than"]))


def _range(ctx, v):
    """``{output: k, min: c, max: d}``, either end optional."""
    if not isinstance(v, dict):
        ctx.fail("'range' needs {output: k, min: c, max: d}")
    ctx.keys(v, ("output", "min", "max"), "'range'")
    if "output" not in v or ("min" not in v and "max" not in v):
        ctx.fail("'range' needs an 'output' and a 'min', a 'max' or both")
    lo = ctx.number(v["min"], "min") if "min" in v else None
    hi = ctx.number(v["max"], "max") if "max" in v else None
    if lo is not None and hi is not None and lo > hi:
        ctx.fail(f"range min {lo} is above max {hi}")
    return InRange(ctx.out(v["output"]), lo, hi)


def _linear(ctx, v):
    """``{coefficients: [...] or {output: c}, greater_than: b}``: ``a · y > b``."""
    if not isinstance(v, dict):
        ctx.fail("'linear' needs {coefficients: [...] or {output: c}, greater_than: b}")
    ctx.keys(v, ("coefficients", "greater_than"), "'linear'")
    coef = v.get("coefficients")
    a = np.zeros(ctx.n_out)
    if isinstance(coef, list):
        if len(coef) != ctx.n_out:
            ctx.fail(f"'linear' lists {len(coef)} coefficients but the model has {ctx.n_out} outputs")
        ctx.spend(len(coef))
        a = np.array([ctx.number(c, "coefficient") for c in coef])
    elif isinstance(coef, dict) and coef:
        ctx.spend(len(coef))
        for i, k in ctx.indices(coef, ctx.out_names, ctx.n_out, "output"):
            a[i] = ctx.number(coef[k], "coefficient")
    else:
        ctx.fail("'linear' needs 'coefficients', a list or a mapping from output to number")
    return Linear(tuple(float(c) for c in a), ctx.number(v.get("greater_than", 0.0), "greater_than"))


def _combination(ctx, v, depth, kind):
    """``all``/``any``: a non-empty list of conditions. The unsafe set of an ``all`` has the sum of
    their alternatives, that of an ``any`` the product; it is counted before it is built."""
    if not isinstance(v, list) or not v:
        ctx.fail(f"'{kind}' needs a non-empty list of conditions, got {show(v)}")
    if depth >= MAX_DEPTH:
        ctx.fail(f"output conditions are nested more than {MAX_DEPTH} levels deep")
    parts = [ctx.condition(c, depth + 1) for c in v]
    counts = [n for _, n in parts]
    n = sum(counts) if kind == "all" else math.prod(counts)
    if n > MAX_ALTERNATIVES:
        ctx.fail(f"the unsafe set of this '{kind}' has {n} alternatives (an 'all' has the sum of its "
                 f"conditions', an 'any' the product), more than the {MAX_ALTERNATIVES} allowed")
    conds = tuple(c for c, _ in parts)
    return (All(conds) if kind == "all" else Any(conds)), n


def _all(ctx, v, depth):
    return _combination(ctx, v, depth, "all")


def _any(ctx, v, depth):
    return _combination(ctx, v, depth, "any")


#: the output conditions by key, in the order messages list them; a new kind is a parser and an entry
CONDITIONS = {
    "greater": _leaf(_greater),
    "argmax": _leaf(_argmax),
    "not_argmax": _leaf(_not_argmax),
    "range": _leaf(_range),
    "linear": _leaf(_linear),
    "all": _all,
    "any": _any,
}
CONDITION_KEYS = tuple(CONDITIONS)


def _first_duplicate(names):
    """The first name that appears twice (None if none): one pass, with a set."""
    seen = set()
    for n in names:
        if n in seen:
            return n
        seen.add(n)
    return None


def _file_keys(ctx, data, n_inputs, n_outputs):
    """The list of properties of a document, its names checked and put in ``ctx``."""
    if data is None:
        ctx.fail("the file is empty; expected a mapping with 'properties' or a list of properties")
    if isinstance(data, dict):
        ctx.keys(data, FILE_KEYS, "the file")
        ctx.in_names = ctx.names(data, "input_names", n_inputs)
        ctx.out_names = ctx.names(data, "output_names", n_outputs)
        if "properties" not in data:
            ctx.fail("the file has no 'properties' (a non-empty list of properties)")
        props = data["properties"]
        if not isinstance(props, list):
            ctx.fail(f"'properties' must be a non-empty list of properties, got {show(props)}", data.line)
        if not props:
            ctx.fail("no properties: expected a non-empty list under 'properties'", data.line)
        return props
    if not isinstance(data, list):
        ctx.fail(f"expected a mapping with 'properties' or a list of properties, got {show(data)}")
    if not data:
        ctx.fail("no properties: the list is empty")
    return data


def read_yaml(path, n_inputs: int, n_outputs: int) -> tuple:
    """Read the properties of a YAML file for a model with the given input and output sizes."""
    return _read_yaml(path, n_inputs, n_outputs)[0]


def _read_yaml(path, n_inputs, n_outputs):
    """The properties of a YAML file and the ``input_names`` it declares."""
    path = Path(path)
    ctx = _Ctx(path, n_inputs, n_outputs, [], [])
    props = _file_keys(ctx, load_yaml(path), n_inputs, n_outputs)
    out = tuple(ctx.parse_property(p, k) for k, p in enumerate(props))
    dup = _first_duplicate(p.name for p in out)
    if dup is not None:
        raise PropertyError(f"{path}: two properties are named {dup!r}")
    return out, list(ctx.in_names)


def input_names(path) -> list:
    """The ``input_names`` a YAML property file declares ([] for none, or for a VNN-LIB file)."""
    path = Path(path)
    if path.suffix.lower() not in (".yaml", ".yml"):
        return []
    data = load_yaml(path)
    if not isinstance(data, dict) or "input_names" not in data:
        return []
    size = len(data["input_names"]) if isinstance(data["input_names"], list) else 0
    return _Ctx(path, size, 0, [], []).names(data, "input_names", size)


def load_properties(path, net) -> tuple:
    """Properties from a ``.yaml``/``.yml`` or ``.vnnlib`` file, checked against ``net``'s sizes."""
    return load_property_file(path, net)[0]


def load_property_file(path, net):
    """``(properties, input_names)`` of a ``.yaml``/``.yml`` or ``.vnnlib`` file (or ``.vnnlib.gz``, as
    VNN-COMP ships them), read once and checked against ``net``'s sizes; ``input_names`` is what a YAML
    file declares ([] for none, or for VNN-LIB)."""
    from nnverify.spec.vnnlib import read_vnnlib

    path = Path(path)
    suffix = path.suffix.lower()
    names = []
    if suffix in (".yaml", ".yml"):
        props, names = _read_yaml(path, net.n_inputs, net.n_outputs)
    elif suffix == ".vnnlib" or path.name.lower().endswith(".vnnlib.gz"):
        props = read_vnnlib(path, net.n_inputs, net.n_outputs)
    else:
        raise PropertyError(f"{path}: expected a .yaml, .yml, .vnnlib or .vnnlib.gz property file")
    for p in props:
        try:
            p.check_model(net)
        except PropertyError as e:
            raise PropertyError(f"{path}: {e}") from None
    return props, names
