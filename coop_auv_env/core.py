"""One step of ``E`` envs at once: simulation, the slaves' estimators, observations and rewards.

:class:`EnvCore` is what the PettingZoo env (``E = 1``) and the vectorized envs share. Everything
is an array with the env axis first; the views turn it into dicts (``coop_auv_env.env``) or into
batched arrays for SB3 (``agents.vec_env``). Each env has its own generator, so env ``e`` of a
batch runs the same episode, bit for bit, as a single env seeded like it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from coop_auv_env import observations as obs
from coop_auv_env.config import EnvConfig
from coop_auv_env.noise import draw_per_env
from coop_auv_env.pipeline import ESTIMATORS, SlavePipeline
from coop_auv_env.rewards import master_rewards, slave_rewards
from coop_auv_env.sensors import navigation_sigma
from coop_auv_env.simulator import Simulator, StepResult
from estimators import SolveStatus, consistency
from estimators.measurements import real_array


@dataclass(frozen=True)
class Transition:
    """One step of every env.

    Attributes:
        result: the simulator's :class:`StepResult` (truth and measurements).
        master_obs: ``(E, M, dim)`` float32. slave_obs: ``(E, S, dim)`` float32, clipped to their spaces.
        master_rewards: ``(E, M)``. slave_rewards: ``(E, S)``.
        reward_terms: the master reward's terms, ``(E, M)`` each.
        errors: ``(E, S)`` m, each estimator's position error, by name.
        nees: ``(E, S)``, each estimator's 2-D position NEES (error under its reported covariance;
            chi-square with 2 dof when consistent), by name.
        truncated: the episodes reached ``max_cycles`` (all envs run in lockstep).
    """

    result: StepResult
    master_obs: np.ndarray
    slave_obs: np.ndarray
    master_rewards: np.ndarray
    slave_rewards: np.ndarray
    reward_terms: dict[str, np.ndarray]
    errors: dict[str, np.ndarray]
    nees: dict[str, np.ndarray]
    truncated: bool


def checked_actions(name: str, actions, shape: tuple[int, ...]) -> np.ndarray:
    """``actions`` as floats of ``shape`` clipped to ``[-1, 1]``; ``ValueError`` naming ``name``
    if they are not real numbers, have another shape, or hold NaN or inf."""
    actions = real_array(name, actions)
    if actions.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {actions.shape}")
    if not np.isfinite(actions).all():
        raise ValueError(f"{name}: must be finite, got NaN or inf")
    return np.clip(actions, -1.0, 1.0)


class TeamSummary(NamedTuple):
    """What the masters' infos report of a step, per env: each estimator's mean slave error
    ``mean_errors`` ``(E,)`` m, their root mean square ``rms_errors`` ``(E,)`` m (the mean over an
    episode's steps of its square is the square of the episode's RMSE over slaves and steps, as
    ``coop-auv evaluate`` reports it) and mean slave NEES ``mean_nees`` ``(E,)``, the fraction of slaves
    that heard each master ``contact`` ``(E, M)``, the MHE's fallbacks ``(E,)``."""

    mean_errors: dict[str, np.ndarray]
    rms_errors: dict[str, np.ndarray]
    mean_nees: dict[str, np.ndarray]
    contact: np.ndarray
    fallbacks: np.ndarray


