"""Observation normalisation in front of a network (nnverify.model.normalize): the same function as
VecNormalize computes, bounds that contain the exact normalised network, and the clip's ReLUs."""


import numpy as np
import pytest
from helpers import random_net

from nnverify import compute_bounds, load_model
from nnverify.errors import ModelError
from nnverify.model.normalize import with_normalization


def _reference(x, mean, var, clip, eps=1e-8):
    v = (x - mean) / np.sqrt(var + eps)
    return v if clip is None else np.clip(v, -clip, clip)


@pytest.mark.parametrize("clip", [None, 2.0, 0.5])
def test_the_normalised_network_computes_what_vecnormalize_feeds_the_policy(rng, clip):
    net = random_net(rng, [4, 8, 3])
    mean, var = rng.normal(size=4) * 3, rng.random(4) * 5 + 0.01
    both = with_normalization(net, (mean, var, clip))
    x = rng.normal(size=(50, 4)) * 6
    assert np.allclose(both(x), net(_reference(x, mean, var, clip)), atol=1e-9)
    lo, hi = compute_bounds(both, x.min(axis=0), x.max(axis=0), method="crown")
    y = both(x)
    assert np.all(lo <= y.min(axis=0)) and np.all(y.max(axis=0) <= hi)


def test_bounds_contain_the_exact_normalisation_of_a_point():
    # one input, identity network: y = (x - mean) / sqrt(var + eps) for the real sqrt; the point box's
    # bounds must contain it (checked against a 60-digit evaluation)
    mp = pytest.importorskip("mpmath")
    mp.mp.dps = 60
    from nnverify.model.network import Dense, Network

    net = Network((Dense(np.eye(1), np.zeros(1)),))
    for mean, var, x in [(0.1, 3.0, 0.7), (1e8, 1e-6, 1e8 + 1), (-3.3, 7e5, 12.0)]:
        both = with_normalization(net, (np.array([mean]), np.array([var])))
        lo, hi = compute_bounds(both, np.array([x]), np.array([x]), method="interval")
        exact = (mp.mpf(x) - mp.mpf(mean)) / mp.sqrt(mp.mpf(var) + mp.mpf(1e-8))  # floats enter exactly
        assert mp.mpf(float(lo[0])) <= exact <= mp.mpf(float(hi[0]))


def test_a_vecnormalize_like_object_and_bad_statistics(rng):
    class Rms:
        mean, var = np.zeros(4), np.ones(4) * 4

    class VecNormalize:
        obs_rms, clip_obs, epsilon, norm_obs = Rms(), 10.0, 1e-8, True

    net = random_net(rng, [4, 8, 3])
    x = rng.normal(size=(10, 4))
    assert np.allclose(load_model(net, normalize=VecNormalize())(x), net(x / np.sqrt(4 + 1e-8)), atol=1e-12)
    with pytest.raises(ModelError, match="3 and 3 values for a network of 4 inputs"):
        with_normalization(net, (np.zeros(3), np.ones(3)))
    with pytest.raises(ModelError, match="var \\+ eps"):
        with_normalization(net, (np.zeros(4), -np.ones(4)))
