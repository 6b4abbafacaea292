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

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector import VectorEnv as GymVectorEnv
from gymnasium.vector.utils import batch_space
from stable_baselines3.common.vec_env import VecEnv

from agents.master_env import normalize_observation, normalized_space
from agents.residual import BasePilots, check_residual, residual_action
from agents.slots import check_slots, pad, slot_space
from coop_auv_env.config import EnvConfig, make_config
from coop_auv_env.core import EnvCore, Transition, checked_actions

MASTER_ACTION = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)  #: a master's action, as in coop_auv_v0
#: the discount of the learning algorithms (``coop-auv train --gamma``) and of the reward shaping:
#: 0.995, under which the returns span the whole 200-step episode (docs: Results, the default)
GAMMA = 0.995


def information_potential(cov: np.ndarray) -> np.ndarray:
    """``(E,)``: the slaves' mean position information, ``-1/2 log det`` of their ``(E, S, n, n)``
    MHE covariances' position blocks (nats): the potential of :class:`MasterBatch`'s shaping."""
    return -0.5 * np.linalg.slogdet(cov[..., :2, :2])[1].mean(axis=-1)


def env_seeds(seed: int | list[int | None] | None, n: int) -> list[int | None]:
    """The seeds of ``n`` envs from a vector env's ``reset(seed=...)``: ``seed + i`` (an int), the
    list itself (``n`` seeds), or ``None`` each (every env draws its next episode)."""
    if seed is None or isinstance(seed, int):
        return [None if seed is None else seed + i for i in range(n)]
    if len(seed) != n:
        raise ValueError(f"seed: expected an int or {n} seeds, got {len(seed)}")
    return list(seed)


