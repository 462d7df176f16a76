"""The few parts of the ``onnx`` package the loader reads, without the cost of importing the package.

``import onnx`` takes 0.8 s on the project's machine, nearly all of it in ``ml_dtypes`` (the package's
``__init__`` imports it for the 4- to 16-bit float types), while a verification of an ACAS Xu
instance that one process decides takes 0.3 s. The loader needs the protobuf classes
(``onnx.onnx_ml_pb2``, generated code that imports only ``google.protobuf``) and the operator schemas
(``onnx.onnx_cpp2py_export``, the package's C++ extension); together they import in about 0.05 s.

So, when ``onnx`` is not imported yet, :func:`api` imports just those two modules of the installed
package, under their own names, with a stand-in for the package that lives only while they import.
They stay in ``sys.modules``: a later ``import onnx`` (by the user, or by :meth:`Api.full`) finds them
there and uses the same classes, so nothing is loaded twice and every proto stays one type (a
one-shot import hook hands them to the package as its attributes, as a plain import would). When
anything of this fails (another layout of the package, another version), :func:`api` imports the
whole package instead. (The stand-in is visible to other threads for those 0.05 s: a second call of the
loader waits for the first, but a thread that imports onnx itself meanwhile would meet it.)

What the loader gets from :class:`Api`:

* ``load(path)``: the ``ModelProto`` of a file, parsed by protobuf; a model that keeps tensors in
  external files is read by ``onnx.load`` itself (which resolves them);
* ``to_array(tensor)``: the values of a ``TensorProto``, as ``onnx.numpy_helper.to_array`` gives them,
  for the common element types (float16/32/64, the integers, bool), raw or typed storage; any other
  type goes to ``onnx.numpy_helper`` (``tests/test_onnx_proto.py`` checks that they agree);
* ``attribute_value(attr)``: as ``onnx.helper.get_attribute_value``;
* ``get_schema``, ``SchemaError``, ``opset_version()``: the operator schemas;
* ``full()``: the whole package, imported on demand (the reference evaluator, exotic types).
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
import threading
import types

import numpy as np

# element types read here: onnx's TensorProto.DataType codes, their numpy type and the typed field
# that holds them when there is no raw_data (the 8- and 16-bit types and bool are stored in int32_data)
_TYPES = {
    1: (np.float32, "float_data"),
    2: (np.uint8, "int32_data"),
    3: (np.int8, "int32_data"),
    4: (np.uint16, "int32_data"),
    5: (np.int16, "int32_data"),
    6: (np.int32, "int32_data"),
    7: (np.int64, "int64_data"),
    9: (np.bool_, "int32_data"),
    10: (np.float16, "int32_data"),  # the bit patterns, as uint16
    11: (np.float64, "double_data"),
    12: (np.uint32, "uint64_data"),
    13: (np.uint64, "uint64_data"),
}
_EXTERNAL = 1  # TensorProto.DataLocation.EXTERNAL

_API = None
_LOCK = threading.Lock()


class Api:
    """The loader's view of onnx: ``pb`` is the protobuf module, ``cpp`` the C++ extension."""

    def __init__(self, pb, cpp, package=None):
        self.pb, self.cpp, self.package = pb, cpp, package
        self.ModelProto, self.TensorProto = pb.ModelProto, pb.TensorProto
        self.AttributeProto = pb.AttributeProto
        self.get_schema = cpp.defs.get_schema
        self.SchemaError = cpp.defs.SchemaError

    def full(self):
        """The whole onnx package (imported now if it is not yet)."""
        if self.package is None:
            self.package = importlib.import_module("onnx")
        return self.package

    def opset_version(self) -> int:
        """The newest opset of the standard domain this onnx knows."""
        return int(self.cpp.defs.schema_version_map()[""][1])

    def load(self, path):
        model = self.ModelProto()
        with open(path, "rb") as f:
            model.ParseFromString(f.read())
        if _uses_external_data(model.graph):
            return self.full().load(str(path))
        return model

    def to_array(self, t) -> np.ndarray:
        kind = _TYPES.get(t.data_type)
        if kind is None or t.HasField("segment") or t.data_location == _EXTERNAL:
            self.full()  # the whole package, for what is rarely read here
            return importlib.import_module("onnx.numpy_helper").to_array(t)
        dtype, field = kind
        dims = tuple(int(d) for d in t.dims)
        if t.HasField("raw_data"):
            a = np.frombuffer(t.raw_data, dtype=np.dtype(dtype).newbyteorder("<")).astype(dtype)
        elif t.data_type == 10:
            a = np.array(getattr(t, field), dtype=np.uint16).view(np.float16)
        else:
            a = np.array(getattr(t, field), dtype=dtype)
        if a.size != int(np.prod(dims, dtype=np.int64)):
            raise ValueError(f"tensor {t.name!r} holds {a.size} values for the shape {list(dims)}")
        return a.reshape(dims)

    def attribute_value(self, a):
        if a.ref_attr_name:
            raise ValueError(f"attribute {a.name!r} refers to {a.ref_attr_name!r}, a function's attribute")
        T = self.AttributeProto
        fields = {T.FLOAT: "f", T.INT: "i", T.STRING: "s", T.TENSOR: "t", T.GRAPH: "g",
                  T.SPARSE_TENSOR: "sparse_tensor", T.TYPE_PROTO: "tp"}
        lists = {T.FLOATS: "floats", T.INTS: "ints", T.STRINGS: "strings", T.TENSORS: "tensors",
                 T.GRAPHS: "graphs", T.SPARSE_TENSORS: "sparse_tensors", T.TYPE_PROTOS: "type_protos"}
        if a.type in fields:
            return getattr(a, fields[a.type])
        if a.type in lists:
            return list(getattr(a, lists[a.type]))
        if a.type == T.UNDEFINED:
            return None
        raise ValueError(f"attribute {a.name!r} has an unknown type {a.type}")


