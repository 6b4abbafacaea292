"""What each vehicle knows: the slave and master observation vectors, and the modem reports.

Observations never contain truth. A slave knows its own estimate and sensors and what it heard;
a master knows its own navigation and the slaves' reports as heard over the modem.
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
MASTER_PER_SLAVE = 6  # reported estimate relative to own nav (2), sigma (2), correlation, age


def uncertainty(cov: np.ndarray) -> np.ndarray:
    """``(..., 3)``: standard deviations along x and y and their correlation."""
    sx, sy = np.sqrt(cov[..., 0, 0]), np.sqrt(cov[..., 1, 1])
    return np.stack([sx, sy, np.clip(cov[..., 0, 1] / (sx * sy), -1.0, 1.0)], -1)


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
    per_slave = ["relative", "relative", "sigma", "sigma", "unit", "time"] * config.n_slaves
    return box(config, own + per_slave)


def state_space(config: EnvConfig) -> spaces.Box:
    vehicle = ["x", "y", "unit", "unit", "speed", "depth"] * (config.n_masters + config.n_slaves)
    estimates = ["x", "y"] * (3 * config.n_slaves)
    return box(config, vehicle + estimates + ["time"])


def clipped(values: np.ndarray, space: spaces.Box) -> np.ndarray:
    """``values`` clipped into ``space`` (float32)."""
    return np.clip(values.astype(np.float32), space.low, space.high)


@dataclass
class Heard:
    """Per slave and master, the last ping heard: ``range``, broadcast ``anchor`` and
    ``reception_time`` (``-inf`` before the first), and whether one was heard this step."""

    range: np.ndarray
    anchor: np.ndarray
    reception_time: np.ndarray
    now: np.ndarray

    @classmethod
    def nothing(cls, n_slaves: int, n_masters: int) -> Heard:
        shape = (n_slaves, n_masters)
        return cls(np.zeros(shape), np.zeros(shape + (2,)), np.full(shape, -np.inf), np.zeros(shape, bool))

    def update(self, step: StepResult) -> None:
        heard = step.ranges.mask
        self.range = np.where(heard, step.ranges.range, self.range)
        self.anchor = np.where(heard[..., None], step.ranges.anchor, self.anchor)
        self.reception_time = np.where(heard, step.ping_log.reception_time, self.reception_time)
        self.now = heard


@dataclass
class Reports:
    """What each master last heard from each slave over the modem: estimate, covariance, time.

    A slave answers each ping it hears on the same link, with the estimate it had before that
    step (one cycle of latency); so master ``j`` hears slave ``i`` at step ``k`` iff slave ``i``
    heard ``j``'s ping at ``k``. Before the dive every master knows the initial estimates.
    """

    mean: np.ndarray  # (M, S, 2)
    cov: np.ndarray  # (M, S, 2, 2)
    time: np.ndarray  # (M, S) s, when the reported estimate was made

    @classmethod
    def initial(cls, estimates: Estimates, n_masters: int) -> Reports:
        mean, cov = estimates.mean["mhe"], estimates.cov["mhe"]
        return cls(
            np.broadcast_to(mean, (n_masters,) + mean.shape).copy(),
            np.broadcast_to(cov, (n_masters,) + cov.shape).copy(),
            np.zeros((n_masters, mean.shape[0])),
        )

    def update(self, heard: np.ndarray, previous: Estimates, previous_time: float) -> None:
        """``heard`` ``(S, M)``: which pings of this step were heard."""
        link = heard.T  # (M, S)
        self.mean = np.where(link[..., None], previous.mean["mhe"][None], self.mean)
        self.cov = np.where(link[..., None, None], previous.cov["mhe"][None], self.cov)
        self.time = np.where(link, previous_time, self.time)


def slave_observations(step_time: float, estimates: Estimates, sensors: np.ndarray, heard: Heard) -> np.ndarray:
    """``(S, dim)`` slave observations; ``sensors`` is ``(S, 3)`` speed, heading, depth."""
    speed, heading, depth = sensors.T
    own = np.column_stack(
        [estimates.mean["mhe"], uncertainty(estimates.cov["mhe"]), speed, np.cos(heading), np.sin(heading), depth]
    )
    since = np.minimum(step_time - heard.reception_time, step_time)
    per_master = np.stack([heard.range, heard.anchor[..., 0], heard.anchor[..., 1], since, heard.now], -1)
    last_fix = since.min(axis=1, keepdims=True)
    return np.concatenate([own, per_master.reshape(len(own), -1), last_fix], 1)


def master_observations(step_time: float, nav: np.ndarray, own: np.ndarray, reports: Reports) -> np.ndarray:
    """``(M, dim)`` master observations; ``own`` is ``(M, 3)`` heading, speed, depth."""
    heading, speed, depth = own.T
    head = np.column_stack([nav, np.cos(heading), np.sin(heading), speed, depth])
    relative = reports.mean - nav[:, None, :]
    per_slave = np.concatenate([relative, uncertainty(reports.cov), (step_time - reports.time)[..., None]], -1)
    return np.concatenate([head, per_slave.reshape(len(nav), -1)], 1)
