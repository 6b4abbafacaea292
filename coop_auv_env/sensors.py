"""Slave dead-reckoning sensors (DVL, compass, depth) and the master's own navigation.

Arrays have the env axis ``E`` first; those of one decision step have the sub-step axis ``K``
next, vehicles last: ``(E, K, S)``. The random numbers come in as fields of a :class:`StepNoise`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from coop_auv_env.config import SensorConfig
from coop_auv_env.noise import draw_per_env
from estimators import Motion
from estimators.models import dvl_step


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
    return dvl_sigma(speed, config.dvl_sigma_fraction, config.dvl_sigma_floor)


@njit(cache=True)
def dvl_sigma(speed, fraction: float, floor: float):
    """:func:`speed_sigma` from the configuration's numbers (for arrays and in kernels)."""
    return fraction * np.abs(speed) + floor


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
    batch. Each sub-step's motion is :func:`estimators.models.dvl_step` of the measured speed and
    heading ``(E, K, S)`` with the nominal white-noise sigmas; the step's motion composes them as
    :func:`estimators.compose_motions` does (displacements and covariances add). The slaves also
    know the size of their unknown biases (DVL scale factor, compass bias): their covariance over
    the whole step, at the mean speed and heading, is added as if the bias were drawn anew each
    step, so that the filters are not overconfident.
    """
    e, k, n = speed.shape
    displacement, step = np.empty((e, k, n, 2)), np.empty((e, n, 2))
    covariance = np.empty((e, n, 2, 2))
    _compose_dvl(
        speed, heading, dt, config.dvl_sigma_fraction, config.dvl_sigma_floor, config.heading_sigma,
        config.dvl_scale_bias_sigma, config.heading_bias_sigma, displacement, step, covariance,
    )  # fmt: skip
    return Motion(step.reshape(-1, 2), covariance.reshape(-1, 2, 2)), displacement


@njit(cache=True)
def _compose_dvl(
    speed, heading, dt, sigma_fraction, sigma_floor, sigma_heading, scale_bias, heading_bias,
    displacement, step, covariance,
):  # fmt: skip
    """The kernel of :func:`dead_reckoning`: fills ``displacement``, ``step`` and ``covariance``."""
    n_envs, n_substeps, n_slaves = speed.shape
    for e in range(n_envs):
        for i in range(n_slaves):
            x = y = xx = xy = yy = speed_sum = cos_sum = sin_sum = 0.0
            for k in range(n_substeps):
                v, phi = speed[e, k, i], heading[e, k, i]
                dx, dy, cxx, cxy, cyy = dvl_step(v, phi, dt, dvl_sigma(v, sigma_fraction, sigma_floor), sigma_heading)
                displacement[e, k, i, 0], displacement[e, k, i, 1] = dx, dy
                x, y, xx, xy, yy = x + dx, y + dy, xx + cxx, xy + cxy, yy + cyy
                speed_sum, cos_sum, sin_sum = speed_sum + v, cos_sum + np.cos(phi), sin_sum + np.sin(phi)
            mean_speed = speed_sum / n_substeps
            _, _, bxx, bxy, byy = dvl_step(
                mean_speed, np.arctan2(sin_sum, cos_sum), n_substeps * dt, scale_bias * abs(mean_speed), heading_bias
            )
            step[e, i, 0], step[e, i, 1] = x, y
            covariance[e, i, 0, 0], covariance[e, i, 1, 1] = xx + bxx, yy + byy
            covariance[e, i, 0, 1] = covariance[e, i, 1, 0] = xy + bxy


def navigation_error(error: np.ndarray, distance: np.ndarray, drift: np.ndarray) -> np.ndarray:
    """Master navigation error ``(E, K + 1, M, 2)`` m at the sub-step boundaries.

    Starts at ``error`` ``(E, M, 2)`` and grows by ``drift`` ``(E, M, 2)`` per metre of ``distance``
    ``(E, K, M)`` travelled in each sub-step (a high-grade INS: about 0.1 % of distance).
    """
    growth = np.cumsum(distance[..., None] * drift[:, None], axis=1)
    return error[:, None] + np.concatenate([np.zeros_like(growth[:, :1]), growth], axis=1)
