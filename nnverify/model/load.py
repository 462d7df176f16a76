"""``load_model``: one entry point for every kind of model nnverify reads."""

from __future__ import annotations

import sys
from pathlib import Path

from nnverify.errors import ModelError
from nnverify.model.network import Network


def load_model(model, output: str | None = None) -> Network:
    """Load an ONNX file (path), a torch ``nn.Sequential``, or pass a ``Network`` through.

    ``output`` names the ONNX output (or any tensor of the graph) to verify: needed when the graph has
    several (an exported policy's actions, values and log-probabilities); the nodes that do not feed
    it are not read."""
    if isinstance(model, Network):
        return model
    if output is not None and not isinstance(model, (str, Path)):
        raise ModelError("output= chooses an output of an ONNX file; this model is not one")
    if isinstance(model, (str, Path)):
        path = Path(model)
        if path.suffix.lower() != ".onnx":
            raise ModelError(f"{path}: expected an .onnx file (export torch models with torch.onnx.export)")
        from nnverify.model.onnx_loader import load_onnx

        return load_onnx(path, output)
    torch = sys.modules.get("torch")
    if torch is not None and isinstance(model, torch.nn.Module):
        from nnverify.model.torch_loader import load_torch

        return load_torch(model)
    raise ModelError(f"cannot load a model from {type(model).__name__}: give an .onnx path or a torch module")
