"""Observation normalisation in front of a network, exactly: VecNormalize's ``clip((x - mean) /
sqrt(var + eps), -c, c)`` as layers of the network model.

A policy trained behind Stable-Baselines3's ``VecNormalize`` decides on normalised observations;
properties are naturally written on raw ones. :func:`with_normalization` prepends

* ``Dense(diag(s), -mean * s)`` with ``s = 1 / sqrt(var + eps)``, computed in float64; ``s`` and the
  bias are off the real values by a few roundings, which the layer carries as its error terms
  (``w_err = 8u |s|``: the sum, the square root and the division are one rounding each, relative;
  ``b_err = 16u |mean s|``), so bounds stay sound for the real-number normalisation of the stored
  statistics;
* with a clip ``c``, ``clip(v, -c, c) = c - relu(2c - relu(v + c))``, two ReLU layers, exact in reals.

The first of those layers fuses with the network's own first layer where nothing lies between (no
clip), with the rounding of the fusion tracked as for any other (:func:`nnverify.model.network.compose`).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from nnverify.errors import ModelError
from nnverify.fparith import U
from nnverify.model.network import Dense, Network, ReLU, simplify
from nnverify.model.onnx_loader import MAX_SQUARE


def statistics(source):
    """``(mean, var, clip, eps)`` of a VecNormalize (its ``obs_rms``, ``clip_obs`` and ``epsilon``), or
    of a tuple ``(mean, var)``, ``(mean, var, clip)`` or ``(mean, var, clip, eps)``."""
    rms = getattr(source, "obs_rms", None)
    if rms is not None:
        if isinstance(rms, dict):
            raise ModelError("VecNormalize of dict observations is not supported")
        if not getattr(source, "norm_obs", True):
            return None
        return rms.mean, rms.var, getattr(source, "clip_obs", None), getattr(source, "epsilon", 1e-8)
    values = tuple(source)
    if not 2 <= len(values) <= 4:
        raise ModelError("normalize= takes a VecNormalize or (mean, var[, clip[, eps]])")
    mean, var = values[:2]
    clip = values[2] if len(values) > 2 else None
    eps = values[3] if len(values) > 3 else 1e-8
    return mean, var, clip, eps


def with_normalization(net: Network, source) -> Network:
    """``net`` behind the normalisation ``source`` describes (see :func:`statistics`)."""
    stats = statistics(source)
    if stats is None:
        return net
    mean, var, clip, eps = stats
    mean = np.asarray(mean, dtype=np.float64).reshape(-1)
    var = np.asarray(var, dtype=np.float64).reshape(-1)
    d = net.n_inputs
    if d > MAX_SQUARE:
        raise ModelError(f"normalisation of {d} inputs would be a {d} x {d} layer; at most {MAX_SQUARE} are supported")
    if mean.shape != (d,) or var.shape != (d,):
        raise ModelError(f"normalisation statistics of {mean.size} and {var.size} values for a network of {d} inputs")
    eps = float(eps)
    with np.errstate(over="ignore"):
        total = var + eps
        s = 1.0 / np.sqrt(total)
    if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(total)) and np.all(total > 0)):
        raise ModelError("normalisation statistics must be finite, with var + eps > 0 and finite")
    bias = -mean * s
    layers = [Dense(np.diag(s), bias, w_err=8 * U * np.abs(s), b_err=16 * U * np.abs(bias) + 2.0**-1074)]
    if clip is not None and np.isfinite(clip):
        c = float(clip)
        if not c > 0:
            raise ModelError(f"the clip of the normalisation must be > 0, got {c}")
        eye = np.eye(d)
        layers += [Dense(eye, np.full(d, c)), ReLU(), Dense(-eye, np.full(d, 2 * c)), ReLU(),
                   Dense(-eye, np.full(d, c))]  # c - relu(2c - relu(v + c)); 2c is exact
    try:
        fused = simplify(layers + list(net.layers))
    except ModelError as e:
        raise ModelError(f"{net.source or 'network'}: normalisation in front: {e}") from None
    return replace(net, layers=tuple(fused))
