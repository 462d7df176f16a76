"""A Gymnasium single-environment view of :class:`env.RetractionEnv`, for users with their own trainer.

    from examples.retraction.env import LIMITS
    from examples.retraction.gym_env import RetractionGym
    env = RetractionGym(penalised=LIMITS)
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

The action is a ``MultiDiscrete([3, 3, 3])``: per axis 0 = move -0.5 mm, 1 = stay, 2 = move +0.5 mm.
"""

from __future__ import annotations

from typing import ClassVar

import gymnasium as gym
import numpy as np

from .env import LIMITS, RetractionEnv, SceneConfig


class RetractionGym(gym.Env):
    metadata: ClassVar[dict] = {"render_modes": []}

    def __init__(self, cfg: SceneConfig | None = None, penalised=LIMITS):
        self._env = RetractionEnv(1, cfg, penalised=penalised, seed=None)
        self.observation_space = gym.spaces.Box(-1.0, 1.0, shape=(8,), dtype=np.float32)
        self.action_space = gym.spaces.MultiDiscrete([3, 3, 3])

    @property
    def cfg(self) -> SceneConfig:
        return self._env.cfg

    def reset(self, *, seed: int | None = None, options=None):
        super().reset(seed=seed)
        self._env.rng = self.np_random  # Gymnasium's seeded generator drives the scene
        obs = self._env.reset()[0]
        return obs, {}

    def step(self, action):
        obs, reward, terminated, truncated, info = self._env.step(np.asarray(action).reshape(1, 3))
        done = bool(terminated[0] or truncated[0])
        out = info["final_obs"][0] if done else obs[0]  # the inner batch resets itself; show the end
        return out, float(reward[0]), bool(terminated[0]), bool(truncated[0]), {
            "collisions": info["collisions"][0], "penalty": float(info["penalty"][0]),
            "success": bool(info["success"][0]), "exposure": float(info["exposure"][0])}
