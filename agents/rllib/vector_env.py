"""RLlib's multi-agent sampling fed from the batched core: every env of an env runner in one call.

RLlib's ``MultiAgentEnvRunner`` steps its ``num_envs_per_env_runner`` envs one after the other
(``SyncVectorMultiAgentEnv``), each a full :class:`agents.rllib.env.CoopAUVMultiAgentEnv` with its
own simulator and estimators. :class:`BatchedMultiAgentEnv` is the same ``VectorMultiAgentEnv``
contract on one :class:`coop_auv_env.core.EnvCore`: physics, sensors, channel and the DR/EKF/MHE
of all envs' slaves advance together. :class:`BatchedEnvRunner` is the env runner that builds it
(``config.env_runners(env_runner_cls=BatchedEnvRunner)``). For the master policy alone,
:class:`SharedMasterVectorEnv` is a Gymnasium vector env of every master of a batch of envs (one
policy for all, as SB3's :class:`agents.vec_env.MasterVecEnv`) and :class:`MasterEnvRunner`
RLlib's single-agent runner of it. Both runners give every env of every runner its own seed
(:class:`DisjointSeeds`).

Env ``i`` reset with seed ``s`` runs exactly the episode of ``CoopAUVMultiAgentEnv`` reset with
``s + i`` (observations scaled per role, rewards and truncations the same; tested), and later
episodes draw from its own generator as that env's do. Episodes end together by truncation at
``max_cycles`` and restart on the next step (``"next_step"`` autoreset, as RLlib's own vector env:
that step's actions are ignored, its rewards 0). Infos: a master's holds the team summary of the
step (``mean_error_<estimator>``, ``rms_error_<estimator>`` in m, ``contact_fraction``,
``solver_fallbacks``); a slave's is empty.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from ray.rllib.env.multi_agent_env import MultiAgentEnv
from ray.rllib.env.multi_agent_env_runner import MultiAgentEnvRunner
from ray.rllib.env.single_agent_env_runner import SingleAgentEnvRunner
from ray.rllib.env.vector.vector_multi_agent_env import VectorMultiAgentEnv

from agents.rllib.env import LAYOUTS, CoopAUVMultiAgentEnv
from agents.vec_env import MasterBatch, MasterVectorEnv, env_seeds
from coop_auv_env.config import EnvConfig, make_config
from coop_auv_env.core import EnvCore

AgentDicts = list[dict[str, Any]]  #: per env, a value per agent


class AgentSpaces(MultiAgentEnv):
    """What RLlib asks of one env of the batch: its agents and their spaces (no simulation)."""

    def __init__(self, template: CoopAUVMultiAgentEnv) -> None:
        super().__init__()
        self.possible_agents = list(template.possible_agents)
        self.agents = list(self.possible_agents)
        self.observation_spaces, self.action_spaces = template.observation_spaces, template.action_spaces
        self.observation_space, self.action_space = template.observation_space, template.action_space


class BatchedMultiAgentEnv(VectorMultiAgentEnv):
    """``num_envs`` envs of ``coop_auv_v0`` for RLlib on one batched core (module docstring).

    Parameters:
        env_config: as :class:`agents.rllib.env.CoopAUVMultiAgentEnv`'s (``preset`` and any
            :func:`coop_auv_env.config.make_config` key; no ``render_mode``).
        num_envs: envs stepped together.
    """

    metadata = {"autoreset_mode": "next_step"}

    def __init__(self, env_config: dict | None = None, num_envs: int = 1) -> None:
        super().__init__()
        if num_envs < 1:
            raise ValueError(f"num_envs: must be >= 1, got {num_envs}")
        options = dict(env_config or {})
        if options.pop("render_mode", None) is not None:
            raise ValueError("render_mode: the batched env does not render; use CoopAUVMultiAgentEnv")
        self.config: EnvConfig = make_config(**options)
        template = CoopAUVMultiAgentEnv(options)
        self.masters = [a for a in template.possible_agents if a.startswith("master")]
        self.slaves = [a for a in template.possible_agents if a.startswith("slave")]
        self.num_envs = num_envs
        self.envs = [AgentSpaces(template) for _ in range(num_envs)]
        self.single_observation_spaces = template.observation_spaces
        self.single_action_spaces = template.action_spaces
        self.single_observation_space = gym.spaces.Dict(self.single_observation_spaces)
        self.single_action_space = gym.spaces.Dict(self.single_action_spaces)
        self.core = EnvCore(self.config, num_envs)
        self.rngs = [np.random.default_rng() for _ in range(num_envs)]
        self._ended = False

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict | None = None):
        """Every env restarts: env ``i`` seeded ``seed + i`` (an int), ``seed[i]`` (a list), or its
        generator's next episode (``None``)."""
        super().reset(seed=seed if isinstance(seed, int) else None)
        for i, s in enumerate(env_seeds(seed, self.num_envs)):
            if s is not None:
                self.rngs[i] = np.random.default_rng(int(s))
        self._ended = False
        observations = self._observations(*self.core.reset(self.rngs))
        return observations, [{a: {} for a in env} for env in observations]

    def step(self, actions: AgentDicts):
        """``actions[i]``: env ``i``'s action per agent (every agent acts every step; an agent
        missing from the dict idles, zero action) -> per env observations, rewards,
        terminateds, truncateds (with ``"__all__"``) and infos."""
        if len(actions) != self.num_envs:
            raise ValueError(f"actions: expected one dict per env ({self.num_envs}), got {len(actions)}")
        if self._ended:
            return self._restart()
        step = self.core.step(self._stacked(actions, self.masters), self._stacked(actions, self.slaves))
        self._ended = step.truncated
        observations = self._observations(step.master_obs, step.slave_obs)
        rewards = self._per_agent(step.master_rewards, step.slave_rewards)
        done = {a: step.truncated for a in self.masters + self.slaves} | {"__all__": step.truncated}
        never = dict.fromkeys(done, False)
        return observations, rewards, [never] * self.num_envs, [done] * self.num_envs, self._infos(step)

    def _restart(self):
        observations, infos = self.reset()
        zero = [dict.fromkeys(self.masters + self.slaves, 0.0) for _ in range(self.num_envs)]
        never = dict.fromkeys(self.masters + self.slaves + ["__all__"], False)
        return observations, zero, [never] * self.num_envs, [never] * self.num_envs, infos

    def _stacked(self, actions: AgentDicts, agents: list[str]) -> np.ndarray:
        out = np.zeros((self.num_envs, len(agents), 2))
        for i, env_actions in enumerate(actions):
            for j, agent in enumerate(agents):
                if agent in env_actions:
                    out[i, j] = env_actions[agent]
        return out

    def _observations(self, master_obs: np.ndarray, slave_obs: np.ndarray) -> AgentDicts:
        scaled = (
            LAYOUTS["master"].normalize(master_obs, self.config),
            LAYOUTS["slave"].normalize(slave_obs, self.config),
        )
        return self._per_agent(*scaled, cast=False)

    def _per_agent(self, masters: np.ndarray, slaves: np.ndarray, cast: bool = True) -> AgentDicts:
        """``(E, M, ...)`` and ``(E, S, ...)`` -> per env a dict by agent (floats if ``cast``)."""
        pick = (lambda v: float(v)) if cast else (lambda v: v)
        return [
            {a: pick(masters[i, j]) for j, a in enumerate(self.masters)}
            | {a: pick(slaves[i, j]) for j, a in enumerate(self.slaves)}
            for i in range(self.num_envs)
        ]

    def _infos(self, step) -> AgentDicts:
        team = self.core.team_summary(step)
        out = []
        for i in range(self.num_envs):
            summary = {f"mean_error_{k}": float(v[i]) for k, v in team.mean_errors.items()}
            summary |= {f"rms_error_{k}": float(v[i]) for k, v in team.rms_errors.items()}
            summary["solver_fallbacks"] = int(team.fallbacks[i])
            masters = {a: summary | {"contact_fraction": float(team.contact[i, j])} for j, a in enumerate(self.masters)}
            out.append(masters | {a: {} for a in self.slaves})
        return out

    def render(self):
        raise NotImplementedError("the batched env does not render; use CoopAUVMultiAgentEnv")


