"""The network model: a small, explicit tuple of layers, and the plain forward pass.

The layer kinds and their own float semantics live in :mod:`nnverify.model.layers` (re-exported
here). Loaders (ONNX, torch) only build this model. Every affine piece of a network ends up in a ``Dense``
layer; consecutive affine maps are fused into one by :func:`compose`, which keeps a rigorous bound of
the rounding error of the fused weights, so that bounds computed on the fused layer still hold for the
real-number semantics of the stored weights.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from nnverify.errors import ModelError
from nnverify.fparith import ETA, SLACK, gamma
from nnverify.model.layers import ACTIVATIONS, LAYER_KINDS, Dense, LeakyReLU, ReLU, Sigmoid, Softmax, Tanh

__all__ = ["ACTIVATIONS", "LAYER_KINDS", "Dense", "FusionOverflow", "LeakyReLU", "Network", "ReLU", "Sigmoid",
           "Softmax", "Tanh", "compose", "describe", "forward", "forward_layers", "simplify"]

FORWARD_BYTES = 32 << 20  # memory for one layer's values in one chunk of a forward pass


@dataclass(frozen=True, eq=False)
class Network:
    """A feed-forward network: ``layers`` applied in order to a flat input vector.

    ``input_shape`` is the shape the model was exported with (batch dimension included when the
    file had one); the verifier works on the flattened vector of ``n_inputs`` values.
    """

    layers: tuple
    input_shape: tuple = ()
    input_name: str = "input"
    output_name: str = "output"
    source: str = ""
    sha256: str = ""  #: the SHA-256 of the file it was read from (hex), or ""
    sizes: tuple = field(init=False, default=())

    def __post_init__(self):
        layers = tuple(self.layers)
        if not layers:
            raise ModelError(f"{self.source or 'network'}: the network has no layers")
        if not isinstance(layers[0], Dense):
            raise ModelError(f"{self.source or 'network'}: the first layer must be affine")
        sizes = [layers[0].in_size]
        for layer in layers:
            if type(layer) not in LAYER_KINDS:  # the bound methods' tables are keyed by these classes
                raise ModelError(f"unknown layer {layer!r}; the layer kinds are "
                                 f"{', '.join(kind.__name__ for kind in LAYER_KINDS)}")
            if layer.is_affine:
                if layer.in_size != sizes[-1]:
                    raise ModelError(
                        f"{self.source or 'network'}: a layer takes {layer.in_size} inputs "
                        f"but the one before gives {sizes[-1]}"
                    )
                sizes.append(layer.out_size)
            else:
                if layer.units is not None and layer.units.size != sizes[-1]:
                    raise ModelError(f"{self.source or 'network'}: a {layer.name} layer's units mask has "
                                     f"{layer.units.size} entries but the layer before gives {sizes[-1]} values")
                sizes.append(sizes[-1])
        object.__setattr__(self, "layers", layers)
        object.__setattr__(self, "sizes", tuple(sizes))
        if not self.input_shape:
            object.__setattr__(self, "input_shape", (sizes[0],))

    @property
    def n_inputs(self) -> int:
        return self.sizes[0]

    @property
    def n_outputs(self) -> int:
        return self.sizes[-1]

    @property
    def n_params(self) -> int:
        return sum(layer.n_params for layer in self.layers)

    def __call__(self, x):
        return forward(self, x)


def forward(net: Network, x) -> np.ndarray:
    """The plain float64 forward pass of a batch ``x`` of shape (n, n_inputs) (or one point)."""
    x = np.asarray(x, dtype=np.float64)
    rows = np.atleast_2d(x)
    step = max(1, FORWARD_BYTES // (8 * max(net.sizes)))  # rows per chunk: memory stays bounded
    if rows.shape[0] <= step:
        h = forward_layers(net.layers, rows)[-1]
    else:
        h = np.concatenate([forward_layers(net.layers, rows[s:s + step])[-1] for s in range(0, rows.shape[0], step)])
    return h[0] if x.ndim == 1 else h


def forward_layers(layers, x, keep: bool = False) -> list:
    """The float64 pass of a batch through ``layers``: ``[output]``, or every layer's input and the
    output (``keep=True``, for back-propagation)."""
    acts = [x]
    h = x
    with np.errstate(over="ignore", invalid="ignore"):  # an overflow gives inf or NaN, which prove nothing
        for layer in layers:
            h = layer.forward(h)
            if keep:
                acts.append(h)
    return acts if keep else [h]


def compose(first: Dense, second: Dense) -> Dense:
    """The affine map ``second(first(x))`` as one Dense layer, with a rigorous rounding-error bound.

    With ``W = fl(W2 W1)`` and ``b = fl(W2 b1 + b2)`` (inner dimension ``k``) and the layers' own error
    terms ``(e_w1, e_b1)``, ``(e_w2, e_b2)``, for every ``x`` with ``max|x| <= X``::

        |y_true - (W x + b)| <= [gamma(k) |W2||W1|1 + |W2| e_w1 + e_w2 max(rowsum|W1| + e_w1)] X
                              + gamma(k+1)(|W2||b1| + |b2|) + |W2| e_b1 + e_w2 max(|b1| + e_b1) + e_b2

    The gamma(k) term is dropped when either matrix is the identity: each entry is then one product.
    """
    if first.out_size != second.in_size:
        raise ModelError(f"cannot compose a layer of {first.out_size} outputs with one of {second.in_size} inputs")
    k = first.out_size
    with np.errstate(over="ignore", invalid="ignore"):
        W, b, w_err, b_err = _fused(first, second, k)
    if not all(np.all(np.isfinite(a)) for a in (W, b, w_err, b_err)):
        raise FusionOverflow(f"fusing a layer of {first.in_size} -> {k} with one of {k} -> {second.out_size} "
                             "overflows")
    return Dense(W, b, w_err, b_err)


class FusionOverflow(ArithmeticError):
    """Two affine layers whose product, or its error terms, overflow: keep them apart."""


def _fused(first, second, k):
    W = second.W @ first.W
    b = second.W @ first.b + second.b
    A2 = np.abs(second.W)
    rows1 = first.row_sums + first.w_err
    exact_product = _is_identity(first.W) or _is_identity(second.W)  # each entry is a single product
    w_err = (0.0 if exact_product else gamma(k) * (A2 @ first.abs_W).sum(axis=1)) + A2 @ first.w_err \
        + second.w_err * rows1.max()
    b_err = (
        gamma(k + 1) * (A2 @ np.abs(first.b) + np.abs(second.b))
        + A2 @ first.b_err
        + second.w_err * (np.abs(first.b) + first.b_err).max()
        + second.b_err
    )
    # each entry of W may lose (k + 2) ETA to underflow; w_err bounds a row's error sum over the inputs
    w_err = w_err * SLACK + (0.0 if exact_product else (k + 2) * ETA * first.in_size)
    b_err = b_err * SLACK + (k + 2) * ETA
    return W, b, w_err, b_err


def _is_identity(W) -> bool:
    return W.shape[0] == W.shape[1] and np.array_equal(W, np.eye(W.shape[0]))


def simplify(layers) -> tuple:
    """Fuse every run of consecutive Dense layers into one (two whose fusion overflows stay apart)."""
    out = []
    for layer in layers:
        if isinstance(layer, Dense) and out and isinstance(out[-1], Dense):
            try:
                out[-1] = compose(out[-1], layer)
                continue
            except FusionOverflow:
                pass
        out.append(layer)
    return tuple(out)


def describe(net: Network) -> str:
    """A few lines naming each layer, its shape and the parameter count, for ``nnverify info``."""
    lines = [f"model: {net.source or '(in memory)'}",
             f"input: {net.input_name} shape {list(net.input_shape)} ({net.n_inputs} values)"]
    for i, layer in enumerate(net.layers):
        lines.append(f"  {i:>3}  {layer.describe(net.sizes[i])}")
    lines.append(f"output: {net.output_name} ({net.n_outputs} values)")
    lines.append(f"parameters: {net.n_params}")
    return "\n".join(lines)
