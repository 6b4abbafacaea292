"""What each vehicle knows: the slave and master observation vectors, and the modem reports.

Observations never contain truth. A slave knows its own estimate and sensors and what it heard;
a master knows its own navigation and the slaves' reports as heard over the modem.

Arrays have the env axis ``E`` first; the estimators' rows (``E * S``, env-major) are reshaped to
``(E, S, ...)`` here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from gymnasium import spaces

from coop_auv_env.config import EnvConfig
from coop_auv_env.pipeline import Estimates
from coop_auv_env.simulator import StepResult

SLAVE_OWN = 9  # estimate (2), sigma (2), correlation, speed, cos/sin heading, depth
SLAVE_PER_MASTER = 5  # last range, broadcast position (2), time since reception, heard now
MASTER_OWN = 6  # navigation (2), cos/sin heading, speed, depth
MASTER_PER_SLAVE = 8  # reported estimate relative to own nav (2), sigma (2), correlation, age, velocity (2)


def uncertainty(cov: np.ndarray) -> np.ndarray:
    """``(..., 3)``: standard deviations along x and y and their correlation."""
    out = np.empty(cov.shape[:-2] + (3,))
    sigma = out[..., :2]
    np.sqrt(np.diagonal(cov, axis1=-2, axis2=-1), out=sigma)
    out[..., 2] = np.minimum(np.maximum(cov[..., 0, 1] / (sigma[..., 0] * sigma[..., 1]), -1.0), 1.0)
    return out


def bounds(config: EnvConfig) -> dict[str, tuple[float, float]]:
    """Finite bounds of the observed quantities; observations are clipped to them.

    Positions: the operating area widened by its size on each side; sigmas, ranges: up to that
    span; times: the episode duration; speeds and depths: generous physical limits.
    """
    x0, x1, y0, y1 = config.mission.area
    span = max(x1 - x0, y1 - y0)
    duration = config.max_cycles * config.decision_interval
    return {
        "x": (x0 - span, x1 + span),
        "y": (y0 - span, y1 + span),
        "relative": (-3 * span, 3 * span),
        "sigma": (0.0, 3 * span),
        "unit": (-1.0, 1.0),
        "flag": (0.0, 1.0),
        "speed": (-10.0, 10.0),
        "depth": (-100.0, 1e4),
        "range": (0.0, 3 * span),
        "time": (0.0, duration),
    }


def box(config: EnvConfig, kinds: list[str]) -> spaces.Box:
    b = bounds(config)
    return spaces.Box(
        np.array([b[k][0] for k in kinds], np.float32), np.array([b[k][1] for k in kinds], np.float32), dtype=np.float32
    )


def slave_space(config: EnvConfig) -> spaces.Box:
    own = ["x", "y", "sigma", "sigma", "unit", "speed", "unit", "unit", "depth"]
    per_master = ["range", "x", "y", "time", "flag"] * config.n_masters
    return box(config, own + per_master + ["time"])


def master_space(config: EnvConfig) -> spaces.Box:
    own = ["x", "y", "unit", "unit", "speed", "depth"]
    per_slave = ["relative", "relative", "sigma", "sigma", "unit", "time", "speed", "speed"] * config.n_slaves
    return box(config, own + per_slave)


def state_space(config: EnvConfig) -> spaces.Box:
    vehicle = ["x", "y", "unit", "unit", "speed", "depth"] * (config.n_masters + config.n_slaves)
    estimates = ["x", "y"] * (3 * config.n_slaves)
    return box(config, vehicle + estimates + ["time"])


def clipped(values: np.ndarray, space: spaces.Box) -> np.ndarray:
    """``values`` clipped into ``space`` (float32)."""
    return np.clip(values.astype(np.float32), space.low, space.high)


def rows_to_envs(rows: np.ndarray, n_envs: int) -> np.ndarray:
    """Estimator rows ``(E * S, ...)`` -> ``(E, S, ...)``."""
    return rows.reshape(n_envs, -1, *rows.shape[1:])


@dataclass
class Heard:
    """Per env, slave and master ``(E, S, M)``, the last ping heard: ``range``, broadcast
    ``anchor`` and ``reception_time`` (``-inf`` before the first), and whether one was heard this step."""

    range: np.ndarray
    anchor: np.ndarray
    reception_time: np.ndarray
    now: np.ndarray

    @classmethod
    def nothing(cls, n_envs: int, n_slaves: int, n_masters: int) -> Heard:
        shape = (n_envs, n_slaves, n_masters)
        return cls(np.zeros(shape), np.zeros(shape + (2,)), np.full(shape, -np.inf), np.zeros(shape, bool))

    def update(self, step: StepResult) -> None:
        heard, e = step.ping_log.heard, len(self.range)
        self.range = np.where(heard, rows_to_envs(step.ranges.range, e), self.range)
        self.anchor = np.where(heard[..., None], rows_to_envs(step.ranges.anchor, e), self.anchor)
        self.reception_time = np.where(heard, step.ping_log.reception_time, self.reception_time)
        self.now = heard


@dataclass
class Reports:
    """What each master last heard from each slave over the modem: estimate, covariance,
    velocity, time.

    A slave answers each ping it hears on the same link, with the estimate it had before that
    step and the velocity through water its DVL and compass measured then (one cycle of
    latency); so master ``j`` hears slave ``i`` at step ``k`` iff slave ``i`` heard ``j``'s ping
    at ``k``. Before the dive every master knows the initial estimates and the planned velocities.
    """

    mean: np.ndarray  # (E, M, S, 2)
    cov: np.ndarray  # (E, M, S, 2, 2)
    velocity: np.ndarray  # (E, M, S, 2) m/s
    time: np.ndarray  # (E, M, S) s, when the reported estimate was made

    @classmethod
    def initial(cls, estimates: Estimates, velocity: np.ndarray, n_masters: int) -> Reports:
        """``velocity``: ``(E, S, 2)`` m/s, the slaves' planned velocities."""
        n_envs = len(velocity)
        mean, cov = rows_to_envs(estimates.mean["mhe"], n_envs), rows_to_envs(estimates.cov["mhe"], n_envs)

        def every_master(values: np.ndarray) -> np.ndarray:
            return np.repeat(values[:, None], n_masters, axis=1)

        return cls(
            every_master(mean),
            every_master(cov),
            every_master(velocity),
            np.zeros(mean.shape[:1] + (n_masters, mean.shape[1])),
        )

    def update(self, heard: np.ndarray, previous: Estimates, velocity: np.ndarray, previous_time: float) -> None:
        """``heard`` ``(E, S, M)``: which pings of this step were heard; ``previous`` and
        ``velocity`` ``(E, S, 2)``: the slaves' estimates and measured velocities before it."""
        link, e = np.swapaxes(heard, 1, 2), len(heard)  # (E, M, S)
        self.mean = np.where(link[..., None], rows_to_envs(previous.mean["mhe"], e)[:, None], self.mean)
        self.cov = np.where(link[..., None, None], rows_to_envs(previous.cov["mhe"], e)[:, None], self.cov)
        self.velocity = np.where(link[..., None], velocity[:, None], self.velocity)
        self.time = np.where(link, previous_time, self.time)


