"""PPO for the retraction scene: clipped surrogate, GAE, one categorical distribution per axis.

Reads like CleanRL's ``ppo.py`` but imports like a library: ``Agent``, ``rollout``, ``compute_gae`` and
``ppo_update`` are functions of their own (unit-tested), and ``train(args)`` runs the loop.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from .env import LIMITS, RetractionEnv, SceneConfig, thresholded


@dataclass(frozen=True)
class Args:
    """The trainer's settings; ``python -m examples.retraction.train --help`` lists them as options."""

    seed: int = 0
    """seed of the environment, the network initialisation and the sampling"""
    penalised: tuple[str, ...] = LIMITS
    """the limits whose crossing costs c = 1 in the reward (the paper's Θ names, T1L ...); on the command
    line: all, none, or names such as T1L,T1R,T2L"""
    epochs: int = 800
    """number of epochs (rollout + update); the paper's epoch is 2000 environment steps"""
    num_envs: int = 16
    """environments stepped together as one batch"""
    steps_per_env: int = 125
    """steps of each environment per epoch (``num_envs * steps_per_env`` = steps per epoch)"""
    hidden: tuple[int, ...] = (64, 64)
    """hidden layer widths of the actor (ReLU) and of the separate critic"""
    head: str = "logits"
    """the actor's output: "logits" (9, a categorical move per axis, 3 logits each) or "tanh" (3 tanh
    outputs, the mean of a Gaussian per axis; a sampled action below -0.3 moves -, above 0.3 moves +,
    else stays: the shape of the authors' released actor, 8 -> 128 -> 128 -> 3 with ``--hidden 128 128``)"""
    learning_rate: float = 3e-4
    """Adam step size, annealed linearly to 0 (the guided steps of ``verified`` keep it constant)"""
    gamma: float = 0.99
    """discount factor"""
    gae_lambda: float = 0.95
    """lambda of generalised advantage estimation"""
    clip_coef: float = 0.2
    """the PPO epsilon: the probability ratio is clipped to [1 - eps, 1 + eps]"""
    update_epochs: int = 10
    """passes over each epoch's data"""
    num_minibatches: int = 4
    """minibatches per pass"""
    ent_coef: float = 0.01
    """weight of the entropy bonus"""
    vf_coef: float = 0.5
    """weight of the value loss"""
    max_grad_norm: float = 0.5
    """gradient clipping"""
    reward_scale: float = 0.1
    """rewards are multiplied by this for learning (the curve reports unscaled returns)"""
    checkpoint_at: float = 0.5
    """fraction of the epochs after which a checkpoint of the actor is kept (Primitive Safe-PPO)"""
    scene: SceneConfig = field(default_factory=SceneConfig)
    """the scene geometry"""
    retract_starts: float = 0.5
    """share of the training episodes that start in the retract phase, the fat grasped and the end
    effector anywhere in the retract workspace (exploring starts: the paper randomises p0; this also
    randomises the start of its second phase), so training meets every limit of both phases"""
    verified: bool = False
    """verification-guided training (not in the paper; see guided.py): after each PPO update, a hinge on
    the unsafe move's margin at states of the property boxes and at nnverify's counterexamples, with
    distillation on the visited states"""
    verified_samples: int = 256
    """states sampled from each property box per guided step"""
    verified_margin: float = 0.25
    """the hinge pushes the unsafe move's logit this far below the best other move of its axis"""
    verified_weight: float = 1.0
    """weight of the hinge"""
    verified_distill: float = 4.0
    """weight of the distillation (KL from the actor's distribution after the PPO update)"""
    verified_steps: int = 4
    """guided gradient steps after each PPO update"""
    verified_every: int = 100
    """epochs between nnverify's searches for counterexamples (0: never)"""
    verified_boxes: int = 2000
    """boxes per property of each such search (a budget in boxes, not seconds: the run is reproducible)"""

    @property
    def steps_per_epoch(self) -> int:
        return self.num_envs * self.steps_per_env


def _mlp(sizes, out_std):
    layers = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        lin = nn.Linear(a, b)
        last = i == len(sizes) - 2
        nn.init.orthogonal_(lin.weight, out_std if last else np.sqrt(2))
        nn.init.zeros_(lin.bias)
        layers += [lin] if last else [lin, nn.ReLU()]
    return nn.Sequential(*layers)


