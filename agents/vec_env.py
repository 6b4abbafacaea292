"""The masters of ``n_envs`` envs stepped in one batched call: an SB3 ``VecEnv`` and a Gymnasium
vector env.

Both run ``n_envs`` episodes of ``coop_auv_v0`` on one :class:`coop_auv_env.core.EnvCore`:
physics, sensors, channel and the DR/EKF/MHE of all ``n_envs * S`` slaves advance together, with
no Python loop over envs or slaves (except drawing each env's random numbers from its own
generator). Slaves fly their missions (zero action). Env ``e`` seeded ``s + e`` runs exactly the
episode of ``coop_auv_v0.parallel_env()`` (or ``MasterEnv``) reset with seed ``s + e``. Episodes
only end by truncation after ``max_cycles`` steps, so all envs end, and restart, together.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector import VectorEnv as GymVectorEnv
from gymnasium.vector.utils import batch_space
from stable_baselines3.common.vec_env import VecEnv

from agents.master_env import normalize_observation, normalized_space
from coop_auv_env.config import EnvConfig, make_config
from coop_auv_env.core import EnvCore, Transition, checked_actions

MASTER_ACTION = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)  #: a master's action, as in coop_auv_v0


class MasterBatch:
    """The masters of ``n_envs`` envs on one core: seeding, scaled observations, one step.

    ``learners`` masters per env act (the first ones); any others loiter (zero action).
    """

    def __init__(self, config: EnvConfig, n_envs: int, learners: int) -> None:
        if n_envs < 1:
            raise ValueError(f"n_envs: must be >= 1, got {n_envs}")
        self.config, self.n_envs, self.learners = config, n_envs, learners
        self.core = EnvCore(config, n_envs)
        self.rngs = [np.random.default_rng() for _ in range(n_envs)]
        self.master_actions = np.zeros((n_envs, config.n_masters, 2))
        self.slave_actions = np.zeros((n_envs, config.n_slaves, 2))

    def observe(self, master_obs: np.ndarray) -> np.ndarray:
        """``(E, M, dim)`` raw master observations -> ``(E * learners, dim)`` scaled."""
        return normalize_observation(master_obs[:, : self.learners], self.config).reshape(-1, master_obs.shape[-1])

    def reset(self, seeds: list[int | None]) -> np.ndarray:
        """Restart every env; env ``e`` reseeded with ``seeds[e]`` unless ``None`` (it then draws
        its next episode from its own generator)."""
        for e, seed in enumerate(seeds):
            if seed is not None:
                self.rngs[e] = np.random.default_rng(int(seed))
        return self.observe(self.core.reset(self.rngs)[0])

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, Transition]:
        """``(E * learners, 2)`` actions -> scaled observations, ``(E * learners,)`` rewards, the step."""
        actions = checked_actions("actions", actions, (self.n_envs * self.learners, 2))
        self.master_actions[:, : self.learners] = actions.reshape(self.n_envs, self.learners, 2)
        step = self.core.step(self.master_actions, self.slave_actions)
        rewards = step.master_rewards[:, : self.learners].reshape(-1)
        return self.observe(step.master_obs), rewards, step

    def infos(self, step: Transition) -> dict[str, np.ndarray]:
        """Per env: ``mean_errors_<estimator>`` (the mean slave error, m), ``mean_nees_<estimator>``
        (the mean slave NEES), ``solver_fallbacks``, and per learning master ``contact_fraction``
        ``(E, learners)``."""
        team = self.core.team_summary(step)
        return {
            **{f"mean_errors_{k}": v for k, v in team.mean_errors.items()},
            **{f"mean_nees_{k}": v for k, v in team.mean_nees.items()},
            "contact_fraction": team.contact[:, : self.learners],
            "solver_fallbacks": team.fallbacks,
        }


class MasterVecEnv(VecEnv):
    """SB3 ``VecEnv`` of ``n_envs`` envs of ``config``, one slot per master: parameter sharing.

    Slot ``e * M + j`` is master ``j`` of env ``e``; one policy acts for all of them, each seeing
    only its own observation. ``seed(s)`` (``PPO(..., seed=s)`` calls it) gives slot ``i`` the seed
    ``s + i``, so env ``e`` starts with its first master's seed ``s + e M``. Auto-reset as SB3
    expects: the ending step's infos hold ``terminal_observation`` and ``TimeLimit.truncated``.
    Step infos per slot: ``mean_errors`` (the env's mean slave ``dr``/``ekf``/``mhe`` error, m),
    ``mean_nees`` (their mean slave NEES), ``contact_fraction`` and ``solver_fallbacks``.

    The sub-envs share one core and one configuration: ``get_attr`` and ``set_attr`` read and
    write this object's attributes (``config``, ``render_mode``, ...) for every index, and
    ``env_method(name, ...)`` calls ``name(e, ...)`` for each env ``e`` of the indices (e.g.
    ``env_method("state")``: each env's global state).
    """

    render_mode = None

    def __init__(self, config: EnvConfig, n_envs: int = 1) -> None:
        self.batch = MasterBatch(config, n_envs, config.n_masters)
        self.config, self.n_envs, self.m = config, n_envs, config.n_masters
        self.core = self.batch.core
        super().__init__(n_envs * self.m, normalized_space(config), MASTER_ACTION)
        self._actions: np.ndarray | None = None

    def reset(self) -> np.ndarray:
        obs = self.batch.reset([self._seeds[e * self.m] for e in range(self.n_envs)])
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self):
        obs, rewards, step = self.batch.step(self._actions)
        infos = self._infos(step)
        if step.truncated:
            for info, terminal in zip(infos, obs):
                info["terminal_observation"] = terminal
            obs = self.batch.reset([None] * self.n_envs)
        return obs, rewards.astype(np.float32), np.full(self.num_envs, step.truncated), infos

    def _infos(self, step: Transition) -> list[dict]:
        info = {k: v.tolist() for k, v in self.batch.infos(step).items()}  # Python numbers, converted at once
        errors = {k: info[f"mean_errors_{k}"] for k in step.errors}
        nees = {k: info[f"mean_nees_{k}"] for k in step.nees}
        return [
            {
                "mean_errors": {k: v[e] for k, v in errors.items()},
                "mean_nees": {k: v[e] for k, v in nees.items()},
                "contact_fraction": info["contact_fraction"][e][j],
                "solver_fallbacks": info["solver_fallbacks"][e],
                "TimeLimit.truncated": step.truncated,
            }
            for e in range(self.n_envs)
            for j in range(self.m)
        ]

    def state(self, e: int) -> np.ndarray:
        """Env ``e``'s global state (as ``coop_auv_v0``'s ``state()``)."""
        return self.core.state_vectors()[e]

    def close(self) -> None:
        pass

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(self, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> list[Any]:
        envs = [i // self.m for i in self._get_indices(indices)]
        return [getattr(self, method_name)(e, *args, **kwargs) for e in envs]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]


class MasterVectorEnv(GymVectorEnv):
    """Gymnasium vector env of ``num_envs`` :class:`agents.master_env.MasterEnv`s (``master_0``
    of each env acts; further masters loiter), stepped in one batched call.

    ``gymnasium.make_vec("coop_auv/Master-v0", num_envs, vectorization_mode="vector_entry_point",
    **config_overrides)`` builds it. Next-step autoreset, as Gymnasium's own vector envs: the step
    after the episodes end resets them (its actions are ignored, its rewards are 0).
    ``reset(seed=s)`` seeds env ``e`` with ``s + e`` (a list gives each env's seed). Infos are
    arrays over envs: ``mean_errors_dr``/``_ekf``/``_mhe`` (m), ``mean_nees_dr``/``_ekf``/``_mhe``,
    ``contact_fraction``, ``solver_fallbacks``.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(
        self, num_envs: int = 1, preset: str = "realistic", config: EnvConfig | None = None, **overrides
    ) -> None:
        self.config = config if config is not None else make_config(preset, **overrides)
        self.batch = MasterBatch(self.config, num_envs, learners=1)
        self.num_envs = num_envs
        self.single_observation_space = normalized_space(self.config)
        self.single_action_space = MASTER_ACTION
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._ended = False

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict | None = None):
        if seed is None or isinstance(seed, int):
            seeds = [None if seed is None else seed + e for e in range(self.num_envs)]
        elif len(seed) == self.num_envs:
            seeds = list(seed)
        else:
            raise ValueError(f"seed: expected an int or {self.num_envs} seeds, got {len(seed)}")
        self._ended = False
        return self.batch.reset(seeds), {}

    def step(self, actions: np.ndarray):
        if self._ended:  # next-step autoreset
            obs, _ = self.reset()
            zeros = np.zeros(self.num_envs, dtype=bool)
            return obs, np.zeros(self.num_envs), zeros, zeros, {}
        obs, rewards, step = self.batch.step(actions)
        self._ended = step.truncated
        info = self.batch.infos(step)
        info["contact_fraction"] = info["contact_fraction"][:, 0]
        terminated = np.zeros(self.num_envs, dtype=bool)
        return obs, rewards, terminated, np.full(self.num_envs, step.truncated), info
