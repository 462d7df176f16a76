"""Read a torch ``nn.Sequential`` (nested too) into the explicit network model."""

from __future__ import annotations

import numpy as np

from nnverify.errors import ModelError
from nnverify.network import Dense, LeakyReLU, Network, ReLU, Sigmoid, Tanh, simplify


def _leaves(module):
    import torch.nn as nn

    if isinstance(module, nn.Sequential):
        for child in module:
            yield from _leaves(child)
    else:
        yield module


def load_torch(module) -> Network:
    import torch.nn as nn

    simple = {nn.ReLU: ReLU, nn.Tanh: Tanh, nn.Sigmoid: Sigmoid}
    skip = (nn.Flatten, nn.Identity, nn.Dropout)
    layers, n_in = [], None
    for leaf in _leaves(module):
        if isinstance(leaf, nn.Linear):
            W = leaf.weight.detach().cpu().double().numpy()
            b = leaf.bias.detach().cpu().double().numpy() if leaf.bias is not None else np.zeros(W.shape[0])
            n_in = W.shape[1] if n_in is None else n_in
            layers.append(Dense(W, b))
        elif type(leaf) in simple:
            layers.append(simple[type(leaf)]())
        elif isinstance(leaf, nn.LeakyReLU):
            layers.append(LeakyReLU(float(leaf.negative_slope)))
        elif isinstance(leaf, skip):
            continue
        else:
            raise ModelError(
                f"torch module {type(leaf).__name__} is not supported; nn.Sequential of Linear, ReLU, "
                "LeakyReLU, Tanh, Sigmoid, Flatten and Identity loads directly. For anything else, export "
                "the model with torch.onnx.export(model, example_input, 'model.onnx') and load the ONNX file"
            )
    if n_in is None:
        raise ModelError("the torch module has no Linear layer")
    if not isinstance(layers[0], Dense):
        layers.insert(0, Dense(np.eye(n_in), np.zeros(n_in)))
    return Network(simplify(layers), (n_in,), "input", "output", type(module).__name__)