class Agent(nn.Module):
    """An actor ``8 -> hidden -> 9`` (ReLU; the 9 logits are 3 per axis) and a separate critic; with
    ``head="tanh"`` the actor ends in 3 tanh outputs, the means of a Gaussian per axis (a learned,
    state-independent log standard deviation), thresholded into moves by :meth:`moves`."""

    def __init__(self, hidden=(64, 64), n_obs: int = 8, head: str = "logits"):
        super().__init__()
        if head not in ("logits", "tanh"):
            raise ValueError(f"head must be 'logits' or 'tanh', got {head!r}")
        self.head = head
        if head == "tanh":
            self.actor = nn.Sequential(*_mlp((n_obs, *hidden, 3), 0.01), nn.Tanh())
            self.log_std = nn.Parameter(torch.full((3,), -0.5))
        else:
            self.actor = _mlp((n_obs, *hidden, 9), 0.01)
        self.critic = _mlp((n_obs, *hidden, 1), 1.0)

    def value(self, obs):
        return self.critic(obs).squeeze(-1)

    def dist(self, obs):
        if self.head == "tanh":
            return torch.distributions.Normal(self.actor(obs), self.log_std.exp(), validate_args=False)
        logits = self.actor(obs).reshape(*obs.shape[:-1], 3, 3)
        return torch.distributions.Categorical(logits=logits, validate_args=False)

    def moves(self, action) -> np.ndarray:
        """The environment's moves (n, 3) in {0: -, 1: stay, 2: +} for sampled actions."""
        a = action.numpy() if isinstance(action, torch.Tensor) else np.asarray(action)
        return thresholded(a) if self.head == "tanh" else a

    def act(self, obs, action=None):
        """Sample (or score) actions: returns action (n, 3), log-prob and entropy summed over axes, value."""
        d = self.dist(obs)
        if action is None:
            action = d.sample()
        return action, d.log_prob(action).sum(-1), d.entropy().sum(-1), self.value(obs)


def rollout(env: RetractionEnv, agent: Agent, obs, steps: int, reward_scale: float = 1.0,
            gamma: float = 0.99, running=None):
    """Step ``env`` for ``steps`` steps from ``obs``.

    Returns the batch (arrays of shape (steps, n, ...)), the next observation, the episodes that ended
    (unscaled return, length, success, limit crossings, penalised or not) and ``running``, the per-environment sums of
    the episodes still going (pass it to the next call). A truncated episode's reward is bootstrapped
    with the critic's value of its final observation, so a time limit is not taken for a terminal state."""
    n = env.n
    buf = {k: [] for k in ("obs", "actions", "logprobs", "values", "rewards", "dones")}
    ret, length, crossings = running or (np.zeros(n), np.zeros(n, dtype=int), np.zeros(n, dtype=int))
    episodes = []
    for _ in range(steps):
        with torch.no_grad():
            a, logp, _, v = agent.act(torch.as_tensor(obs))
        nxt, r, term, trunc, info = env.step(agent.moves(a))
        ret, length = ret + r, length + 1
        crossings = crossings + info["crossed"]
        scaled = r * reward_scale
        if trunc.any():
            with torch.no_grad():
                v_final = agent.value(torch.as_tensor(info["final_obs"])).numpy()
            scaled = scaled + np.where(trunc, gamma * v_final, 0.0)
        done = term | trunc
        for i in np.flatnonzero(done):
            episodes.append({"return": ret[i], "length": int(length[i]), "success": bool(term[i]),
                             "crossings": int(crossings[i])})
        ret, length, crossings = np.where(done, 0, ret), np.where(done, 0, length), np.where(done, 0, crossings)
        for k, x in zip(buf, (obs, a.numpy(), logp.numpy(), v.numpy(), scaled, done)):
            buf[k].append(x)
        obs = nxt
    batch = {k: np.asarray(x, dtype=np.float32) for k, x in buf.items()}
    with torch.no_grad():
        batch["next_value"] = agent.value(torch.as_tensor(obs)).numpy()
    return batch, obs, episodes, (ret, length, crossings)


def compute_gae(rewards, values, dones, next_value, gamma: float, lam: float):
    """Generalised advantage estimation over a (T, n) batch.

    ``dones[t]`` says that the episode ended with step t (so ``values[t + 1]`` belongs to a new one);
    ``next_value`` is the value of the observation after the last step. Returns advantages and returns
    (advantages + values)."""
    T = len(rewards)
    adv = np.zeros_like(rewards)
    last = np.zeros_like(next_value)
    for t in reversed(range(T)):
        nv = next_value if t == T - 1 else values[t + 1]
        live = 1.0 - dones[t]
        delta = rewards[t] + gamma * nv * live - values[t]
        last = delta + gamma * lam * live * last
        adv[t] = last
    return adv, adv + values


