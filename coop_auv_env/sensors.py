"""Slave dead-reckoning sensors (DVL, compass, depth) and the master's own navigation.

Arrays of one decision step have the sub-step axis ``K`` first, vehicles next: ``(K, S)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from coop_auv_env.config import SensorConfig
from estimators import Motion, dvl_motion


@dataclass(frozen=True)
class SensorBiases:
    """Errors drawn once per episode, unknown to the vehicles.

    Attributes:
        dvl_scale: ``(S,)`` DVL scale-factor error (measured = true ``(1 + dvl_scale)`` + noise).
        heading: ``(S,)`` rad, compass bias.
        master_drift: ``(M, 2)`` master navigation error per metre travelled (about
            ``master_nav_drift`` in magnitude).
    """

    dvl_scale: np.ndarray
    heading: np.ndarray
    master_drift: np.ndarray

    @classmethod
    def draw(cls, config: SensorConfig, n_slaves: int, n_masters: int, rng: np.random.Generator) -> SensorBiases:
        return cls(
            dvl_scale=config.dvl_scale_bias_sigma * rng.standard_normal(n_slaves),
            heading=config.heading_bias_sigma * rng.standard_normal(n_slaves),
            master_drift=config.master_nav_drift / np.sqrt(2.0) * rng.standard_normal((n_masters, 2)),
        )


def speed_sigma(speed: np.ndarray, config: SensorConfig) -> np.ndarray:
    """m/s, DVL noise std: ``dvl_sigma_fraction * |speed| + dvl_sigma_floor``."""
    return config.dvl_sigma_fraction * np.abs(speed) + config.dvl_sigma_floor


def measure_speed(
    speed: np.ndarray, biases: SensorBiases, config: SensorConfig, rng: np.random.Generator
) -> np.ndarray:
    """DVL speed through water ``(K, S)``, m/s, with scale-factor bias and white noise."""
    return speed * (1.0 + biases.dvl_scale) + speed_sigma(speed, config) * rng.standard_normal(speed.shape)


def measure_heading(
    heading: np.ndarray, biases: SensorBiases, config: SensorConfig, rng: np.random.Generator
) -> np.ndarray:
    """Compass heading ``(K, S)``, rad, with bias and white noise (not wrapped)."""
    return heading + biases.heading + config.heading_sigma * rng.standard_normal(heading.shape)


def measure_depth(depth: np.ndarray, config: SensorConfig, rng: np.random.Generator) -> np.ndarray:
    """Depth, m, with white noise."""
    return depth + config.depth_sigma * rng.standard_normal(depth.shape)


def dead_reckoning(
    speed: np.ndarray, heading: np.ndarray, dt: float, config: SensorConfig
) -> tuple[Motion, np.ndarray]:
    """The slaves' step Motion and per-sub-step DR displacements ``(K, S, 2)`` m, eq. (1)-(3), (10).

    Each sub-step's motion comes from :func:`estimators.dvl_motion` on the measured speed and
    heading ``(K, S)`` with the nominal white-noise sigmas; the step's motion composes them as
    :func:`estimators.compose_motions` does. The slaves also know the size of their unknown
    biases (DVL scale factor, compass bias): their covariance over the whole step is added, as
    if the bias were drawn anew each step, so that the filters are not overconfident.
    """
    k, n = speed.shape
    sigma = speed_sigma(speed, config)
    substeps = dvl_motion(speed.ravel(), heading.ravel(), dt, sigma.ravel(), config.heading_sigma)
    displacement = substeps.displacement.reshape(k, n, 2)
    # compose_motions over the K sub-steps (displacements and covariances add), done on the
    # (K, S) arrays of one batched dvl_motion call: K separate calls would cost K times as much.
    white = substeps.covariance.reshape(k, n, 2, 2).sum(0)
    mean_speed, mean_heading = speed.mean(0), np.arctan2(np.sin(heading).sum(0), np.cos(heading).sum(0))
    bias = dvl_motion(
        mean_speed, mean_heading, k * dt, config.dvl_scale_bias_sigma * np.abs(mean_speed), config.heading_bias_sigma
    )
    return Motion(displacement.sum(0), white + bias.covariance), displacement


def navigation_error(error: np.ndarray, distance: np.ndarray, drift: np.ndarray) -> np.ndarray:
    """Master navigation error ``(K + 1, M, 2)`` m at the sub-step boundaries.

    Starts at ``error`` ``(M, 2)`` and grows by ``drift`` ``(M, 2)`` per metre of ``distance``
    ``(K, M)`` travelled in each sub-step (a high-grade INS: about 0.1 % of distance).
    """
    growth = np.cumsum(distance[..., None] * drift, axis=0)
    return error + np.concatenate([np.zeros_like(growth[:1]), growth])