def _uses_external_data(graph) -> bool:
    """Some tensor of the graph (initializers, attributes, subgraphs) keeps its values in a file."""
    if any(t.data_location == _EXTERNAL for t in graph.initializer):
        return True
    for node in graph.node:
        for a in node.attribute:
            if a.HasField("t") and a.t.data_location == _EXTERNAL:
                return True
            if any(t.data_location == _EXTERNAL for t in a.tensors):
                return True
            if a.HasField("g") and _uses_external_data(a.g):
                return True
            if any(_uses_external_data(g) for g in a.graphs):
                return True
    return False


_LIGHT = ("onnx_ml_pb2", "onnx_cpp2py_export")


class _Reattach(importlib.abc.MetaPathFinder):
    """Once: when the onnx package itself is imported, its light submodules become its attributes
    before its ``__init__`` runs (a submodule found in ``sys.modules`` is not attached by the import
    system)."""

    def find_spec(self, name, path=None, target=None):
        if name != "onnx":
            return None
        sys.meta_path.remove(self)  # the other finders, for the spec (a probe alone keeps the hook)
        try:
            spec = importlib.util.find_spec(name)
        finally:
            sys.meta_path.insert(0, self)
        if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return spec
        exec_module = spec.loader.exec_module
        hook = self

        def attach_then_exec(module):
            if hook in sys.meta_path:  # the package itself is imported now: the hook is done
                sys.meta_path.remove(hook)
            for short in _LIGHT:
                sub = sys.modules.get(f"onnx.{short}")
                if sub is not None:
                    setattr(module, short, sub)
            exec_module(module)

        spec.loader.exec_module = attach_then_exec
        return spec


def _light_modules():
    """``onnx.onnx_ml_pb2`` and ``onnx.onnx_cpp2py_export``, imported without the package's
    ``__init__`` (see the module docstring), or None."""
    spec = importlib.util.find_spec("onnx")
    if spec is None or not spec.submodule_search_locations:
        return None
    stand_in = types.ModuleType("onnx")
    stand_in.__path__ = list(spec.submodule_search_locations)
    sys.modules["onnx"] = stand_in
    try:
        pb = importlib.import_module("onnx.onnx_ml_pb2")
        cpp = importlib.import_module("onnx.onnx_cpp2py_export")
        cpp.defs.get_schema  # noqa: B018 (the attribute the loader needs)
    except Exception:
        for name in list(sys.modules):
            if name.startswith(tuple(f"onnx.{short}" for short in _LIGHT)):
                del sys.modules[name]
        return None
    else:
        sys.meta_path.insert(0, _Reattach())
        return pb, cpp
    finally:
        if sys.modules.get("onnx") is stand_in:
            del sys.modules["onnx"]


def api() -> Api:
    """The loader's view of onnx (built once per process, under a lock: a second thread waits for the
    first rather than meeting its stand-in)."""
    global _API
    if _API is not None:
        return _API
    with _LOCK:
        return _build()


def _build() -> Api:
    global _API
    if _API is None:
        onnx = sys.modules.get("onnx")
        light = None if onnx is not None else _light_modules()
        if light is None:
            onnx = importlib.import_module("onnx")
            _API = Api(importlib.import_module("onnx.onnx_ml_pb2"), importlib.import_module("onnx.onnx_cpp2py_export"),
                       onnx)
        else:
            _API = Api(*light)
    return _API
