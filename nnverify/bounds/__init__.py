"""Bound methods chosen by name, and the property margin folded into the last layer.

``compute_bounds(net, lower, upper, method="interval")`` is the public entry point. A method is a function
``(layers, lower, upper, keep=False, upper_needed=True, prior=None) -> Bounds`` on batches
(:class:`~nnverify.bounds.base.Bounds`: ``pre`` and ``coef`` filled with ``keep=True``; ``prior``: bounds
known to hold entering some layers, see :mod:`nnverify.bounds.prior`); :data:`METHODS` maps names to
them, so adding a method means adding an entry here, not editing the layers. With
``upper_needed=False`` a method may return looser (still sound) upper bounds to save work.

Each method keeps one rule per layer kind in a table keyed by the classes of
:mod:`nnverify.model.layers` (``interval.IBP``, ``linear.LINEAR``, ``crown.CROWN``; ``alpha`` is crown
with the outputs' ReLU slopes optimised, :mod:`nnverify.bounds.alpha`); the forward methods share one
layer loop, :func:`~nnverify.bounds.base.propagate`.

The verifier never bounds ``y`` and then subtracts intervals: for the rows ``A`` of a property's unsafe
set it bounds the margins ``A y - b`` directly, by composing ``A`` into the network's last affine layer
(:func:`margin_layers`). The bound of ``y_j - y_i`` then comes from the difference of the two weight
rows, which is exact for an affine map over a box, where ``[y_j] - [y_i]`` is not.
"""

from __future__ import annotations

import numpy as np

from nnverify.bounds.alpha import alpha_bounds, alpha_search_bounds
from nnverify.bounds.base import Bounds
from nnverify.bounds.crown import crown_bounds, crown_search_bounds
from nnverify.bounds.interval import interval_bounds
from nnverify.bounds.linear import linear_bounds
from nnverify.errors import OptionsError, PropertyError
from nnverify.model.network import Dense, FusionOverflow, Network, compose


class _Valid:
    """A bound method whose every bound is a valid one: an end that is NaN, a lower end of ``+inf`` or
    an upper end of ``-inf`` (overflow: see :func:`nnverify.fparith.valid`) becomes the infinite bound
    on its side, which proves nothing, so the box it belongs to stays unknown. The methods already do
    this layer by layer; this is the last guard, also over the bounds entering each layer (``pre``),
    so a child box is never handed one. (A class, not a closure: it is pickled to the worker
    processes.)"""

    def __init__(self, fn):
        self.fn = fn
        self.__name__ = fn.__name__
        self.__doc__ = fn.__doc__

    def __call__(self, layers, lower, upper, keep: bool = False, upper_needed: bool = True, prior=None) -> Bounds:
        with np.errstate(over="ignore", invalid="ignore", under="ignore", divide="ignore"):
            return self.fn(layers, lower, upper, keep=keep, upper_needed=upper_needed, prior=prior).valid()


METHODS = {
    "interval": _Valid(interval_bounds),
    "linear": _Valid(linear_bounds),
    "crown": _Valid(crown_bounds),
    "alpha": _Valid(alpha_bounds),
}


#: the variants a search bounds its boxes with, where one differs from the method of that name: crown
#: and alpha with ``lazy=True`` (:func:`~nnverify.bounds.crown.crown_bounds`: the forward linear pass
#: stops before the first refined ReLU; faster, and not always as tight as ``linear``)
SEARCH = {
    "crown": _Valid(crown_search_bounds),
    "alpha": _Valid(alpha_search_bounds),
}


def get_method(name: str, search: bool = False):
    """The bound method of that name; ``search=True``: the variant a search uses (:data:`SEARCH`)."""
    if search and name in SEARCH:
        return SEARCH[name]
    try:
        return METHODS[name]
    except KeyError:
        raise OptionsError(f"unknown bound method {name!r}; choose one of {', '.join(sorted(METHODS))}") from None


def compute_bounds(net: Network, lower, upper, method: str = "interval") -> Bounds:
    """Sound bounds on the outputs of ``net`` over the boxes ``[lower, upper]``.

    ``lower`` and ``upper`` have shape (n, n_inputs) for a batch of boxes, or (n_inputs,) for one; the
    result's ``lower`` and ``upper`` have shape (n, n_outputs) or (n_outputs,) (it unpacks as
    ``lower, upper``). Every output value of every point of a box lies inside its computed interval,
    for the exact real-number semantics of the stored weights.
    """
    fn = get_method(method)
    lo, hi = _as_batch(net, lower, upper)
    out = fn(net.layers, lo, hi)
    return out.select(0) if np.ndim(lower) == 1 else out


def _as_batch(net, lower, upper):
    lo = np.atleast_2d(np.asarray(lower, dtype=np.float64))
    hi = np.atleast_2d(np.asarray(upper, dtype=np.float64))
    if lo.shape != hi.shape or lo.shape[1] != net.n_inputs:
        raise PropertyError(
            f"bounds need lower and upper of shape (n, {net.n_inputs}), got {lo.shape} and {hi.shape}"
        )
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))) or np.any(lo > hi):
        raise PropertyError("box bounds must be finite with lower <= upper")
    return lo, hi


def margin_layers(net: Network, A, b) -> tuple:
    """The layers of ``x -> A net(x) - b``, with ``A`` composed into the last affine layer."""
    spec = Dense(np.asarray(A, dtype=np.float64), -np.asarray(b, dtype=np.float64))
    layers = list(net.layers)
    if isinstance(layers[-1], Dense):
        try:
            layers[-1] = compose(layers[-1], spec)
            return tuple(layers)
        except FusionOverflow:  # kept as a layer of its own: the bound methods take two affine layers in a row
            pass
    layers.append(spec)
    return tuple(layers)