class MasterBatch:
    """The masters of ``n_envs`` envs on one core: seeding, scaled observations, one step.

    ``learners`` masters per env act (the first ones); any others loiter (zero action).
    ``shaping``: adds ``shaping * (gamma * phi(s') - phi(s))`` to every reward, ``phi`` the
    slaves' :func:`information_potential`, reward per nat of information the step added.
    Potential-based shaping (Ng, Harada and Russell, 1999) leaves the optimal policies of the
    ``gamma``-discounted return unchanged: a return differs from the unshaped one by
    ``shaping`` times the discounted potential at its end minus the one at its start.
    ``residual``: the actions are corrections to the scripted policy of that name, each learning
    master its own copy (:mod:`agents.residual`); ``None``: the actions are flown as they are.
    """

    def __init__(
        self,
        config: EnvConfig,
        n_envs: int,
        learners: int,
        shaping: float = 0.0,
        gamma: float = GAMMA,
        residual: str | None = None,
    ) -> None:
        if n_envs < 1:
            raise ValueError(f"n_envs: must be >= 1, got {n_envs}")
        if not (np.isfinite(shaping) and shaping >= 0.0):
            raise ValueError(f"shaping: must be a finite number >= 0, got {shaping}")
        if not 0.0 < gamma <= 1.0:
            raise ValueError(f"gamma: must be in (0, 1], got {gamma}")
        check_residual(residual, config)
        self.config, self.n_envs, self.learners = config, n_envs, learners
        self.shaping, self.gamma, self.residual = shaping, gamma, residual
        self.pilots: BasePilots | None = None  # the scripted copies of the episodes running (residual)
        self.potential = np.zeros(n_envs)
        self.core = EnvCore(config, n_envs)
        self.rngs = [np.random.default_rng() for _ in range(n_envs)]
        self.master_actions = np.zeros((n_envs, config.n_masters, 2))
        self.slave_actions = np.zeros((n_envs, config.n_slaves, 2))

    def observe(self, master_obs: np.ndarray) -> np.ndarray:
        """``(E, M, dim)`` raw master observations -> ``(E * learners, dim)`` scaled; with a
        ``residual``, the scripted actions for them too."""
        raw = master_obs[:, : self.learners].reshape(-1, master_obs.shape[-1])
        if self.pilots is not None:
            self.base_actions = self.pilots.act(raw)  # what the scripted masters would fly now
        return normalize_observation(raw, self.config)

    def reset(self, seeds: list[int | None]) -> np.ndarray:
        """Restart every env; env ``e`` reseeded with ``seeds[e]`` unless ``None`` (it then draws
        its next episode from its own generator)."""
        for e, seed in enumerate(seeds):
            if seed is not None:
                self.rngs[e] = np.random.default_rng(int(seed))
        master_obs = self.core.reset(self.rngs)[0]
        if self.residual is not None:  # new episodes: fresh clocks and tracks
            self.pilots = BasePilots(self.residual, self.config, self.n_envs * self.learners, self.learners)
        if self.shaping:
            self.potential = information_potential(self.core.estimate("cov", "mhe"))
        return self.observe(master_obs)

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, Transition]:
        """``(E * learners, 2)`` actions -> scaled observations, ``(E * learners,)`` rewards, the step."""
        actions = checked_actions("actions", actions, (self.n_envs * self.learners, 2))
        if self.pilots is not None:
            actions = residual_action(self.base_actions, actions)
        self.master_actions[:, : self.learners] = actions.reshape(self.n_envs, self.learners, 2)
        step = self.core.step(self.master_actions, self.slave_actions)
        rewards = step.master_rewards[:, : self.learners]
        if self.shaping:
            before, self.potential = self.potential, information_potential(self.core.estimate("cov", "mhe"))
            rewards = rewards + self.shaping * (self.gamma * self.potential - before)[:, None]
        return self.observe(step.master_obs), rewards.reshape(-1), step

    def infos(self, step: Transition) -> dict[str, np.ndarray]:
        """Per env: ``mean_errors_<estimator>`` (the mean slave error, m), ``rms_errors_<estimator>``
        (their root mean square, m), ``mean_nees_<estimator>`` (the mean slave NEES),
        ``solver_fallbacks``, and per learning master ``contact_fraction`` ``(E, learners)``."""
        team = self.core.team_summary(step)
        return {
            **{f"mean_errors_{k}": v for k, v in team.mean_errors.items()},
            **{f"rms_errors_{k}": v for k, v in team.rms_errors.items()},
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
    ``rms_errors`` (their root mean square over the slaves, m: :class:`coop_auv_env.core.TeamSummary`),
    ``mean_nees`` (their mean slave NEES), ``contact_fraction`` and ``solver_fallbacks``.

    The sub-envs share one core and one configuration: ``get_attr`` and ``set_attr`` read and
    write this object's attributes (``config``, ``render_mode``, ...) for every index, and
    ``env_method(name, ...)`` calls ``name(e, ...)`` for each env ``e`` of the indices (e.g.
    ``env_method("state")``: each env's global state).

    ``max_slaves``: observations (and terminal observations) padded to that many slave slots
    (:func:`agents.slots.pad`); ``None``: as scaled. ``shaping``, ``gamma``: the rewards'
    potential-based shaping; ``residual``: actions corrected from a scripted policy's
    (:class:`MasterBatch`).
    """

    render_mode = None

    def __init__(
        self,
        config: EnvConfig,
        n_envs: int = 1,
        max_slaves: int | None = None,
        shaping: float = 0.0,
        gamma: float = GAMMA,
        residual: str | None = None,
    ) -> None:
        if max_slaves is not None:
            check_slots(max_slaves, config.n_slaves)
        self.batch = MasterBatch(config, n_envs, config.n_masters, shaping, gamma, residual)
        self.config, self.n_envs, self.m, self.max_slaves = config, n_envs, config.n_masters, max_slaves
        self.core = self.batch.core
        space = normalized_space(config) if max_slaves is None else slot_space(max_slaves)
        super().__init__(n_envs * self.m, space, MASTER_ACTION)
        self._actions: np.ndarray | None = None

    def _padded(self, obs: np.ndarray) -> np.ndarray:
        return obs if self.max_slaves is None else pad(obs, self.max_slaves)

    def reset(self) -> np.ndarray:
        obs = self.batch.reset([self._seeds[e * self.m] for e in range(self.n_envs)])
        self._reset_seeds()
        self._reset_options()
        return self._padded(obs)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self):
        obs, rewards, step = self.batch.step(self._actions)
        obs, infos = self._padded(obs), self._infos(step)
        if step.truncated:
            for info, terminal in zip(infos, obs):
                info["terminal_observation"] = terminal
            obs = self._padded(self.batch.reset([None] * self.n_envs))
        return obs, rewards.astype(np.float32), np.full(self.num_envs, step.truncated), infos

    def _infos(self, step: Transition) -> list[dict]:
        info = {k: v.tolist() for k, v in self.batch.infos(step).items()}  # Python numbers, converted at once
        errors = {k: info[f"mean_errors_{k}"] for k in step.errors}
        rms = {k: info[f"rms_errors_{k}"] for k in step.errors}
        nees = {k: info[f"mean_nees_{k}"] for k in step.nees}
        return [
            {
                "mean_errors": {k: v[e] for k, v in errors.items()},
                "rms_errors": {k: v[e] for k, v in rms.items()},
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


def count_configs(
    preset: str,
    overrides: dict[str, Any],
    slave_counts: Sequence[int],
    master_counts: Sequence[int],
    patterns: Sequence[str] = (),
) -> list[EnvConfig]:
    """:func:`make_config` of ``preset`` and ``overrides`` for every (slaves, masters, mission
    pattern) of the counts and ``patterns`` (none: the config's own), slave counts outermost
    (``decision_interval`` follows ``n_masters`` unless overridden)."""
    missions = [{"pattern": p} for p in patterns] or [{}]
    return [
        make_config(preset, **overrides | {"n_slaves": s, "n_masters": m} | mission)
        for s in slave_counts
        for m in master_counts
        for mission in missions
    ]


class MixedMasterVecEnv(VecEnv):
    """:class:`MasterVecEnv` s of several configurations (e.g. differing in ``n_slaves`` and
    ``n_masters``) side by side as one SB3 ``VecEnv``, one policy for all their masters.

    ``parts``: ``(config, n_envs)`` pairs; their slots follow each other in that order.
    ``max_slaves``: every part's observations padded to that many slave slots (needed when the
    slave counts differ; ``None``: unpadded, all parts must observe as many entries). The configs
    must share ``max_cycles``: the parts' episodes then end and auto-reset together. ``shaping``
    and ``gamma`` go to every part. ``seed(s)``
    gives slot ``i`` the seed ``s + i`` as :class:`MasterVecEnv` does, so a part whose slots start
    at ``i`` runs the episodes of a lone ``MasterVecEnv`` seeded ``s + i``. Infos are the parts'.
    ``get_attr``, ``set_attr`` and ``env_method`` go to the parts holding the indices.
    """

    render_mode = None

    def __init__(
        self,
        parts: Sequence[tuple[EnvConfig, int]],
        max_slaves: int | None = None,
        shaping: float = 0.0,
        gamma: float = GAMMA,
        residual: str | None = None,
    ) -> None:
        if not parts:
            raise ValueError("parts: need at least one (config, n_envs) pair")
        cycles = sorted({config.max_cycles for config, _ in parts})
        if len(cycles) > 1:
            raise ValueError(f"parts: the configs must share max_cycles (episodes end together), got {cycles}")
        self.parts = [MasterVecEnv(config, n, max_slaves, shaping, gamma, residual) for config, n in parts]
        space = self.parts[0].observation_space
        if any(p.observation_space != space for p in self.parts):
            sizes = [p.observation_space.shape[0] for p in self.parts]
            raise ValueError(f"max_slaves: the parts observe {sizes} entries; give max_slaves to pad them to one size")
        self.starts = np.cumsum([0] + [p.num_envs for p in self.parts])
        super().__init__(int(self.starts[-1]), space, MASTER_ACTION)
        self._actions: np.ndarray | None = None

    def reset(self) -> np.ndarray:
        for part, start in zip(self.parts, self.starts):
            if self._seeds[start] is not None:
                part.seed(self._seeds[start])
        self._reset_seeds()
        self._reset_options()
        return np.concatenate([part.reset() for part in self.parts])

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self):
        steps = []
        for part, start, end in zip(self.parts, self.starts, self.starts[1:]):
            part.step_async(self._actions[start:end])
            steps.append(part.step_wait())
        obs, rewards, dones, infos = zip(*steps)
        return np.concatenate(obs), np.concatenate(rewards), np.concatenate(dones), [i for part in infos for i in part]

    def close(self) -> None:
        for part in self.parts:
            part.close()

    def _located(self, indices) -> list[tuple[MasterVecEnv, int]]:
        """Each index's part and its index there."""
        parts = [int(np.searchsorted(self.starts, i, side="right")) - 1 for i in self._get_indices(indices)]
        return [(self.parts[k], i - int(self.starts[k])) for k, i in zip(parts, self._get_indices(indices))]

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [part.get_attr(attr_name, [i])[0] for part, i in self._located(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        for part, i in self._located(indices):
            part.set_attr(attr_name, value, [i])

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> list[Any]:
        return [part.env_method(method_name, *args, indices=[i], **kwargs)[0] for part, i in self._located(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]


class MasterVectorEnv(GymVectorEnv):
    """Gymnasium vector env of ``num_envs`` :class:`agents.master_env.MasterEnv`s (``master_0``
    of each env acts; further masters loiter), stepped in one batched call.

    ``gymnasium.make_vec("coop_auv/Master-v0", num_envs, vectorization_mode="vector_entry_point",
    **config_overrides)`` builds it. Next-step autoreset, as Gymnasium's own vector envs: the step
    after the episodes end resets them (its actions are ignored, its rewards are 0).
    ``reset(seed=s)`` seeds env ``e`` with ``s + e`` (a list gives each env's seed). Infos are
    arrays over envs: ``mean_errors_dr``/``_ekf``/``_mhe`` (m), ``rms_errors_*`` (m),
    ``mean_nees_dr``/``_ekf``/``_mhe``,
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
        self._ended = False
        return self.batch.reset(env_seeds(seed, self.num_envs)), {}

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
