"""The network a Stable-Baselines3 policy decides with, as a plain torch module (no SB3 import).

An SB3 policy's ``forward`` samples or takes the argmax of a distribution; what is verified is the
function underneath, the same one its deterministic ``predict`` takes its action from:

* ``ActorCriticPolicy`` (PPO, A2C): the action logits ``action_net(mlp_extractor.forward_actor(
  extract_features(obs)))`` for Discrete / MultiDiscrete spaces (the chosen action is the argmax of
  each head's block) and MultiBinary ones (action ``i`` is 1 where logit ``i`` > 0), the mean action
  for a Box space;
* a Q-network policy (DQN): the Q-values, ``q_net(obs)`` (the chosen action is their argmax);
* an actor policy (SAC, TD3): the deterministic action in the normalised range [-1, 1]: SAC's squashed
  mean ``tanh(mu(latent_pi(features)))`` (what ``actor(obs, deterministic=True)`` returns, without the
  distribution around it), TD3's ``actor(obs)``.

Policies are recognised by their parts (``action_net`` and ``mlp_extractor``, ``q_net``, ``actor``),
so this module never imports SB3. SB3's own preprocessing of a Box observation is ``obs.float()``;
image normalisation and dict observations are not read here.
"""

from __future__ import annotations

from nnverify.errors import ModelError


def is_sb3(model) -> bool:
    """An SB3 algorithm (``PPO(...)``) or one of its policies."""
    policy = getattr(model, "policy", model)
    return type(policy).__module__.startswith("stable_baselines3") or any(
        c.__module__.startswith("stable_baselines3") for c in type(policy).__mro__)


def decision_network(model):
    """``(module, example_input, what)``: the torch module of the decision function of an SB3
    algorithm or policy, an example observation (a batch of one) and a description."""
    import torch

    policy = getattr(model, "policy", model)
    space = getattr(policy, "observation_space", None)
    shape = getattr(space, "shape", None)
    if not shape:
        raise ModelError(f"{type(policy).__name__}: only Box observation spaces are read (got {space})")
    example = torch.zeros((1, *shape), dtype=torch.float32)
    if hasattr(policy, "action_net") and hasattr(policy, "mlp_extractor"):
        return _head("ActorLogits", _actor_logits, policy), example, "action logits (mean action for a Box space)"
    if hasattr(policy, "q_net") and hasattr(policy.q_net, "forward"):
        return _head("QValues", _q_values, policy.q_net), example, "Q-values"
    if hasattr(policy, "actor") and policy.actor is not None:
        return _head("Deterministic", _deterministic, policy.actor), example, "deterministic action in [-1, 1]"
    raise ModelError(f"{type(policy).__name__}: not an SB3 policy nnverify knows (actor-critic, Q-network, actor)")


def _head(name, apply, part):
    """A torch module (named ``name``) computing ``apply(part, obs.float())``: built here, so that
    torch is imported only when an SB3 policy is read."""
    import torch

    class Head(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.inner = part

        def forward(self, obs):
            return apply(self.inner, obs.float())

    Head.__name__ = Head.__qualname__ = name
    return Head()


def _actor_logits(policy, obs):
    features = policy.extract_features(obs, getattr(policy, "pi_features_extractor", policy.features_extractor))
    return policy.action_net(policy.mlp_extractor.forward_actor(features))


def _q_values(q_net, obs):
    return q_net(obs)


def _deterministic(actor, obs):
    if hasattr(actor, "latent_pi") and hasattr(actor, "mu"):  # SAC: the squashed mean, tanh(mu(latent))
        import torch

        features = actor.extract_features(obs, actor.features_extractor)
        return torch.tanh(actor.mu(actor.latent_pi(features)))
    return actor(obs)  # TD3: deterministic, its mu ends in a tanh
