"""Properties: input boxes, the unsafe output sets, and their readers.

:mod:`~nnverify.spec.property` (boxes, conditions, :class:`Property`), :mod:`~nnverify.spec.yaml_file`
and :mod:`~nnverify.spec.yaml_reader` (YAML, ``load_properties``), :mod:`~nnverify.spec.vnnlib`,
:mod:`~nnverify.spec.indices` (input and output indices, checked in one place) and
:mod:`~nnverify.spec.volume` (volumes and shares of a property's domain).
"""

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