class SlotBatch(MasterBatch):
    """A :class:`agents.vec_env.MasterBatch` whose infos are per learning master (slot
    ``e * learners + j``): the env's figures repeated for each, ``contact_fraction`` its own, as
    a ``(slots, 1)`` column."""

    def infos(self, step) -> dict[str, np.ndarray]:
        info = super().infos(step)
        contact = info.pop("contact_fraction").reshape(-1, 1)
        return {k: np.repeat(v, self.learners) for k, v in info.items()} | {"contact_fraction": contact}


class SharedMasterVectorEnv(MasterVectorEnv):
    """:class:`agents.vec_env.MasterVectorEnv` where every master learns: ``num_envs`` slots
    (a multiple of ``n_masters``), slot ``e * M + j`` master ``j`` of env ``e``, each seeing its
    own observation (parameter sharing, as :class:`agents.vec_env.MasterVecEnv`). With one master
    it is ``MasterVectorEnv``. ``reset(seed=s)`` seeds env ``e`` with ``s + e M`` (slot ``i``'s
    seed ``s + i``; a list gives each slot's, of which each env's first master's counts).
    Infos per slot (:class:`SlotBatch`).
    """

    def __init__(self, num_envs: int = 1, preset: str = "realistic", config: EnvConfig | None = None, **overrides):
        config = config if config is not None else make_config(preset, **overrides)
        self.m = config.n_masters
        if num_envs < 1 or num_envs % self.m:
            raise ValueError(f"num_envs: must be a positive multiple of n_masters ({self.m}), got {num_envs}")
        super().__init__(num_envs, config=config)  # the spaces of num_envs slots
        self.batch = SlotBatch(config, num_envs // self.m, learners=self.m)

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict | None = None):
        self._ended = False
        return self.batch.reset(env_seeds(seed, self.num_envs)[:: self.m]), {}


