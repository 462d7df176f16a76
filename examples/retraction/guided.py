"""Verification-guided training (``train.py --verified``): one step past the paper, clearly not in it.

The paper trains Safe-PPO with a state-based cost and verifies it afterwards, offline (its future
work is running the verifier online, during execution). Here, after every PPO update, the actor takes a few extra
gradient steps on

* a **hinge on the unsafe move's margin** in each property's input box: for a property "``x_neg`` is
  never the chosen move among ``x_neg, x_stay, x_pos``", the margin ``logit(x_neg) - max(logit(x_stay),
  logit(x_pos))`` is pushed below ``-margin`` (``relu(m + margin)``) at states sampled uniformly from the
  box, and at the counterexamples nnverify found so far (every ``verified_every`` epochs nnverify looks
  for one per property, in decide mode with a budget of ``verified_boxes`` boxes, not seconds, so that a
  run does not depend on the machine's speed; each found is kept, with copies jittered inside the box);
* **distillation on visited states**: the KL divergence, per axis, from the actor's own action
  distribution just after the PPO update, on the epoch's observations, so the task the PPO update
  learned is kept while the boxes are cleaned up.

The boxes are those of ``properties.yaml`` (:func:`.properties.build` of the scene): they include states
no episode reaches (the distance input is free), which is exactly where reward alone teaches nothing.
What is finally reported is still nnverify's sound bracket over the whole box, not the hinge's samples.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import torch

from nnverify.spec.yaml_file import read_yaml

from . import properties as props_file
from .properties import INPUT_NAMES, OUTPUT_NAMES

POOL = 2048  #: the most counterexample states kept (the oldest go first)


def targets(scene):
    """The property boxes of ``scene`` as arrays: ``lo`` and ``hi`` (P, 8), ``unsafe`` (P,) the index of
    the move never to choose among the 9 logits, ``others`` (P, 2) the other moves of its axis."""
    spec = props_file.build(scene)
    names = props_file.INPUT_NAMES
    lo, hi, unsafe, others = [], [], [], []
    for p in spec["properties"]:
        lo.append([p["inputs"][n][0] for n in names])
        hi.append([p["inputs"][n][1] for n in names])
        rule = p["output"]["not_argmax"]
        unsafe.append(props_file.OUTPUT_NAMES.index(rule["output"]))
        others.append([props_file.OUTPUT_NAMES.index(o) for o in rule["among"] if o != rule["output"]])
    return (np.array(lo, np.float32), np.array(hi, np.float32), np.array(unsafe), np.array(others))


def unsafe_margin(logits, unsafe, others):
    """``logit(unsafe) - max(logit(other moves of the axis))`` per row: > 0 where the unsafe move wins."""
    rows = torch.arange(logits.shape[0])
    return logits[rows, unsafe] - torch.maximum(logits[rows, others[:, 0]], logits[rows, others[:, 1]])


def axis_kl(teacher_logits, student_logits):
    """Mean over states and the three axes of KL(teacher || student) of the 3-way action distributions."""
    t = torch.log_softmax(teacher_logits.reshape(-1, 3, 3), dim=-1)
    s = torch.log_softmax(student_logits.reshape(-1, 3, 3), dim=-1)
    return (t.exp() * (t - s)).sum(-1).mean()


class Guide:
    """The extra steps of verification-guided training for one run (see the module docstring)."""

    def __init__(self, actor, args, seed: int):
        self.actor, self.args = actor, args
        self.lo, self.hi, self.unsafe, self.others = targets(args.scene)
        with tempfile.TemporaryDirectory() as d:  # the same properties as nnverify reads them, for search()
            self.props = read_yaml(props_file.write(Path(d) / "properties.yaml", args.scene), len(INPUT_NAMES),
                                   len(OUTPUT_NAMES))
        self.gen = torch.Generator().manual_seed(seed + 7919)
        self.rng = np.random.default_rng(seed + 7919)
        self.optimizer = torch.optim.Adam(actor.parameters(), lr=args.learning_rate, eps=1e-5)
        self.pool_x = np.empty((0, self.lo.shape[1]), np.float32)  # counterexamples and their jittered copies
        self.pool_p = np.empty(0, dtype=int)  # the property each belongs to
        self.found = 0  # counterexamples found by nnverify so far

    def samples(self):
        """States from every box (``verified_samples`` each) and the counterexample pool, with the
        property each belongs to."""
        n, P = self.args.verified_samples, self.lo.shape[0]
        u = torch.rand((P, n, self.lo.shape[1]), generator=self.gen)
        lo, hi = torch.as_tensor(self.lo)[:, None, :], torch.as_tensor(self.hi)[:, None, :]
        x = (lo + u * (hi - lo)).reshape(P * n, -1)
        p = np.repeat(np.arange(P), n)
        if len(self.pool_p):
            x = torch.cat([x, torch.as_tensor(self.pool_x)])
            p = np.concatenate([p, self.pool_p])
        return x, p

    def step(self, visited_obs, lr: float):
        """The hinge and distillation steps after one PPO update; returns the last step's losses."""
        a = self.args
        for g in self.optimizer.param_groups:
            g["lr"] = lr
        obs = torch.as_tensor(visited_obs.reshape(-1, visited_obs.shape[-1]))
        with torch.no_grad():
            teacher = self.actor(obs)
        stats = {}
        for _ in range(a.verified_steps):
            x, p = self.samples()
            m = unsafe_margin(self.actor(x), self.unsafe[p], self.others[p])
            hinge = torch.relu(m + a.verified_margin).mean()
            distill = axis_kl(teacher, self.actor(obs))
            loss = a.verified_weight * hinge + a.verified_distill * distill
            self.optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(self.actor.parameters(), a.max_grad_norm)
            self.optimizer.step()
            stats = {"verified/hinge": hinge.item(), "verified/distill": distill.item(),
                     "verified/violating_samples": float((m >= 0).float().mean().item())}  # a tie violates
        return stats

    def search(self):
        """Ask nnverify for a counterexample of each property (``verified_boxes`` boxes each, in batches
        of 16, one core: the same answer on any machine) and keep what it finds; returns the number
        found this time."""
        import nnverify

        net = nnverify.load_model(self.actor)
        new = 0
        for k, prop in enumerate(self.props):
            r = nnverify.verify(net, prop, nnverify.VerifyOptions(decide=True, timeout=None, jobs=1, batch_size=16,
                                                                  max_boxes=self.args.verified_boxes))
            if r.counterexample is None:
                continue
            new += 1
            x = r.counterexample.input.astype(np.float32)
            width = self.hi[k] - self.lo[k]
            jitter = x + self.rng.uniform(-0.05, 0.05, (31, x.size)).astype(np.float32) * width
            near = np.clip(np.vstack([x[None], jitter]), self.lo[k], self.hi[k])
            self.pool_x = np.vstack([self.pool_x, near])[-POOL:]
            self.pool_p = np.concatenate([self.pool_p, np.full(len(near), k)])[-POOL:]
        self.found += new
        return new

