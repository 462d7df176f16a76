"""Properties: input boxes, the unsafe output sets, and their readers (YAML, VNN-LIB)."""

from nnverify.spec.property import (
    All,
    Any,
    Argmax,
    Box,
    Greater,
    InRange,
    Linear,
    NotArgmax,
    Polytope,
    Property,
)

__all__ = ["All", "Any", "Argmax", "Box", "Greater", "InRange", "Linear", "NotArgmax", "Polytope", "Property"]
