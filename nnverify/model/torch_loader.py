"""Read a torch module into the explicit network model.

An ``nn.Sequential`` (nested too) of the layers nnverify knows is read directly. Only modules that
compute what their class says are read that way: a subclass that overrides ``forward``, a module with
forward hooks or a Dropout in training mode is refused, since its output is not that of the layer
read here.

Any other module (a CleanRL ``Agent``'s actor, a residual block, a module with its own ``forward``)
is read through ONNX: exported with ``torch.onnx.export`` (the TorchScript exporter, in evaluation
mode, without folding constants: torch would fold expressions of the parameters in float32, and the
ONNX loader folds only what is exact and refuses the rest) for an ``example_input``, to a temporary file that the ONNX loader reads
with every check it makes. A Stable-Baselines3 algorithm or policy is read as the network its
deterministic decision comes from (:mod:`nnverify.model.sb3_policy`).
"""

from __future__ import annotations

import numpy as np

from nnverify.errors import ModelError
from nnverify.model.network import Dense, LeakyReLU, Network, ReLU, Sigmoid, Tanh, simplify


def _where(name, module) -> str:
    return f"torch module {name or '(the model)'!r} ({type(module).__name__})"


def _check_module(name, module, kind):
    """Refuse a module whose forward is not ``kind``'s own, or whose output hooks may change."""
    from torch.nn.modules import module as base

    if type(module).forward is not kind.forward:
        raise ModelError(f"{_where(name, module)} overrides forward() of {kind.__name__}, which nnverify does not "
                         "read; export the model with torch.onnx.export and load the ONNX file")
    hooks = (module._forward_hooks, module._forward_pre_hooks,
             getattr(base, "_global_forward_hooks", {}), getattr(base, "_global_forward_pre_hooks", {}))
    if any(hooks):
        raise ModelError(f"{_where(name, module)}: forward hooks (on it or global ones) can change its output; "
                         "remove them (for weight norm: torch.nn.utils.remove_weight_norm)")


def _leaves(module, name=""):
    from torch import nn

    if isinstance(module, nn.Sequential):
        _check_module(name, module, nn.Sequential)
        for child_name, child in module.named_children():
            yield from _leaves(child, f"{name}.{child_name}" if name else child_name)
    else:
        yield name, module


def _array(name, module, t) -> np.ndarray:
    if t.is_complex():
        raise ModelError(f"{_where(name, module)} has complex weights; nnverify reads real-valued networks")
    try:
        return t.detach().cpu().double().numpy()
    except (RuntimeError, ValueError) as e:  # a meta, lazy or otherwise unmaterialised tensor
        raise ModelError(f"{_where(name, module)}: cannot read its weights ({e})") from None


def _make(name, leaf, kind, *args) -> list:
    """``[kind(*args)]``; its own complaints (a NaN weight ...) name the module."""
    try:
        return [kind(*args)]
    except ModelError as e:
        raise ModelError(f"{_where(name, leaf)}: {e}") from None


def _layers(name, leaf) -> list:
    """The layers one supported leaf module stands for."""
    from torch import nn

    kinds = (nn.Linear, nn.ReLU, nn.Tanh, nn.Sigmoid, nn.LeakyReLU, nn.Dropout, nn.Flatten, nn.Identity)
    kind = next((k for k in kinds if isinstance(leaf, k)), None)
    if kind is None:
        raise ModelError(
            f"{_where(name, leaf)}: {type(leaf).__name__} is not supported; nn.Sequential of Linear, ReLU, "
            "LeakyReLU, Tanh, Sigmoid, Flatten, Identity and Dropout loads directly. For anything else, export "
            "the model with torch.onnx.export(model, example_input, 'model.onnx') and load the ONNX file"
        )
    _check_module(name, leaf, kind)
    if kind is nn.Linear:
        W = _array(name, leaf, leaf.weight)
        b = _array(name, leaf, leaf.bias) if leaf.bias is not None else np.zeros(W.shape[0])
        return _make(name, leaf, Dense, W, b)
    if kind is nn.LeakyReLU:
        return _make(name, leaf, LeakyReLU, float(leaf.negative_slope))
    if kind is nn.Dropout and leaf.training and leaf.p > 0:
        raise ModelError(f"{_where(name, leaf)} is in training mode: it zeroes values at random; "
                         "call model.eval() before loading")
    simple = {nn.ReLU: ReLU, nn.Tanh: Tanh, nn.Sigmoid: Sigmoid}
    return [simple[kind]()] if kind in simple else []


