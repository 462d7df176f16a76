"""Verification-guided training (examples/retraction/guided.py): the boxes it samples are the property
file's, the hinge step lowers the unsafe move's margin there, and nnverify's counterexamples join it."""

from dataclasses import replace

import numpy as np
import pytest

import nnverify
from examples.retraction import properties as props_file
from examples.retraction.env import LIMITS

torch = pytest.importorskip("torch")
from examples.retraction.guided import Guide, targets, unsafe_margin  # noqa: E402
from examples.retraction.ppo import Agent, Args, train  # noqa: E402


def test_targets_are_the_property_files_boxes(tmp_path):
    args = Args()
    lo, hi, unsafe, others = targets(args.scene)
    net = nnverify.Network((nnverify.model.network.Dense(np.zeros((9, 8)), np.zeros(9)),))
    props = nnverify.load_properties(props_file.write(tmp_path / "p.yaml", args.scene), net)
    assert len(props) == len(LIMITS) == lo.shape[0]
    for k, p in enumerate(props):
        box = p.domain[0]
        assert np.allclose(lo[k], box.lower, atol=1e-6) and np.allclose(hi[k], box.upper, atol=1e-6)
        # the unsafe set of not_argmax: logit(unsafe) >= each other move of the axis
        (poly,) = p.unsafe
        assert sorted(np.nonzero(poly.A[0])[0].tolist() + np.nonzero(poly.A[1])[0].tolist()) == \
            sorted([unsafe[k]] * 2 + others[k].tolist())
        y = np.zeros(9)
        y[unsafe[k]] = 1.0
        assert p.violates(y[None])[0]  # the unsafe move alone on top is a violation
        assert unsafe_margin(torch.as_tensor(y[None]), unsafe[k:k + 1], others[k:k + 1]).item() == 1.0


def test_the_guided_step_lowers_the_unsafe_margin_in_the_boxes():
    torch.manual_seed(0)
    args = replace(Args(), verified_samples=64, verified_steps=1)
    agent = Agent((16, 16))
    with torch.no_grad():  # an actor whose unsafe move ties for the top in every box: a violation
        agent.actor[-1].weight.zero_()
        agent.actor[-1].bias.copy_(torch.tensor([1.0, 0, 1.0] * 3))
    guide = Guide(agent.actor, args, seed=0)
    x, p = guide.samples()

    def hinge():
        m = unsafe_margin(agent.actor(x), guide.unsafe[p], guide.others[p])
        return torch.relu(m + args.verified_margin).mean().item(), (m >= 0).float().mean().item()

    (before, bad_before) = hinge()
    visited = np.random.default_rng(0).uniform(-1, 1, (4, 8, 8)).astype(np.float32)
    for _ in range(30):
        stats = guide.step(visited, 1e-2)
    (after, bad_after) = hinge()
    assert before == pytest.approx(args.verified_margin) and bad_before == 1.0
    assert after < 0.5 * before and bad_after < 0.5
    assert 0 <= stats["verified/violating_samples"] < 1


def test_counterexamples_found_by_nnverify_join_the_samples():
    args = replace(Args(), verified_boxes=500)
    agent = Agent((16, 16))
    with torch.no_grad():
        agent.actor[-1].weight.zero_()
        agent.actor[-1].bias.copy_(torch.tensor([1.0, 0, 1.0] * 3))  # every property violated everywhere
    guide = Guide(agent.actor, args, seed=0)
    assert guide.search() == len(LIMITS) and guide.found == len(LIMITS)
    assert guide.pool_x.shape == (32 * len(LIMITS), 8)
    k = guide.pool_p
    assert np.all(guide.pool_x >= guide.lo[k]) and np.all(guide.pool_x <= guide.hi[k])  # inside its own box
    n = args.verified_samples * len(LIMITS)
    assert guide.samples()[0].shape[0] == n + 32 * len(LIMITS)


def test_a_short_verified_run_logs_its_losses():
    args = replace(Args(), epochs=2, num_envs=4, steps_per_env=20, update_epochs=1, verified=True,
                   verified_every=1, verified_boxes=50, verified_samples=16)
    _, _, curve = train(args)
    assert {"verified/hinge", "verified/distill", "verified/counterexamples"} <= set(curve[-1])
    assert all(np.isfinite(row["verified/hinge"]) for row in curve)