def ppo_update(agent: Agent, optimizer, batch, args: Args, rng: np.random.Generator):
    """Several passes of clipped-surrogate updates over one epoch's flattened batch; returns losses."""
    flat = {k: torch.as_tensor(v.reshape(-1, *v.shape[2:])) for k, v in batch.items()
            if k in ("obs", "actions", "logprobs", "advantages", "returns")}
    if agent.head == "logits":
        flat["actions"] = flat["actions"].long()
    size = len(flat["obs"])
    mb = size // args.num_minibatches
    stats = {}
    for _ in range(args.update_epochs):
        order = rng.permutation(size)
        for start in range(0, size - mb + 1, mb):
            idx = torch.as_tensor(order[start:start + mb])
            _, logp, ent, v = agent.act(flat["obs"][idx], flat["actions"][idx])
            ratio = torch.exp(logp - flat["logprobs"][idx])
            adv = flat["advantages"][idx]
            adv = (adv - adv.mean()) / (adv.std() + 1e-8)
            pg = torch.max(-adv * ratio, -adv * ratio.clamp(1 - args.clip_coef, 1 + args.clip_coef)).mean()
            vloss = 0.5 * ((v - flat["returns"][idx]) ** 2).mean()
            loss = pg - args.ent_coef * ent.mean() + args.vf_coef * vloss
            optimizer.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(agent.parameters(), args.max_grad_norm)
            optimizer.step()
            stats = {"losses/policy": pg.item(), "losses/value": vloss.item(), "losses/entropy": ent.mean().item(),
                     "losses/clipfrac": ((ratio - 1).abs() > args.clip_coef).float().mean().item()}
    return stats


def train(args: Args, log=None):
    """Train one policy. Returns ``(agent, checkpoint, curve)``: the final agent, a copy of the actor's
    state at ``checkpoint_at`` of the epochs, and one dict of metrics per epoch."""
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    env = RetractionEnv(args.num_envs, args.scene, penalised=args.penalised, seed=args.seed,
                        retract_starts=args.retract_starts)
    agent = Agent(args.hidden, head=args.head)
    optimizer = torch.optim.Adam(agent.parameters(), lr=args.learning_rate, eps=1e-5)
    obs = env.reset(seed=args.seed)
    curve, checkpoint, t0, recent, running = [], None, time.time(), [], None
    guide = None
    if args.verified:
        if args.head != "logits":
            raise ValueError("verified (guided) training is written for the logits head (its hinge is on the logits)")
        from .guided import Guide

        guide = Guide(agent.actor, args, args.seed)
    for epoch in range(args.epochs):
        optimizer.param_groups[0]["lr"] = args.learning_rate * (1 - epoch / args.epochs)
        batch, obs, episodes, running = rollout(env, agent, obs, args.steps_per_env, args.reward_scale,
                                                args.gamma, running)
        batch["advantages"], batch["returns"] = compute_gae(batch["rewards"], batch["values"], batch["dones"],
                                                            batch["next_value"], args.gamma, args.gae_lambda)
        stats = ppo_update(agent, optimizer, batch, args, rng)
        if guide is not None:
            if args.verified_every and (epoch + 1) % args.verified_every == 0:
                guide.search()
            stats.update(guide.step(batch["obs"], args.learning_rate))  # not annealed: the boxes stay clean to the end
            stats["verified/counterexamples"] = guide.found
        recent = (recent + episodes)[-100:] if episodes else recent
        row = {"epoch": epoch + 1, "charts/steps": (epoch + 1) * args.steps_per_epoch,
               "charts/episodes": len(episodes),
               "charts/return": float(np.mean([e["return"] for e in episodes])) if episodes else np.nan,
               "charts/success": float(np.mean([e["success"] for e in recent])) if recent else np.nan,
               "charts/crossings": float(np.mean([e["crossings"] for e in recent])) if recent else np.nan,
               "charts/seconds": time.time() - t0, **stats}
        curve.append(row)
        if log:
            log(row)
        if epoch + 1 == max(1, round(args.epochs * args.checkpoint_at)):
            checkpoint = {k: v.clone() for k, v in agent.actor.state_dict().items()}
    return agent, checkpoint, curve
