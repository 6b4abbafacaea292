"""Slave dead-reckoning sensors (DVL, compass, depth) and the master's own navigation.

Arrays have the env axis ``E`` first; those of one decision step have the sub-step axis ``K``
next, vehicles last: ``(E, K, S)``. The random numbers come in as fields of a :class:`StepNoise`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from coop_auv_env.config import SensorConfig
from coop_auv_env.noise import draw_per_env
from estimators import Motion
from estimators.models import dvl_substeps


@dataclass(frozen=True)
class SensorBiases:
    """Errors drawn once per episode, unknown to the vehicles.

    Attributes:
        dvl_scale: ``(E, S)`` DVL scale-factor error (measured = true ``(1 + dvl_scale)`` + noise).
        heading: ``(E, S)`` rad, compass bias.
        master_drift: ``(E, M, 2)`` master navigation error per metre travelled (about
            ``master_nav_drift`` in magnitude).
    """

    dvl_scale: np.ndarray
    heading: np.ndarray
    master_drift: np.ndarray

    @classmethod
    def draw(cls, config: SensorConfig, n_slaves: int, n_masters: int, rngs: list[np.random.Generator]) -> SensorBiases:
        """One episode's biases for each env's generator."""
        normals = draw_per_env(rngs, lambda rng: rng.standard_normal(2 * n_slaves + 2 * n_masters))
        return cls(
            dvl_scale=config.dvl_scale_bias_sigma * normals[:, :n_slaves],
            heading=config.heading_bias_sigma * normals[:, n_slaves : 2 * n_slaves],
            master_drift=config.master_nav_drift / np.sqrt(2.0) * normals[:, 2 * n_slaves :].reshape(-1, n_masters, 2),
        )


def speed_sigma(speed: np.ndarray, config: SensorConfig) -> np.ndarray:
    """m/s, DVL noise std: ``dvl_sigma_fraction * |speed| + dvl_sigma_floor``."""
    return config.dvl_sigma_fraction * np.abs(speed) + config.dvl_sigma_floor


def measure_speed(speed: np.ndarray, biases: SensorBiases, config: SensorConfig, normal: np.ndarray) -> np.ndarray:
    """DVL speed through water ``(E, K, S)``, m/s, with scale-factor bias and white noise
    (``normal``: standard normals of the same shape)."""
    return speed * (1.0 + biases.dvl_scale[:, None]) + speed_sigma(speed, config) * normal


def measure_heading(heading: np.ndarray, biases: SensorBiases, config: SensorConfig, normal: np.ndarray) -> np.ndarray:
    """Compass heading ``(E, K, S)``, rad, with bias and white noise (not wrapped)."""
    return heading + biases.heading[:, None] + config.heading_sigma * normal


def measure_depth(depth: np.ndarray, config: SensorConfig, normal: np.ndarray) -> np.ndarray:
    """Depth, m, with white noise."""
    return depth + config.depth_sigma * normal


def dead_reckoning(
    speed: np.ndarray, heading: np.ndarray, dt: float, config: SensorConfig
) -> tuple[Motion, np.ndarray]:
    """The slaves' step Motion and per-sub-step DR displacements ``(E, K, S, 2)`` m, eq. (1)-(3), (10).

    The Motion has one row per slave of every env, ``E * S`` rows (env-major), the estimators'
    batch: :func:`estimators.models.dvl_substeps` of the measured speed and heading ``(E, K, S)``
    with the nominal white-noise sigmas. The unknown biases are the estimators' to handle
    (estimated, or their covariance added: ``coop_auv_env.pipeline``).
    """
    displacement, covariance, substeps = dvl_substeps(
        speed, heading, dt, speed_sigma(speed, config), config.heading_sigma
    )
    return Motion(displacement.reshape(-1, 2), covariance.reshape(-1, 2, 2)), substeps


def navigation_error(error: np.ndarray, distance: np.ndarray, drift: np.ndarray) -> np.ndarray:
    """Master navigation error ``(E, K + 1, M, 2)`` m at the sub-step boundaries.

    Starts at ``error`` ``(E, M, 2)`` and grows by ``drift`` ``(E, M, 2)`` per metre of ``distance``
    ``(E, K, M)`` travelled in each sub-step (a high-grade INS: about 0.1 % of distance).
    """
    growth = np.cumsum(distance[..., None] * drift[:, None], axis=1)
    return error[:, None] + np.concatenate([np.zeros_like(growth[:, :1]), growth], axis=1)


def navigation_sigma(travelled: np.ndarray, config: SensorConfig) -> np.ndarray:
    """m, the per-axis std of a master's navigation error after ``travelled`` m, as its INS
    reports it: the drift of :class:`SensorBiases` is ``master_nav_drift / sqrt(2)`` per axis and metre."""
    return config.master_nav_drift / np.sqrt(2.0) * travelled


def travelled_distance(sigma: np.ndarray, config: SensorConfig) -> np.ndarray:
    """m, the distance a master has travelled when its INS reports ``sigma`` (the inverse of
    :func:`navigation_sigma`; zeros without navigation drift, where it cannot be told)."""
    per_metre = config.master_nav_drift / np.sqrt(2.0)
    return np.asarray(sigma, dtype=float) / per_metre if per_metre > 0 else np.zeros_like(sigma, dtype=float)
