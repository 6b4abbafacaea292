"""The PettingZoo parallel environment of master and slave AUVs (``coop_auv_v0``)."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from coop_auv_env import observations as obs
from coop_auv_env.config import EnvConfig, make_config
from coop_auv_env.logs import slave_measurements
from coop_auv_env.pipeline import ESTIMATORS, Estimates, SlavePipeline
from coop_auv_env.rewards import master_rewards, slave_rewards
from coop_auv_env.simulator import Simulator, StepResult
from estimators import SolveStatus

RENDER_MODES = ("human", "rgb_array")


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
    master's heading and speed come from its high-grade INS, taken as exact. The uncertainty
    (index 2-4) is the covariance of the MHE's arrival filter at the newest node. Slave
    (``9 + 5 M + 1``):

    | index | meaning | units |
    |---|---|---|
    | 0-1 | own MHE position estimate | m |
    | 2-4 | its standard deviations (x, y) and correlation | m, m, - |
    | 5 | DVL speed | m/s |
    | 6-7 | cos, sin of compass heading | - |
    | 8 | depth | m |
    | 9+5j .. 13+5j | master j: last range, its broadcast position, time since, heard now | m, m, m, s, 0/1 |
    | last | time since the last range from any master | s |

    Master (``6 + 6 S``): own navigation position (0-1, m), cos/sin heading (2-3), speed (4,
    m/s), depth (5, m); per slave i, at ``6 + 6 i``: its last reported MHE estimate relative to
    the master's navigation (m, 2), its standard deviations and correlation (3), the report's
    age (s). A slave reports on each ping it hears (one cycle of latency), so a master hears
    only the slaves in acoustic contact.

    ``state()`` (``6 (M + S) + 6 S + 1``): every vehicle's true position, cos/sin heading, speed
    and depth (masters first); every slave's DR, EKF and MHE estimates; the time; clipped alike.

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
    ``errors`` (m), ``measurements`` (speed, heading, depth, the step's ``motion``, each master's
    ping or ``None``: see :mod:`coop_auv_env.logs`), ``solver_status`` (``SolveStatus`` name;
    not ``OK`` means the MHE fell back to its EKF), ``ranges_used`` (after outlier gating).
    ``infos[master]``: ``true_position``, ``navigation``, ``mean_errors``, ``contact_fraction``,
    ``reward_terms``, ``solver_fallbacks``. The infos of ``reset`` hold the truth and, per slave,
    the prior every estimator starts from.

    ## Arguments
    ``preset`` (``"realistic"`` default, or ``"paper"``), ``render_mode`` (``None``, ``"human"``,
    ``"rgb_array"``) and any flat key of :func:`coop_auv_env.config.make_config` (e.g.
    ``n_slaves=4, n_masters=1, max_cycles=200, window=6, backend="fast"``); or a ready
    ``config=EnvConfig``.

    ## Version history
    - v0: initial release.
    """

    metadata = {"name": "coop_auv_v0", "render_modes": list(RENDER_MODES), "render_fps": 10, "is_parallelizable": True}

    def __init__(
        self, preset: str = "realistic", render_mode: str | None = None, config: EnvConfig | None = None, **overrides
    ):
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode: must be one of {RENDER_MODES} or None, got {render_mode!r}")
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
        self.observation_spaces = {a: obs.master_space(self.config) for a in self.masters} | {
            a: obs.slave_space(self.config) for a in self.slaves
        }
        self.state_space = obs.state_space(self.config)
        self.sim = Simulator(self.config)
        self.pipeline = SlavePipeline(self.config)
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
        rng, cfg = self.np_random, self.config
        self.sim.reset(rng)
        truth = self.sim.state.slaves.position
        sigma = cfg.estimator.initial_sigma
        prior = truth + sigma * rng.standard_normal(truth.shape)  # the GPS fix before diving
        self.estimates = self.pipeline.reset(prior, np.broadcast_to(sigma**2 * np.eye(2), (len(truth), 2, 2)))
        self.heard = obs.Heard.nothing(cfg.n_slaves, cfg.n_masters)
        self.reports = obs.Reports.initial(self.estimates, cfg.n_masters)
        self.agents = self.possible_agents[:]
        self._progress = np.zeros(cfg.n_slaves)
        sim = self.sim.state
        nav = sim.masters.position + sim.nav_error
        if self._renderer is not None:
            self._renderer.reset(sim, nav, self.estimates)
        # before the first step a vehicle knows its plan: mission heading, cruise speed, depths
        masters = np.column_stack([sim.masters.heading, sim.masters.speed, sim.masters.depth])
        slaves = np.column_stack([sim.slaves.speed, sim.slaves.heading, sim.slaves.depth])
        return self._observations(0.0, nav, masters, slaves), self._reset_infos(nav)

    def step(self, actions: dict):
        if not self.agents:
            raise RuntimeError("step: the episode has ended; call reset() first")
        master_actions, slave_actions = self._actions(actions)
        previous, previous_time = self.estimates, self.sim.state.time
        result = self.sim.step(master_actions, slave_actions, self.np_random)
        self.estimates = self.pipeline.step(result.slave_motion, result.ranges)
        self.heard.update(result)
        self.reports.update(result.ranges.mask, previous, previous_time)
        if self._renderer is not None:
            self._renderer.record(result, self.estimates)

        errors = {k: np.linalg.norm(self.estimates.mean[k] - result.slaves.position, axis=1) for k in ESTIMATORS}
        r_master, terms = master_rewards(
            self.config, errors["mhe"], result.masters.position, result.slaves.position, master_actions
        )
        r_slave = slave_rewards(self.config, errors["mhe"], result.mission_progress - self._progress)
        self._progress = result.mission_progress
        rewards = dict(zip(self.possible_agents, map(float, np.concatenate([r_master, r_slave]))))

        masters = result.masters
        own = np.column_stack([masters.heading, masters.speed, result.master_measured_depth])  # INS + depth
        sensors = np.column_stack([result.slave_speed, result.slave_heading, result.slave_depth])
        observations = self._observations(result.time, result.master_nav, own, sensors)
        infos = self._infos(result, errors, terms)
        truncated = self.sim.state.steps >= self.config.max_cycles
        terminations = {a: False for a in self.agents}
        truncations = {a: truncated for a in self.agents}
        if truncated:
            self.agents = []
        return observations, rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        sim = self.sim.state
        v = sim.vehicles
        vehicles = np.column_stack([v.position, np.cos(v.heading), np.sin(v.heading), v.speed, v.depth])
        est = np.concatenate([self.estimates.mean[k] for k in ESTIMATORS], 1)
        return obs.clipped(np.concatenate([vehicles.ravel(), est.ravel(), [sim.time]]), self.state_space)

    # ------------------------------------------------------------------ parts
    def _actions(self, actions: dict) -> tuple[np.ndarray, np.ndarray]:
        """Validated, clipped ``(M, 2)`` and ``(S, 2)`` actions (missing agents: zero)."""
        unknown = set(actions) - set(self.agents)
        if unknown:
            raise ValueError(f"actions: unknown or finished agent {sorted(unknown)[0]!r}; live agents: {self.agents}")
        out = np.zeros((len(self.possible_agents), 2))
        for k, agent in enumerate(self.possible_agents):
            if agent not in actions:
                continue
            a = np.asarray(actions[agent], dtype=float)
            if a.shape != (2,):
                raise ValueError(f"actions[{agent!r}]: expected shape (2,), got {a.shape}")
            if not np.isfinite(a).all():
                raise ValueError(f"actions[{agent!r}]: must be finite, got {a}")
            out[k] = np.clip(a, -1.0, 1.0)
        m = self.config.n_masters
        return out[:m], out[m:]

    def _observations(self, time: float, nav: np.ndarray, own: np.ndarray, sensors: np.ndarray) -> dict:
        """``own``: masters' ``(M, 3)`` heading, speed, depth; ``sensors``: slaves' ``(S, 3)``
        DVL speed, compass heading, depth."""
        slave_obs = obs.slave_observations(time, self.estimates, sensors, self.heard)
        master_obs = obs.master_observations(time, nav, own, self.reports)
        rows = dict(zip(self.masters, master_obs)) | dict(zip(self.slaves, slave_obs))
        return {agent: obs.clipped(row, self.observation_spaces[agent]) for agent, row in rows.items()}

    def _reset_infos(self, nav: np.ndarray) -> dict:
        """Truth and the prior every estimator starts from (to rerun them offline)."""
        sim = self.sim.state
        infos = {
            agent: {"true_position": sim.masters.position[j].copy(), "navigation": nav[j].copy()}
            for j, agent in enumerate(self.masters)
        }
        for i, agent in enumerate(self.slaves):
            infos[agent] = self._slave_info(i, sim.slaves.position[i])
        return infos

    def _slave_info(self, i: int, true_position: np.ndarray) -> dict:
        """Slave ``i``'s truth and its DR, EKF and MHE estimates and covariances."""
        est = self.estimates
        return {
            "true_position": true_position.copy(),
            "estimates": {k: est.mean[k][i].copy() for k in ESTIMATORS},
            "covariances": {k: est.cov[k][i].copy() for k in ESTIMATORS},
        }

    def _infos(self, result: StepResult, errors: dict, terms: dict) -> dict:
        est: Estimates = self.estimates
        contact = result.ranges.mask.mean(axis=0)
        fallbacks = int((est.status != SolveStatus.OK).sum())
        infos = {}
        for j, agent in enumerate(self.masters):
            infos[agent] = {
                "true_position": result.masters.position[j].copy(),
                "navigation": result.master_nav[j].copy(),
                "mean_errors": {k: float(e.mean()) for k, e in errors.items()},
                "contact_fraction": float(contact[j]),
                "reward_terms": {k: float(v[j]) for k, v in terms.items()},
                "solver_fallbacks": fallbacks,
            }
        for i, agent in enumerate(self.slaves):
            infos[agent] = self._slave_info(i, result.slaves.position[i]) | {
                "errors": {k: float(errors[k][i]) for k in ESTIMATORS},
                "measurements": slave_measurements(result, i),
                "solver_status": SolveStatus(est.status[i]).name,
                "ranges_used": est.used[i].copy(),
            }
        return infos

    # ------------------------------------------------------------------ rendering
    def render(self) -> np.ndarray | None:
        """``"rgb_array"``: an ``(H, W, 3)`` uint8 frame; ``"human"``: draws a window."""
        if self._renderer is None:
            return None
        return self._renderer.render()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