def load_torch(module, example_input=None, output=None) -> Network:
    """The network of a torch module (see the module docstring); ``example_input`` (a tensor or array
    of the input's shape, batch included) is needed for modules that are not a plain
    ``nn.Sequential``; ``output`` picks an output of a module with several (its index, or the
    ONNX name ``output_<i>``)."""
    from torch import nn

    from nnverify.model.sb3_policy import decision_network, is_sb3

    if is_sb3(module):
        head, example, _ = decision_network(module)
        return _via_onnx(head, example if example_input is None else example_input, output,
                         type(getattr(module, "policy", module)).__name__)
    if isinstance(module, nn.Sequential) and output is None:
        try:
            return _sequential(module)
        except ModelError:
            if example_input is None:
                raise
    if example_input is None:
        raise ModelError(f"torch model {type(module).__name__}: not an nn.Sequential of Linear and activation "
                         "layers; give an example input to read it through ONNX: load_model(module, example_input)")
    return _via_onnx(module, example_input, output, type(module).__name__)


def _via_onnx(module, example_input, output, label) -> Network:
    """``module`` exported to ONNX for ``example_input`` and read back by the ONNX loader."""
    import tempfile
    import warnings
    from dataclasses import replace
    from pathlib import Path

    import torch

    from nnverify.model.onnx_loader import load_onnx

    x = torch.as_tensor(np.asarray(example_input) if not isinstance(example_input, torch.Tensor) else example_input)
    params = next(module.parameters(), None)
    x = x.to(params.dtype if params is not None and params.is_floating_point() else torch.float32)
    modes = [(m, m.training) for m in module.modules()]  # every submodule's own mode, given back below
    try:
        module.eval()
        with torch.no_grad():
            y = module(x)
        n_out = len(y) if isinstance(y, (tuple, list)) else 1
        names = ["output"] if n_out == 1 else [f"output_{i}" for i in range(n_out)]
        if isinstance(output, int):
            if not 0 <= output < n_out:
                raise ModelError(f"torch model {label}: output {output} of {n_out}")
            output = names[output]
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "model.onnx"
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    # a value the trace turns into a Python constant (a branch on the data) would hold for
                    # the example input only: refused
                    warnings.simplefilter("error", torch.jit.TracerWarning)
                    torch.onnx.export(module, (x,), str(path), input_names=["input"], output_names=names,
                                      dynamo=False, do_constant_folding=False, training=torch.onnx.TrainingMode.EVAL)
            except torch.jit.TracerWarning as e:
                raise ModelError(f"torch model {label}: its computation depends on the input beyond what a trace "
                                 f"records ({str(e)[:160]}); export it to ONNX yourself and load the file") from None
            except Exception as e:  # untraceable control flow, unsupported operators
                raise ModelError(f"torch model {label}: torch.onnx.export failed ({type(e).__name__}: "
                                 f"{str(e)[:200]})") from None
            try:
                net = load_onnx(path, output)
            except ModelError as e:
                raise ModelError(f"torch model {label} (read through ONNX): "
                                 f"{str(e).replace(str(path) + ': ', '')}") from None
    finally:
        for m, training in modes:
            m.training = training
    return replace(net, source=label, sha256="")


def _sequential(module) -> Network:
    layers = []
    for name, leaf in _leaves(module):
        layers += _layers(name, leaf)
    dense = [l for l in layers if isinstance(l, Dense)]
    if not dense:
        raise ModelError("the torch module has no Linear layer")
    n_in = dense[0].in_size
    if not isinstance(layers[0], Dense):
        layers.insert(0, Dense(np.eye(n_in), np.zeros(n_in)))
    try:
        layers = simplify(layers)
    except ModelError as e:
        raise ModelError(f"torch model {type(module).__name__}: fusing consecutive affine layers: {e}") from None
    return Network(layers, (n_in,), "input", "output", type(module).__name__)
