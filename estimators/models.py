"""Process and measurement models of the paper, eq. (1)-(7).

The estimated state of a slave is its horizontal position ``(x, y)`` in metres; depth is measured
directly (eq. 1) and heading is a measured input, so the paper's state ``(x, y, phi)`` reduces to
two coordinates with ``F_x = I`` (eq. 11) and the input Jacobian ``F_u`` of eq. (12) taken with
respect to ``u = (v, phi)``.

Heading ``phi`` is the angle of the velocity from the x axis, counter-clockwise, in radians, as in
eq. (1). The measurement functions use only arithmetic operators, so the same code evaluates on
numpy arrays (the EKF) and on CasADi symbols (the MHE problem).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit

from estimators.measurements import Motion

Scalar = Any  #: a numpy array or a CasADi SX expression: the model functions take either


def dvl_motion(
    speed: np.ndarray,
    heading: np.ndarray,
    dt: float | np.ndarray,
    sigma_speed: float | np.ndarray,
    sigma_heading: float | np.ndarray,
) -> Motion:
    """Dead-reckoning Motion over ``dt`` from DVL speed and compass heading (:func:`dvl_step` per row).

    Args:
        speed: measured speed through water, m/s, shape ``(B,)``.
        heading: measured heading, rad, shape ``(B,)``.
        dt: sampling interval, s (scalar or ``(B,)``).
        sigma_speed: standard deviation of the speed, m/s (scalar or ``(B,)``).
        sigma_heading: standard deviation of the heading, rad (scalar or ``(B,)``).
    """
    speed = np.asarray(speed, dtype=float)
    if speed.ndim != 1:
        raise ValueError(f"speed: expected shape (B,), got {speed.shape}")
    rows = [speed]
    for name, value in (
        ("heading", heading),
        ("dt", dt),
        ("sigma_speed", sigma_speed),
        ("sigma_heading", sigma_heading),
    ):
        value = np.asarray(value, dtype=float)
        if value.shape not in ((), speed.shape) or (name == "heading" and value.shape != speed.shape):
            allowed = f"shape {speed.shape}" if name == "heading" else f"a scalar or shape {speed.shape}"
            raise ValueError(f"{name}: expected {allowed}, got {value.shape}")
        rows.append(np.broadcast_to(value, speed.shape).copy())  # contiguous and writeable, as numba wants
    displacement, covariance = np.empty((len(rows[0]), 2)), np.empty((len(rows[0]), 2, 2))
    _dvl_rows(*rows, displacement, covariance)
    return Motion(displacement, covariance)


@njit(cache=True)
def dvl_step(
    speed: float, heading: float, dt: float, sigma_speed: float, sigma_heading: float
) -> tuple[float, float, float, float, float]:
    """One dead-reckoning step from DVL speed and compass heading: ``(dx, dy, xx, xy, yy)``.

    Displacement ``dt * v * (cos phi, sin phi)`` (eq. 1-2, 9) and the entries of its covariance
    ``F_u diag(sigma_v^2, sigma_phi^2) F_u^T`` (eq. 3, 10) with
    ``F_u = dt [[cos phi, -v sin phi], [sin phi, v cos phi]]`` (eq. 12), written out: variance
    ``sigma_v^2`` along the track and ``v^2 sigma_phi^2`` across it.
    """
    cos, sin = np.cos(heading), np.sin(heading)
    var_v, var_across = sigma_speed**2, speed**2 * sigma_heading**2
    dt2 = dt * dt
    return (
        dt * speed * cos,
        dt * speed * sin,
        dt2 * (cos * cos * var_v + sin * sin * var_across),
        dt2 * cos * sin * (var_v - var_across),
        dt2 * (sin * sin * var_v + cos * cos * var_across),
    )


@njit(cache=True)
def _dvl_rows(speed, heading, dt, sigma_speed, sigma_heading, displacement, covariance):
    """:func:`dvl_step` of every row, written into ``displacement (B, 2)`` and ``covariance (B, 2, 2)``."""
    for b in range(len(speed)):
        dx, dy, xx, xy, yy = dvl_step(speed[b], heading[b], dt[b], sigma_speed[b], sigma_heading[b])
        displacement[b, 0], displacement[b, 1] = dx, dy
        covariance[b, 0, 0], covariance[b, 0, 1], covariance[b, 1, 0], covariance[b, 1, 1] = xx, xy, xy, yy


def dvl_substeps(
    speed: np.ndarray,
    heading: np.ndarray,
    dt: float,
    sigma_speed: np.ndarray,
    sigma_heading: float,
    bias_scale: float,
    bias_heading: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``K`` consecutive dead-reckoning sub-steps of ``dt`` per row, composed into one motion.

    ``speed``, ``heading`` and ``sigma_speed`` are ``(E, K, S)``. Each sub-step is :func:`dvl_step`;
    the displacements and covariances add, as :func:`compose_motions` does. Added to the covariance:
    that of a DVL scale-factor error of standard deviation ``bias_scale`` (relative) and a compass
    bias ``bias_heading`` (rad) held over the whole step, eq. (10) at the mean speed and the
    circular-mean heading. Returns the step's displacements ``(E, S, 2)``, covariances
    ``(E, S, 2, 2)`` and the sub-steps' displacements ``(E, K, S, 2)``.
    """
    e, k, n = speed.shape
    displacement, covariance, substeps = np.empty((e, n, 2)), np.empty((e, n, 2, 2)), np.empty((e, k, n, 2))
    rows = (np.asarray(v, dtype=float) for v in (speed, heading, sigma_speed))
    _compose_dvl(
        *rows,
        float(dt),
        (float(sigma_heading), float(bias_scale), float(bias_heading)),
        (displacement, covariance, substeps),
    )
    return displacement, covariance, substeps


