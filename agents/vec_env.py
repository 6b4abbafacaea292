"""Every master of several ``coop_auv_v0`` envs as one SB3 ``VecEnv``: parameter sharing.

Slot ``e * M + j`` of :class:`MasterVecEnv` is master ``j`` of env ``e``; one policy acts for all
of them (each sees only its own observation). With ``M = 1`` it is a plain in-process vector of
master envs. Finished envs reset automatically, as SB3 expects (``terminal_observation`` in the
slot's info).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv

from agents.master_env import normalize_observation, normalized_space
from coop_auv_env.config import EnvConfig
from coop_auv_env.env import CoopAUVEnv


class MasterVecEnv(VecEnv):
    """``n_envs`` parallel envs of ``config``, one vector slot per master.

    The episodes are seeded from :meth:`seed` (``PPO(..., seed=s)`` calls it): SB3 gives slot
    ``i`` the seed ``s + i``, so env ``e`` starts with its first master's seed ``s + e M``; later
    episodes draw from that env's generator.
    """

    def __init__(self, config: EnvConfig, n_envs: int = 1) -> None:
        if n_envs < 1:
            raise ValueError(f"n_envs: must be >= 1, got {n_envs}")
        self.config = config
        self.envs = [CoopAUVEnv(config=config) for _ in range(n_envs)]
        self.m = config.n_masters
        first = self.envs[0]
        super().__init__(n_envs * self.m, normalized_space(config), first.action_space("master_0"))
        self._actions: np.ndarray | None = None

    def _env_seed(self, e: int) -> int | None:
        seed = self._seeds[e * self.m]
        return None if seed is None else int(seed)

    def _masters(self, observations: dict) -> list[np.ndarray]:
        return [normalize_observation(observations[a], self.config) for a in self.envs[0].masters]

    def reset(self) -> np.ndarray:
        obs = []
        for e, env in enumerate(self.envs):
            observations, infos = env.reset(seed=self._env_seed(e))
            obs += self._masters(observations)
            for j, agent in enumerate(env.masters):
                self.reset_infos[e * self.m + j] = infos[agent]
        self._reset_seeds()
        self._reset_options()
        return np.stack(obs)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions).reshape(len(self.envs), self.m, -1)

    def step_wait(self):
        obs, rewards, dones, infos = [], [], [], []
        for env, actions in zip(self.envs, self._actions):
            observations, r, _, truncations, step_infos = env.step(dict(zip(env.masters, actions)))
            done = truncations[env.masters[0]]
            masters = self._masters(observations)
            slot_infos = [step_infos[a] | {"TimeLimit.truncated": done} for a in env.masters]
            if done:
                for info, terminal in zip(slot_infos, masters):
                    info["terminal_observation"] = terminal
                masters = self._masters(env.reset()[0])
            obs += masters
            rewards += [r[a] for a in env.masters]
            dones += [done] * self.m
            infos += slot_infos
        return np.stack(obs), np.array(rewards, np.float32), np.array(dones), infos

    def close(self) -> None:
        for env in self.envs:
            env.close()

    def _targets(self, indices) -> list[CoopAUVEnv]:
        return [self.envs[i // self.m] for i in self._get_indices(indices)]

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(env, attr_name) for env in self._targets(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        for env in self._targets(indices):
            setattr(env, attr_name, value)

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> list[Any]:
        return [getattr(env, method_name)(*args, **kwargs) for env in self._targets(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]
