"""``load_model``: one entry point for every kind of model nnverify reads."""

from __future__ import annotations

import sys
from pathlib import Path

from nnverify.errors import ModelError
from nnverify.model.network import Network


def load_model(model) -> Network:
    """Load an ONNX file (path), a torch ``nn.Sequential``, or pass a ``Network`` through."""
    if isinstance(model, Network):
        return model
    if isinstance(model, (str, Path)):
        path = Path(model)
        if path.suffix.lower() != ".onnx":
            raise ModelError(f"{path}: expected an .onnx file (export torch models with torch.onnx.export)")
        from nnverify.model.onnx_loader import load_onnx

        return load_onnx(path)
    torch = sys.modules.get("torch")
    if torch is not None and isinstance(model, torch.nn.Module):
        from nnverify.model.torch_loader import load_torch

        return load_torch(model)
    raise ModelError(f"cannot load a model from {type(model).__name__}: give an .onnx path or a torch module")