class MasterSlotsEnv(SharedMasterVectorEnv):
    """:class:`SharedMasterVectorEnv` built from RLlib's env context (``config.environment(
    MasterSlotsEnv, env_config=...)`` with ``gym_env_vectorize_mode="vector_entry_point"``): the
    ``env_config`` (``preset`` and ``make_config`` keys) plus the runner's ``num_envs``."""

    def __init__(self, env_context: dict | None = None) -> None:
        options = dict(env_context or {})
        super().__init__(options.pop("num_envs", 1), **options)


class DisjointSeeds:
    """Env-runner mixin: runner ``w`` seeds its ``E`` envs ``seed + w E`` ... ``seed + w E + E - 1``.

    RLlib seeds runner ``w``'s vector env with ``seed + w`` (``config.debugging(seed=...)``, plus
    1e6 on evaluation runners) and the vector env seeds its env ``i`` with that plus ``i``: runner
    2's env ``i`` would run runner 1's env ``i + 1``'s episodes, the same noise and starts, and so
    on for every later episode (they draw from generators seeded alike). Shifting the runner's
    seed by ``w (E - 1)`` keeps every env's episodes apart.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        if self._seed is not None:
            self._seed += (self.worker_index or 0) * (self.config.num_envs_per_env_runner - 1)


class MasterEnvRunner(DisjointSeeds, SingleAgentEnvRunner):
    """RLlib's ``SingleAgentEnvRunner`` with disjoint seeds; on :class:`MasterSlotsEnv` it
    samples all master slots in one call."""


class BatchedEnvRunner(DisjointSeeds, MultiAgentEnvRunner):
    """RLlib's ``MultiAgentEnvRunner`` sampling a :class:`BatchedMultiAgentEnv` of
    ``num_envs_per_env_runner`` envs built from the config's ``env_config``, with disjoint seeds."""

    def make_env(self) -> None:
        if self.env is not None:
            self.env.close()
        self.env = BatchedMultiAgentEnv(dict(self.config.env_config), self.config.num_envs_per_env_runner)
        self.num_envs = self.env.num_envs
        self._needs_initial_reset = True
