"""The PettingZoo parallel environment of master and slave AUVs (``coop_auv_v0``)."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from coop_auv_env import flat_infos
from coop_auv_env import observations as obs
from coop_auv_env.config import EnvConfig, make_config
from coop_auv_env.core import EnvCore, Transition, checked_actions
from coop_auv_env.logs import slave_measurements
from coop_auv_env.pipeline import ESTIMATORS, range_slots
from estimators import SolveStatus
from estimators.biases import PARAMETERS, drift_names

RENDER_MODES = ("human", "rgb_array")
INFO_FORMATS = ("rich", "flat")


class CoopAUVEnv(ParallelEnv):
    """Cooperative localization of slave AUVs by a master AUV's acoustic pings.

    ## Description
    ``M`` masters (good navigation, acoustic modem) and ``S`` slaves (dead reckoning from DVL
    speed and compass heading) move in a horizontal plane at known depths (eq. 1). The masters
    ping on a TDMA schedule known to all, broadcasting their navigation position; each slave
    hears a ping after the one-way travel time and turns it into a range. Every step each slave
    runs dead reckoning, an EKF (eq. 9-17) and an MHE with EKF arrival cost (eq. 19-22) on what it
    received. Masters are rewarded for keeping the slaves' MHE error low: where a master goes
    shapes how well the slaves localize.

    One step is one decision interval (default: one acoustic cycle, every master pings once),
    integrated in physics sub-steps; it is one estimation node, so the MHE window of ``window``
    nodes spans ``window`` steps, with dead reckoning between pings.

    ## Agents
    ``master_0 .. master_{M-1}`` and ``slave_0 .. slave_{S-1}``; all act every step.

    ## Action space
    ``Box(-1, 1, (2,), float32)`` for every agent. Finite actions out of bounds are clipped;
    NaN/inf, a wrong shape or an unknown agent raise ``ValueError``; an agent left out of the
    actions dict takes the zero action.

    | agent | index | meaning |
    |---|---|---|
    | master | 0 | speed command: -1 min speed, +1 max speed |
    | master | 1 | turn-rate command: +-1 = +-max turn rate (counter-clockwise positive) |
    | slave | 0 | cross-track offset from the mission path, +-1 = +-``max_cross_track_offset`` |
    | slave | 1 | speed change from cruise speed, +-1 = +-``max_speed_change`` |

    A zero slave action follows the mission (a lawnmower survey by default).

    ## Observation space
    Float32 vectors; positions in metres in the area frame, times in seconds, clipped to finite
    bounds (:func:`coop_auv_env.observations.bounds`: positions within the area widened by its
    size on each side, times within the episode). Nothing in them is truth, except that a
    master's heading and speed come from its high-grade INS, taken as exact. The ``uncertainty``
    fields come from the covariance of the MHE's filter at the newest node. The layouts
    are :data:`coop_auv_env.observations.SLAVE`, ``MASTER`` and ``STATE``; these tables are
    their :meth:`~coop_auv_env.observations.Layout.table` (``j`` indexes the masters, ``i`` the
    slaves). Slave (``9 + 5 M + 1``):

    | index | meaning | units |
    |---|---|---|
    | 0 .. 1 | own MHE position estimate | m |
    | 2 .. 4 | its standard deviations (x, y) and correlation | m, m, - |
    | 5 | DVL speed | m/s |
    | 6 .. 7 | cos, sin of compass heading | - |
    | 8 | depth | m |
    | 9+5j | master j: last range | m |
    | 10+5j .. 11+5j | its broadcast position | m |
    | 12+5j | time since that range | s |
    | 13+5j | heard this step | 0/1 |
    | 5M+9 | time since the last range from any master | s |

    Master (``8 + 8 S``); a slave reports on each ping it hears (one cycle of latency), so a
    master hears only the slaves in acoustic contact:

    | index | meaning | units |
    |---|---|---|
    | 0 .. 1 | own navigation position | m |
    | 2 .. 3 | cos, sin of heading | - |
    | 4 | speed | m/s |
    | 5 | depth | m |
    | 6 | own navigation error's standard deviation per axis, as the INS reports it | m |
    | 7 | mission clock: time since the episode start | s |
    | 8+8i .. 9+8i | slave i: its last reported MHE estimate relative to the master's navigation | m |
    | 10+8i .. 12+8i | its standard deviations (x, y) and correlation | m, m, - |
    | 13+8i | the report's age | s |
    | 14+8i .. 15+8i | the velocity through water the slave measured then | m/s |

    ``state()`` (``6 (M + S) + 6 S + 1``, for a centralized critic: truth and estimates, clipped
    alike; ``v`` indexes all vehicles):

    | index | meaning | units |
    |---|---|---|
    | 6v .. 1+6v | vehicle v (masters first): true position | m |
    | 2+6v .. 3+6v | cos, sin of heading | - |
    | 4+6v | speed | m/s |
    | 5+6v | depth | m |
    | 6(M+S)+6i .. 6(M+S)+6i+1 | slave i: DR estimate | m |
    | 6(M+S)+6i+2 .. 6(M+S)+6i+3 | EKF estimate | m |
    | 6(M+S)+6i+4 .. 6(M+S)+6i+5 | MHE estimate | m |
    | 6(M+S)+6S | time | s |

    ## Rewards
    Master (per step, about ``[-1, 0]`` plus penalties, never positive): minus the mean over
    slaves of ``min(MHE error / error_scale, 1)``, minus ``area_exit_penalty`` outside the area (ramped up over the
    first tenth of the area's size outside),
    ``contact_loss_penalty`` times the fraction of slaves beyond modem range, ``safety_penalty``
    when closer than ``safety_distance`` to a slave, and ``effort_weight |a|^2 / 2``. Slave: its
    own error term plus ``progress_weight`` times its mission progress (1 per step at cruise).

    ## Episode end
    Truncation after ``max_cycles`` steps; no termination, so ending early cannot raise a return.
    Stepping after the end raises ``RuntimeError``.

    ## Infos
    ``infos[slave]``: ``true_position``, ``estimates`` and ``covariances`` (``dr``/``ekf``/``mhe``),
    ``errors`` (m), ``nees`` (each estimator's 2-D position NEES ``e^T P^-1 e`` of its error under
    its covariance: chi-square with 2 dof, mean 2, when the estimator is consistent; see
    :mod:`estimators.consistency`), ``nis`` (``ekf``/``mhe``: by master name, the normalized
    innovation squared ``nu^2 / S`` of the ping heard from it this step, chi-square with 1 dof when
    consistent; masters not heard are absent; the MHE's is its newest node's filter),
    ``parameters`` (``ekf``/``mhe``: the estimated bias parameters by name, see
    :class:`estimators.BiasModel`), ``true_parameters`` (every parameter of
    :data:`estimators.biases.PARAMETERS` by name: the values that undo this episode's compass bias,
    DVL scale error and sound-speed error; and each master's drift, ``drift_x_0``, ``drift_y_0``, ...,
    m of navigation error per m travelled),
    ``measurements`` (speed, heading, depth, the step's ``motion``, each master's ping or
    ``None``: see :mod:`coop_auv_env.logs`), ``solver_status`` (``SolveStatus`` name;
    not ``OK`` means the MHE fell back to its EKF), ``ranges_used`` (after outlier gating),
    ``information`` (what the step's ranges added to the EKF: ``log det P^- - log det P^+`` of its
    position covariance, :mod:`estimators.geometry`), ``mission_progress`` (m along its mission
    path since the episode began, as the slave reward counts it: a slave surveying at cruise
    speed makes ``cruise_speed * decision_interval`` a step).
    ``infos[master]``: ``true_position``, ``navigation``, ``mean_errors``, ``mean_nees`` (means over
    the slaves), ``contact_fraction``,
    ``reward_terms``, ``solver_fallbacks``. The infos of ``reset`` hold the truth and, per slave,
    the prior every estimator starts from. ``info_format="flat"`` gives instead float32 arrays
    with fixed keys and shapes from ``reset`` on (:mod:`coop_auv_env.flat_infos`, for TorchRL);
    either way ``env.rich_infos`` holds the nested infos of the last ``reset`` or ``step``.

    ## Arguments
    ``preset`` (``"realistic"`` default, or ``"paper"``), ``render_mode`` (``None``, ``"human"``,
    ``"rgb_array"``), ``info_format`` (``"rich"`` default, or ``"flat"``) and any flat key of
    :func:`coop_auv_env.config.make_config` (e.g. ``n_slaves=4, n_masters=1, max_cycles=200,
    window=6, backend="fast"``); or a ready ``config=EnvConfig``.

    ## Version history
    - v0: initial release.
    """

    metadata = {"name": "coop_auv_v0", "render_modes": list(RENDER_MODES), "render_fps": 10, "is_parallelizable": True}

    def __init__(
        self,
        preset: str = "realistic",
        render_mode: str | None = None,
        config: EnvConfig | None = None,
        info_format: str = "rich",
        **overrides,
    ):
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode: must be one of {RENDER_MODES} or None, got {render_mode!r}")
        if info_format not in INFO_FORMATS:
            raise ValueError(f"info_format: must be one of {INFO_FORMATS}, got {info_format!r}")
        if config is not None and overrides:
            raise ValueError(f"{sorted(overrides)[0]}: give either config= or keyword overrides, not both")
        self.config = config if config is not None else make_config(preset, **overrides)
        self.render_mode = render_mode
        m, s = self.config.n_masters, self.config.n_slaves
        self.masters = [f"master_{j}" for j in range(m)]
        self.slaves = [f"slave_{i}" for i in range(s)]
        self.possible_agents = self.masters + self.slaves
        self.agents: list[str] = []
        action = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.action_spaces = {a: action for a in self.possible_agents}
        self.observation_spaces = {a: obs.MASTER.space(self.config) for a in self.masters} | {
            a: obs.SLAVE.space(self.config) for a in self.slaves
        }
        self.core = EnvCore(self.config)
        self.state_space = self.core.state_space
        self._true_parameters: list[dict[str, float]] = []  #: per slave, set at each reset
        self.info_format = info_format
        self.rich_infos: dict = {}
        roles = flat_infos.layout(self.masters, self.core.pipeline.biases.names, range_slots(self.config))
        self._info_fields = {a: roles["master"] for a in self.masters} | {a: roles["slave"] for a in self.slaves}
        self.np_random = np.random.default_rng()
        self._renderer = None
        if render_mode is not None:
            from coop_auv_env.rendering import Renderer  # matplotlib itself loads on the first draw

            self._renderer = Renderer(self.config, render_mode, self.metadata["render_fps"])

    def observation_space(self, agent: str) -> spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        return self.action_spaces[agent]

    # ------------------------------------------------------------------ episode
    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self.np_random = np.random.default_rng(seed)
        master_obs, slave_obs = self.core.reset([self.np_random])
        self.agents = self.possible_agents[:]
        if self._renderer is not None:
            self._renderer.reset(self.core.sim.state, self.core.master_nav(), self.core.estimates)
        return self._observations(master_obs, slave_obs), self._formatted(self._reset_infos())

    def step(self, actions: dict):
        if not self.agents:
            raise RuntimeError("step: the episode has ended; call reset() first")
        master_actions, slave_actions = self._actions(actions)
        step = self.core.step(master_actions[None], slave_actions[None])
        if self._renderer is not None:
            self._renderer.record(step.result, self.core.estimates)
        rewards = np.concatenate([step.master_rewards[0], step.slave_rewards[0]])
        observations = self._observations(step.master_obs, step.slave_obs)
        infos = self._formatted(self._infos(step))
        terminations = {a: False for a in self.agents}
        truncations = {a: step.truncated for a in self.agents}
        if step.truncated:
            self.agents = []
        return observations, dict(zip(self.possible_agents, map(float, rewards))), terminations, truncations, infos

    def state(self) -> np.ndarray:
        return self.core.state_vectors()[0]

    # ------------------------------------------------------------------ parts
    def _actions(self, actions: dict) -> tuple[np.ndarray, np.ndarray]:
        """Validated ``(M, 2)`` and ``(S, 2)`` actions clipped to ``[-1, 1]`` (missing agents: zero)."""
        if not isinstance(actions, Mapping):
            raise ValueError(f"actions: expected a dict of agent name -> action, got {type(actions).__name__}")
        unknown = set(actions) - set(self.agents)
        if unknown:
            first = sorted(unknown, key=repr)[0]
            raise ValueError(f"actions: unknown or finished agent {first!r}; live agents: {self.agents}")
        out = np.zeros((len(self.possible_agents), 2))
        for k, agent in enumerate(self.possible_agents):
            if agent not in actions:
                continue
            out[k] = checked_actions(f"actions[{agent!r}]", actions[agent], (2,))
        m = self.config.n_masters
        return out[:m], out[m:]

    def _observations(self, master_obs: np.ndarray, slave_obs: np.ndarray) -> dict:
        """The core's ``(1, M, dim)`` and ``(1, S, dim)`` arrays as a dict by agent."""
        return dict(zip(self.masters, master_obs[0])) | dict(zip(self.slaves, slave_obs[0]))

    def _formatted(self, infos: dict) -> dict:
        """Keeps the nested ``infos`` on ``rich_infos``; returns them in ``info_format``."""
        self.rich_infos = infos
        if self.info_format == "rich":
            return infos
        return {agent: flat_infos.flatten(info, self._info_fields[agent]) for agent, info in infos.items()}

    def _reset_infos(self) -> dict:
        """Truth and the prior every estimator starts from (to rerun them offline)."""
        state, nav = self.core.sim.state, self.core.master_nav()[0]
        infos = {
            agent: {"true_position": state.masters.position[0, j].copy(), "navigation": nav[j].copy()}
            for j, agent in enumerate(self.masters)
        }
        truth = self.core.sim.true_parameters()[0]  # constant over the episode: converted once
        drift = dict(zip(drift_names(len(self.masters)), state.biases.master_drift[0].ravel().tolist()))
        self._true_parameters = [dict(zip(PARAMETERS, row.tolist())) | drift for row in truth]
        for i, agent in enumerate(self.slaves):
            infos[agent] = self._slave_info(i, state.slaves.position[0, i])
        return infos

    def _slave_info(self, i: int, true_position: np.ndarray) -> dict:
        """Slave ``i``'s truth and its DR, EKF and MHE estimates and covariances, and its bias
        parameters, estimated and true."""
        est, names = self.core.estimates, self.core.pipeline.biases.names
        return {
            "true_position": true_position.copy(),
            "estimates": {k: est.mean[k][i].copy() for k in ESTIMATORS},
            "covariances": {k: est.cov[k][i].copy() for k in ESTIMATORS},
            "parameters": {k: dict(zip(names, v[i].tolist())) for k, v in est.parameters.items()},
            "true_parameters": dict(self._true_parameters[i]),
        }

    def _infos(self, step: Transition) -> dict:
        est, result = self.core.estimates, step.result
        errors = {k: e[0].tolist() for k, e in step.errors.items()}
        nees = {k: v[0].tolist() for k, v in step.nees.items()}
        team = self.core.team_summary(step)
        infos = {}
        for j, agent in enumerate(self.masters):
            infos[agent] = {
                "true_position": result.masters.position[0, j].copy(),
                "navigation": result.master_nav[0, j].copy(),
                "mean_errors": {k: float(e[0]) for k, e in team.mean_errors.items()},
                "mean_nees": {k: float(v[0]) for k, v in team.mean_nees.items()},
                "contact_fraction": float(team.contact[0, j]),
                "reward_terms": {k: float(v[0, j]) for k, v in step.reward_terms.items()},
                "solver_fallbacks": int(team.fallbacks[0]),
            }
        for i, agent in enumerate(self.slaves):
            infos[agent] = self._slave_info(i, result.slaves.position[0, i]) | {
                "errors": {k: errors[k][i] for k in ESTIMATORS},
                "nees": {k: nees[k][i] for k in ESTIMATORS},
                "nis": {k: self._heard_nis(v[i]) for k, v in est.nis.items()},
                "measurements": slave_measurements(result, i),
                "solver_status": SolveStatus(est.status[i]).name,
                "ranges_used": est.used[i].copy(),
                "information": float(est.information[i]),
                "mission_progress": float(result.mission_progress[0, i]),
            }
        return infos

    def _heard_nis(self, nis: np.ndarray) -> dict[str, float]:
        """NIS of this step's pings by master name, for the masters heard (the first ``M`` slots)."""
        return {agent: float(nis[j]) for j, agent in enumerate(self.masters) if np.isfinite(nis[j])}

    # ------------------------------------------------------------------ rendering
    def render(self) -> np.ndarray | None:
        """``"rgb_array"``: an ``(H, W, 3)`` uint8 frame; ``"human"``: draws a window."""
        if self._renderer is None:
            return None
        return self._renderer.render()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
