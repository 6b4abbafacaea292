"""``coop_auv_v0`` as an RLlib multi-agent env, with one policy (RLModule) per role.

:class:`CoopAUVMultiAgentEnv` is RLlib's :class:`ParallelPettingZooEnv` around
:class:`coop_auv_env.env.CoopAUVEnv`, changed in three ways:

- Its constructor does not reset the env. ``ParallelPettingZooEnv.__init__`` calls an unseeded
  ``reset()`` to read the agents and spaces; ``coop_auv_v0`` has them before any reset, so that
  reset would only cost a full episode start (simulator, estimators, observations) per env and
  draw from an unseeded generator. RLlib's env runner seeds the first ``reset`` itself
  (``config.debugging(seed=...)`` plus the runner's index), later episodes draw from the env's
  generator.
- ``render()`` takes no argument (``ParallelPettingZooEnv.render`` passes ``render_mode``,
  which PettingZoo's ``render()`` does not take); the mode is the env's ``render_mode``.
- Observations are scaled per role to about ``[-1, 1]`` (``Box(-5, 5)``): masters as
  :func:`agents.master_env.normalize_observation` (the scaling ``coop-auv evaluate`` applies to
  a trained master), slaves by :data:`coop_auv_env.observations.SLAVE`'s scales.

Agents map to policies by role (:func:`role`): every master acts with the ``"master"`` module
(parameter sharing across masters and their TDMA slots), every slave with ``"slave"``; the two
have different observation sizes (``8 + 8 S`` and ``10 + 5 M``: the layouts ``MASTER`` and
``SLAVE`` of :mod:`coop_auv_env.observations`).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from ray.rllib.env.multi_agent_env import MultiAgentEnv
from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

from coop_auv_env.env import CoopAUVEnv
from coop_auv_env.observations import MASTER, SLAVE, Layout

ENV_NAME = "coop_auv_v0"  # the name under which :func:`register` makes the env known to RLlib
ROLES = ("master", "slave")
LAYOUTS: dict[str, Layout] = {"master": MASTER, "slave": SLAVE}  # observation layout by role


def role(agent_id: str) -> str:
    """The policy (module id) of an agent: ``"master_1"`` -> ``"master"``, ``"slave_0"`` -> ``"slave"``."""
    return agent_id.rsplit("_", 1)[0]


def policy_mapping_fn(agent_id: str, episode: Any = None, **kwargs: Any) -> str:
    """RLlib's agent-to-module mapping: by :func:`role`."""
    return role(agent_id)


class CoopAUVMultiAgentEnv(ParallelPettingZooEnv):
    """RLlib ``MultiAgentEnv`` of ``coop_auv_v0`` (see the module docstring).

    Parameters:
        env_config: ``CoopAUVEnv``'s keyword arguments: ``preset``, ``render_mode`` and any
            :func:`coop_auv_env.config.make_config` key (RLlib passes its ``EnvContext``).

    Rewards, terminations, truncations and infos are ``coop_auv_v0``'s, unchanged.
    """

    def __init__(self, env_config: dict | None = None) -> None:
        MultiAgentEnv.__init__(self)  # not ParallelPettingZooEnv.__init__: it resets the env
        self.par_env = CoopAUVEnv(**dict(env_config or {}))
        self.config = self.par_env.config
        self.render_mode = self.par_env.render_mode
        self.possible_agents = list(self.par_env.possible_agents)  # in the env's order, not a set's
        self.agents = list(self.possible_agents)
        self._agent_ids = set(self.possible_agents)
        self.observation_spaces = {a: LAYOUTS[role(a)].normalized_space(self.config) for a in self.possible_agents}
        self.action_spaces = {a: self.par_env.action_space(a) for a in self.possible_agents}
        self.observation_space = gym.spaces.Dict(self.observation_spaces)
        self.action_space = gym.spaces.Dict(self.action_spaces)

    def _scaled(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {a: LAYOUTS[role(a)].normalize(o, self.config) for a, o in observations.items()}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        observations, infos = super().reset(seed=seed, options=options)
        self.agents = list(self.par_env.agents)
        return self._scaled(observations), infos

    def step(self, action_dict: dict):
        observations, *rest = super().step(action_dict)
        self.agents = list(self.par_env.agents)
        return (self._scaled(observations), *rest)

    def render(self) -> np.ndarray | None:
        return self.par_env.render()


def register() -> None:
    """Make ``ENV_NAME`` known to RLlib (``config.environment(ENV_NAME, env_config=...)``)."""
    from ray.tune.registry import register_env

    register_env(ENV_NAME, CoopAUVMultiAgentEnv)
