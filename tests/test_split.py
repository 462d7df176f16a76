"""The split heuristics: relax's charges on a hand-computed network, its fallbacks, and that every
heuristic picks a side that can be cut."""

import numpy as np
import pytest
from helpers import random_net

from nnverify.bounds import get_method, margin_layers
from nnverify.model.network import Dense, Network, ReLU, Tanh
from nnverify.search.split import SPLITS, _relax_charge, split_relax, split_smear


def _hand_net():
    """x in [-1, 1]^2; unit a = x0 (unstable: [-1, 1], triangle height 1/2), unit b = 3 x1 + 4
    (active: [1, 7]); one output row y = relu(a) + relu(b)."""
    return (Dense(np.array([[1.0, 0.0], [0.0, 3.0]]), np.array([0.0, 4.0])), ReLU(),
            Dense(np.array([[1.0, 1.0]]), np.array([0.0])))


def test_relax_charges_the_input_behind_the_only_triangle():
    layers = _hand_net()
    lo, hi = -np.ones((1, 2)), np.ones((1, 2))
    b = get_method("crown")(layers, lo, hi, keep=True)
    rows = np.zeros(1, dtype=int)
    # unit a: |lam| = 1, height 1/2 over a range of 2; x0 spans all of it, x1 none; unit b is stable
    assert np.allclose(_relax_charge(layers, b.pre, rows, 2), [[0.25, 0.0]])
    # smear prefers x1 (the row moves 6 along it, 2 along x0); relax's sum of shares is 1 + 1/3 for
    # x0 against 0 + 1 for x1
    assert split_smear(layers, lo, hi, np.ones(2), rows, b).tolist() == [1]
    assert split_relax(layers, lo, hi, np.ones(2), rows, b).tolist() == [0]


def test_relax_falls_back_to_smear_without_relus_between_affine_layers(rng):
    net = random_net(rng, [3, 6, 6, 2], ("relu", "tanh"))
    lo = rng.normal(size=(5, 3))
    hi = lo + rng.random((5, 3))
    b = get_method("crown")(net.layers, lo, hi, keep=True)
    rows = np.zeros(5, dtype=int)
    assert np.array_equal(split_relax(net.layers, lo, hi, np.ones(3), rows, b),
                          split_smear(net.layers, lo, hi, np.ones(3), rows, b))


def test_relax_is_the_same_in_chunks(rng):
    net = random_net(rng, [4, 16, 16, 3])
    lo = rng.normal(size=(40, 4))
    hi = lo + rng.random((40, 4))
    b = get_method("crown")(net.layers, lo, hi, keep=True)
    rows = rng.integers(0, 3, size=40)
    whole = split_relax(net.layers, lo, hi, np.ones(4), rows, b)
    assert np.array_equal(split_relax(net.layers, lo, hi, np.ones(4), rows, b, chunk=4 * 16 * 3), whole)


@pytest.mark.parametrize("name", sorted(SPLITS))
def test_every_heuristic_cuts_a_side_with_room(rng, name):
    net = random_net(rng, [4, 10, 10, 3])
    layers = margin_layers(net, np.array([[1.0, -1.0, 0.0]]), np.zeros(1))
    lo = rng.normal(size=(30, 4))
    hi = lo + rng.random((30, 4))
    hi[:, 1] = lo[:, 1]  # a side of width zero is never the one cut
    b = get_method("crown")(layers, lo, hi, keep=True)
    dims = SPLITS[name](layers, lo, hi, np.ones(4), np.zeros(30, dtype=int), b)
    assert dims.shape == (30,) and (hi - lo)[np.arange(30), dims].min() > 0


def test_relax_on_a_network_with_a_units_mask_and_a_tanh_output(rng):
    net = random_net(rng, [3, 8, 2])
    mask = np.zeros(8, dtype=bool)
    mask[:4] = True
    layers = (net.layers[0], ReLU(units=mask), net.layers[2], Tanh(), Dense(np.eye(2)[:1], np.zeros(1)))
    lo, hi = -np.ones((6, 3)), np.ones((6, 3))
    b = get_method("crown")(layers, lo, hi, keep=True)
    assert split_relax(layers, lo, hi, np.ones(3), np.zeros(6, dtype=int), b).shape == (6,)
    masked = Network((net.layers[0], ReLU(units=mask), net.layers[2])).layers
    b = get_method("crown")(masked, lo, hi, keep=True)
    charge = _relax_charge(masked, b.pre, np.zeros(6, dtype=int), 3)
    assert np.all(np.isfinite(charge)) and np.all(charge >= 0)


@pytest.mark.parametrize("name", sorted(SPLITS))
def test_no_heuristic_picks_a_side_of_adjacent_floats_when_another_has_room(name):
    """x0 spans two adjacent floats (no float between them: halving it is impossible) and weighs
    1e20 times more in the row; x1 has room."""
    lo = np.array([[1.0, -1.0]])
    hi = np.array([[np.nextafter(1.0, 2.0), 1.0]])
    layers = (Dense(np.array([[1e20, 1.0], [0.0, 1.0]]), np.array([-1e20, 0.0])), ReLU(),
              Dense(np.array([[1.0, 1.0]]), np.array([0.0])))
    b = get_method("crown")(layers, lo, hi, keep=True)
    assert SPLITS[name](layers, lo, hi, np.ones(2), np.zeros(1, dtype=int), b).tolist() == [1]


def test_relax_in_chunks_on_a_network_that_starts_with_a_relu(rng):
    layers = (ReLU(), Dense(rng.normal(size=(4, 40)), np.zeros(4)), ReLU(), Dense(rng.normal(size=(1, 4)), np.zeros(1)))
    lo = rng.normal(size=(20, 40))
    hi = lo + rng.random((20, 40))
    b = get_method("interval")(layers, lo, hi, keep=True)
    rows = np.zeros(20, dtype=int)
    whole = split_relax(layers, lo, hi, np.ones(40), rows, b)
    assert np.array_equal(split_relax(layers, lo, hi, np.ones(40), rows, b, chunk=40 * 40 * 3), whole)