def slave_observations(step_time: float, estimates: Estimates, sensors: np.ndarray, heard: Heard) -> np.ndarray:
    """``(E, S, dim)`` slave observations; ``sensors`` is ``(E, S, 3)`` speed, heading, depth."""
    e, n = sensors.shape[:2]
    speed, heading, depth = sensors[..., 0:1], sensors[..., 1:2], sensors[..., 2:3]
    mean, cov = rows_to_envs(estimates.mean["mhe"], e), rows_to_envs(estimates.cov["mhe"], e)
    own = np.concatenate([mean, uncertainty(cov), speed, np.cos(heading), np.sin(heading), depth], -1)
    since = np.minimum(step_time - heard.reception_time, step_time)
    per_master = np.stack([heard.range, heard.anchor[..., 0], heard.anchor[..., 1], since, heard.now], -1)
    last_fix = since.min(axis=-1, keepdims=True)
    return np.concatenate([own, per_master.reshape(e, n, -1), last_fix], -1)


def master_observations(step_time: float, nav: np.ndarray, own: np.ndarray, reports: Reports) -> np.ndarray:
    """``(E, M, dim)`` master observations; ``nav`` is ``(E, M, 2)``, ``own`` ``(E, M, 3)``
    heading, speed, depth."""
    heading, speed, depth = own[..., 0:1], own[..., 1:2], own[..., 2:3]
    head = np.concatenate([nav, np.cos(heading), np.sin(heading), speed, depth], -1)
    relative = reports.mean - nav[..., None, :]
    age = (step_time - reports.time)[..., None]
    per_slave = np.concatenate([relative, uncertainty(reports.cov), age, reports.velocity], -1)
    return np.concatenate([head, per_slave.reshape(*nav.shape[:2], -1)], -1)
