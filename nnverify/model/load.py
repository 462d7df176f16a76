"""``load_model``: one entry point for every kind of model nnverify reads."""

from __future__ import annotations

import sys
from pathlib import Path

from nnverify.errors import ModelError
from nnverify.model.network import Network


def file_sha256(path) -> str:
    """The SHA-256 of a file's bytes (hex), read in blocks: what ties a report to the model it checked."""
    import hashlib

    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def load_model(model, output=None, example_input=None, normalize=None) -> Network:
    """Load an ONNX file (path), a torch module (an ``nn.Sequential`` directly; any other traceable
    module through ONNX, given ``example_input``; a Stable-Baselines3 algorithm or policy as its
    decision network), or pass a ``Network`` through.

    ``output`` names the ONNX output (or any tensor of the graph) to verify: needed when the graph has
    several (an exported policy's actions, values and log-probabilities); the nodes that do not feed
    it are not read. For a torch module with several outputs, their index.

    ``normalize`` puts an observation normalisation in front, exactly: a Stable-Baselines3
    ``VecNormalize`` or ``(mean, var[, clip[, eps]])`` (:mod:`nnverify.model.normalize`), so that
    properties are stated on raw observations."""
    net = _load(model, output, example_input)
    if normalize is None:
        return net
    from nnverify.model.normalize import with_normalization

    return with_normalization(net, normalize)


def _load(model, output, example_input) -> Network:
    if isinstance(model, Network):
        return model
    if isinstance(model, (str, Path)):
        path = Path(model)
        if path.suffix.lower() != ".onnx":
            raise ModelError(f"{path}: expected an .onnx file (export torch models with torch.onnx.export)")
        from nnverify.model.onnx_loader import load_onnx

        return load_onnx(path, output)
    torch = sys.modules.get("torch")
    if torch is not None and (isinstance(model, torch.nn.Module) or hasattr(model, "policy")):
        from nnverify.model.torch_loader import load_torch

        return load_torch(model, example_input, output)
    raise ModelError(f"cannot load a model from {type(model).__name__}: give an .onnx path or a torch module")