class EnvCore:
    """``n_envs`` envs of ``config`` stepped together.

    Parameters:
        config: the environment configuration (shared).
        n_envs: ``E``.

    Attributes:
        sim: the :class:`Simulator`. pipeline: the slaves' DR/EKF/MHE over ``E * S`` rows.
        estimates: the latest :class:`coop_auv_env.pipeline.Estimates` (``E * S`` rows, env-major).
        heard, reports: what the slaves heard and the masters were told (``E`` first).
        sensors: ``(E, S, 3)``, the slaves' latest DVL speed, compass heading and depth.
    """

    def __init__(self, config: EnvConfig, n_envs: int = 1) -> None:
        self.config, self.n_envs = config, n_envs
        self.sim = Simulator(config, n_envs)
        self.pipeline = SlavePipeline(config)
        self.master_space, self.slave_space = obs.MASTER.space(config), obs.SLAVE.space(config)
        self.state_space = obs.STATE.space(config)
        self.rngs: list[np.random.Generator] = []
        self.estimates = None

    def reset(self, rngs: list[np.random.Generator]) -> tuple[np.ndarray, np.ndarray]:
        """Start every env's episode from its generator; return ``(master_obs, slave_obs)``."""
        cfg, e = self.config, self.n_envs
        self.sim.reset(rngs)
        self.rngs = rngs
        state = self.sim.state
        truth = state.slaves.position
        sigma = cfg.estimator.initial_sigma
        prior = truth + sigma * draw_per_env(
            rngs, lambda rng: rng.standard_normal(truth.shape[1:])
        )  # GPS before diving
        rows = e * cfg.n_slaves
        prior_cov = np.broadcast_to(sigma**2 * np.eye(2), (rows, 2, 2))
        self.estimates = self.pipeline.reset(prior.reshape(rows, 2), prior_cov)
        self.heard = obs.Heard.nothing(e, cfg.n_slaves, cfg.n_masters)
        self.progress = np.zeros((e, cfg.n_slaves))
        # before the first step a vehicle knows its plan: mission heading, cruise speed, depths
        masters, slaves = state.masters, state.slaves
        own = np.stack([masters.heading, masters.speed, masters.depth, self.master_sigma()], -1)
        self.sensors = np.stack([slaves.speed, slaves.heading, slaves.depth], -1)
        self.reports = obs.Reports.initial(self.estimates, self.measured_velocity(), cfg.n_masters)
        return self.observe(0.0, self.master_nav(), own, self.sensors)

    def measured_velocity(self) -> np.ndarray:
        """``(E, S, 2)`` m/s, the slaves' latest DVL speed along their compass heading."""
        speed, heading = self.sensors[..., 0], self.sensors[..., 1]
        return speed[..., None] * np.stack([np.cos(heading), np.sin(heading)], -1)

    def master_nav(self) -> np.ndarray:
        """``(E, M, 2)`` m, the masters' current navigation estimates."""
        state = self.sim.state
        return state.masters.position + state.nav_error

    def master_sigma(self) -> np.ndarray:
        """``(E, M)`` m, the per-axis std of the masters' navigation errors their INS report now."""
        return navigation_sigma(self.sim.state.odometer, self.config.sensors)

    def step(self, master_actions: np.ndarray, slave_actions: np.ndarray) -> Transition:
        """Advance every env: actions ``(E, M, 2)`` and ``(E, S, 2)`` in ``[-1, 1]`` (finite values
        beyond are clipped; NaN/inf or other shapes raise ``ValueError`` before anything moves)."""
        if self.estimates is None:
            raise RuntimeError("EnvCore.step called before reset")
        cfg = self.config
        master_actions = self.checked("master_actions", master_actions, cfg.n_masters)
        slave_actions = self.checked("slave_actions", slave_actions, cfg.n_slaves)
        previous, previous_time = self.estimates, self.sim.state.time
        result = self.sim.step(master_actions, slave_actions, self.rngs)
        self.estimates = self.pipeline.step(result.slave_motion, result.ranges)
        self.heard.update(result)
        self.reports.update(result.ping_log.heard, previous, self.measured_velocity(), previous_time)
        truth = result.slaves.position
        offsets = np.stack([self.estimate("mean", k) - truth for k in ESTIMATORS])  # (estimators, E, S, 2)
        errors = dict(zip(ESTIMATORS, np.linalg.norm(offsets, axis=-1)))
        nees = dict(zip(ESTIMATORS, consistency.nees(offsets, np.stack([self.estimate("cov", k) for k in ESTIMATORS]))))
        r_master, terms = master_rewards(cfg, errors["mhe"], result.masters.position, truth, master_actions)
        r_slave = slave_rewards(cfg, errors["mhe"], result.mission_progress - self.progress)
        self.progress = result.mission_progress
        masters = result.masters
        own = np.stack(  # INS + depth sensor
            [masters.heading, masters.speed, result.master_measured_depth, self.master_sigma()], -1
        )
        self.sensors = np.stack([result.slave_speed, result.slave_heading, result.slave_depth], -1)
        master_obs, slave_obs = self.observe(result.time, result.master_nav, own, self.sensors)
        truncated = self.sim.state.steps >= cfg.max_cycles
        return Transition(result, master_obs, slave_obs, r_master, r_slave, terms, errors, nees, truncated)

    def team_summary(self, step: Transition) -> TeamSummary:
        """What the masters' infos report of ``step``."""
        return TeamSummary(
            mean_errors={k: v.mean(axis=1) for k, v in step.errors.items()},
            rms_errors={k: np.sqrt(np.square(v).mean(axis=1)) for k, v in step.errors.items()},
            mean_nees={k: v.mean(axis=1) for k, v in step.nees.items()},
            contact=step.result.ping_log.heard.mean(axis=1),
            fallbacks=(self.estimates.status != SolveStatus.OK).reshape(self.n_envs, -1).sum(axis=1),
        )

    def checked(self, name: str, actions: np.ndarray, agents: int) -> np.ndarray:
        """``actions`` as ``(E, agents, 2)`` floats clipped to ``[-1, 1]``; a clear error otherwise."""
        return checked_actions(name, actions, (self.n_envs, agents, 2))

    def estimate(self, field: str, name: str) -> np.ndarray:
        """``(E, S, ...)``: estimator ``name``'s ``"mean"`` or ``"cov"``."""
        return obs.rows_to_envs(getattr(self.estimates, field)[name], self.n_envs)

    def observe(self, time: float, nav: np.ndarray, own: np.ndarray, sensors: np.ndarray) -> tuple[np.ndarray, ...]:
        """``own``: masters' ``(E, M, 4)`` heading, speed, depth, navigation sigma; ``sensors``: slaves' ``(E, S, 3)``
        DVL speed, compass heading, depth."""
        master = obs.master_observations(time, nav, own, self.reports)
        slave = obs.slave_observations(time, self.estimates, sensors, self.heard)
        return obs.clipped(master, self.master_space), obs.clipped(slave, self.slave_space)

    def state_vectors(self) -> np.ndarray:
        """``(E, dim)`` global states (truth and estimates) for a centralized critic."""
        state = self.sim.state
        v = state.vehicles
        vehicles = np.concatenate(
            [v.position, np.stack([np.cos(v.heading), np.sin(v.heading), v.speed, v.depth], -1)], -1
        )
        est = np.concatenate([self.estimate("mean", k) for k in ESTIMATORS], -1)
        time = np.full((self.n_envs, 1), state.time)
        flat = [vehicles.reshape(self.n_envs, -1), est.reshape(self.n_envs, -1), time]
        return obs.clipped(np.concatenate(flat, 1), self.state_space)