@njit(cache=True)
def _compose_dvl(speed, heading, sigma_speed, dt, sigmas, out):
    """The kernel of :func:`dvl_substeps`: fills ``out = (displacement, covariance, substeps)``."""
    sigma_heading, bias_scale, bias_heading = sigmas
    displacement, covariance, substeps = out
    n_envs, n_substeps, n_slaves = speed.shape
    for e in range(n_envs):
        for i in range(n_slaves):
            x = y = xx = xy = yy = speed_sum = cos_sum = sin_sum = 0.0
            for k in range(n_substeps):
                v, phi = speed[e, k, i], heading[e, k, i]
                dx, dy, cxx, cxy, cyy = dvl_step(v, phi, dt, sigma_speed[e, k, i], sigma_heading)
                substeps[e, k, i, 0], substeps[e, k, i, 1] = dx, dy
                x, y, xx, xy, yy = x + dx, y + dy, xx + cxx, xy + cxy, yy + cyy
                speed_sum, cos_sum, sin_sum = speed_sum + v, cos_sum + np.cos(phi), sin_sum + np.sin(phi)
            mean_speed = speed_sum / n_substeps
            _, _, bxx, bxy, byy = dvl_step(
                mean_speed, np.arctan2(sin_sum, cos_sum), n_substeps * dt, bias_scale * abs(mean_speed), bias_heading
            )
            displacement[e, i, 0], displacement[e, i, 1] = x, y
            covariance[e, i, 0, 0], covariance[e, i, 1, 1] = xx + bxx, yy + byy
            covariance[e, i, 0, 1] = covariance[e, i, 1, 0] = xy + bxy


def compose_motions(motions: list[Motion]) -> Motion:
    """Chain consecutive motions into one (displacements and independent covariances add)."""
    if not motions:
        raise ValueError("motions: need at least one Motion to compose")
    return Motion(
        sum(m.displacement for m in motions),
        sum(m.covariance for m in motions),
    )


def reception_offset(dx: Scalar, dy: Scalar, anchor_x: Scalar, anchor_y: Scalar, offset_x: Scalar, offset_y: Scalar):
    """Horizontal vector from the master at send time to the slave at reception.

    ``(dx, dy)`` is the slave's position at the estimation node; ``offset`` is the slave's
    dead-reckoned displacement from reception to the node (eq. 4's ``DX, DY``).
    """
    return dx - offset_x - anchor_x, dy - offset_y - anchor_y


def squared_slant_range(
    x: Scalar,
    y: Scalar,
    anchor_x: Scalar,
    anchor_y: Scalar,
    depth_difference: Scalar,
    offset_x: Scalar,
    offset_y: Scalar,
) -> Scalar:
    """Squared slant range between the broadcast master position and the slave (eq. 4)."""
    ex, ey = reception_offset(x, y, anchor_x, anchor_y, offset_x, offset_y)
    return ex * ex + ey * ey + depth_difference * depth_difference


def range_residual(x: Scalar, y: Scalar, m: dict, model: str) -> Scalar:
    """Normalized residual ``(h(x) - z) / sigma`` of one range slot.

    ``m`` maps the slot's fields (see :class:`estimators.measurements.Ranges`) to arrays or
    symbols. ``model`` is ``"range"`` (one-way-travel-time slant range, known depths) or
    ``"squared"`` (the paper's squared range, eq. 5, with ``sigma_{r^2} = 2 r sigma_r``).
    """
    q = squared_slant_range(x, y, m["anchor_x"], m["anchor_y"], m["depth_difference"], m["offset_x"], m["offset_y"])
    z, sigma = m["range"], m["sigma"]
    if model == "range":
        return (q**0.5 - z) / sigma
    return (q - z * z) / (2.0 * z * sigma)
