"""The network model: layers, the network, the loaders and the exact (rational) semantics.

Everything above this package sees a network only as a :class:`Network` of layers; the loaders
(ONNX, torch) build one and nothing else."""

from nnverify.model.load import load_model
from nnverify.model.network import Dense, LeakyReLU, Network, ReLU, Sigmoid, Softmax, Tanh

__all__ = ["Dense", "LeakyReLU", "Network", "ReLU", "Sigmoid", "Softmax", "Tanh", "load_model"]
