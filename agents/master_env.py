"""The master's view of ``coop_auv_v0`` for single-agent RL (Stable-Baselines3, Gymnasium).

:class:`MasterEnv` is a Gymnasium env: it controls ``master_0``, the slaves fly their missions
(zero action) and any further masters loiter (zero action). Its observation is the master's own
observation scaled to about ``[-1, 1]`` by :func:`normalize_observation`; its reward is
``master_0``'s. For several learning masters use :class:`agents.vec_env.MasterVecEnv`, which
shares one policy between all masters (parameter sharing).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from coop_auv_env.config import EnvConfig, make_config
from coop_auv_env.env import CoopAUVEnv
from coop_auv_env.observations import MASTER

ENV_ID = "coop_auv/Master-v0"


def normalize_observation(observation: np.ndarray, config: EnvConfig) -> np.ndarray:
    """A raw master observation (metres, seconds) scaled for a neural network (:data:`MASTER`'s
    scales), clipped to ``[-5, 5]``."""
    return MASTER.normalize(observation, config)


def normalized_space(config: EnvConfig) -> gym.spaces.Box:
    """The space of :func:`normalize_observation`'s output."""
    return MASTER.normalized_space(config)


class MasterEnv(gym.Env):
    """Gymnasium env of ``master_0`` in ``coop_auv_v0`` (slaves on their missions).

    Arguments: ``preset`` and any key of :func:`coop_auv_env.config.make_config`, or a ready
    ``config``; ``render_mode`` as the parallel env's. Observation: ``Box(-5, 5)`` of the scaled
    master observation; action: the master's ``Box(-1, 1, (2,))``; reward: ``master_0``'s. The
    episode is truncated after ``max_cycles`` steps and never terminates. ``info`` is
    ``master_0``'s info plus ``slaves``: the slaves' infos.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 10}

    def __init__(
        self, preset: str = "realistic", render_mode: str | None = None, config: EnvConfig | None = None, **overrides
    ) -> None:
        self.config = config if config is not None else make_config(preset, **overrides)
        self.parallel_env = CoopAUVEnv(config=self.config, render_mode=render_mode)
        self.render_mode = render_mode
        self.observation_space = normalized_space(self.config)
        self.action_space = self.parallel_env.action_space("master_0")

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        # without a seed the parallel env draws the episode from its own generator, as it does
        # alone and in the vectorized envs, so a seeded env stays seeded
        observations, infos = self.parallel_env.reset(seed=seed, options=options)
        return normalize_observation(observations["master_0"], self.config), self._info(infos)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        observations, rewards, _, truncations, infos = self.parallel_env.step({"master_0": action})
        obs = normalize_observation(observations["master_0"], self.config)
        return obs, rewards["master_0"], False, truncations["master_0"], self._info(infos)

    def _info(self, infos: dict) -> dict:
        return infos["master_0"] | {"slaves": {a: infos[a] for a in self.parallel_env.slaves}}

    def render(self):
        return self.parallel_env.render()

    def close(self) -> None:
        self.parallel_env.close()
