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

from typing import Any, NamedTuple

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
    speed: np.ndarray, heading: np.ndarray, dt: float, sigma_speed: np.ndarray, sigma_heading: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``K`` consecutive dead-reckoning sub-steps of ``dt`` per row, composed into one motion.

    ``speed``, ``heading`` and ``sigma_speed`` are ``(E, K, S)``. Each sub-step is :func:`dvl_step`;
    the displacements and covariances add, as :func:`compose_motions` does (white noise only: the
    constant biases are the estimators' business, see :func:`bias_covariance`). Returns the step's
    displacements ``(E, S, 2)``, covariances ``(E, S, 2, 2)`` and the sub-steps' displacements
    ``(E, K, S, 2)``.
    """
    e, k, n = speed.shape
    displacement, covariance, substeps = np.empty((e, n, 2)), np.empty((e, n, 2, 2)), np.empty((e, k, n, 2))
    rows = (np.asarray(v, dtype=float) for v in (speed, heading, sigma_speed))
    _compose_dvl(*rows, float(dt), float(sigma_heading), (displacement, covariance, substeps))
    return displacement, covariance, substeps


@njit(cache=True)
def _compose_dvl(speed, heading, sigma_speed, dt, sigma_heading, out):
    """The kernel of :func:`dvl_substeps`: fills ``out = (displacement, covariance, substeps)``."""
    displacement, covariance, substeps = out
    n_envs, n_substeps, n_slaves = speed.shape
    for e in range(n_envs):
        for i in range(n_slaves):
            x = y = xx = xy = yy = 0.0
            for k in range(n_substeps):
                dx, dy, cxx, cxy, cyy = dvl_step(
                    speed[e, k, i], heading[e, k, i], dt, sigma_speed[e, k, i], sigma_heading
                )
                substeps[e, k, i, 0], substeps[e, k, i, 1] = dx, dy
                x, y, xx, xy, yy = x + dx, y + dy, xx + cxx, xy + cxy, yy + cyy
            displacement[e, i, 0], displacement[e, i, 1] = x, y
            covariance[e, i, 0, 0], covariance[e, i, 1, 1] = xx, yy
            covariance[e, i, 0, 1] = covariance[e, i, 1, 0] = xy


def bias_covariance(displacement: np.ndarray, sigma_scale: float, sigma_heading: float) -> np.ndarray:
    """``(B, 2, 2)`` m^2, the covariance a DVL scale error (std ``sigma_scale``) and a compass
    bias (std ``sigma_heading``, rad) add to a measured displacement ``Gamma`` ``(B, 2)``: to first
    order the errors are ``s Gamma`` and ``b Gamma_perp``, so ``sigma_s^2 Gamma Gamma^T +
    sigma_b^2 Gamma_perp Gamma_perp^T``. An estimator that does not model the biases adds it to
    each step's process covariance, as if the biases were drawn anew each step."""
    g = np.asarray(displacement, dtype=float)
    perp = np.stack([-g[:, 1], g[:, 0]], -1)
    return sigma_scale**2 * g[:, :, None] * g[:, None, :] + sigma_heading**2 * perp[:, :, None] * perp[:, None, :]


def compose_motions(motions: list[Motion]) -> Motion:
    """Chain consecutive motions into one (displacements and independent covariances add)."""
    if not motions:
        raise ValueError("motions: need at least one Motion to compose")
    return Motion(
        sum(m.displacement for m in motions),
        sum(m.covariance for m in motions),
    )


class Corrections(NamedTuple):
    """The bias parameters as the models use them (:mod:`estimators.biases`): ``cos(beta)``,
    ``sin(beta)``, ``1 + kappa`` and ``1 + rho`` (numbers, arrays or CasADi symbols)."""

    cos_heading: Scalar
    sin_heading: Scalar
    dvl: Scalar
    range: Scalar


def corrected(dx: Scalar, dy: Scalar, c: Corrections) -> tuple[Scalar, Scalar]:
    """A measured dead-reckoned displacement corrected by the parameters, ``(1 + kappa) R(beta) (dx, dy)``
    (eq. 2's ``Gamma(u)`` with the compass bias and DVL scale undone)."""
    return c.dvl * (c.cos_heading * dx - c.sin_heading * dy), c.dvl * (c.sin_heading * dx + c.cos_heading * dy)


def receiver_node(previous: Any, node: Any, step: Any, fraction: Scalar) -> Any:
    """The node position the range model takes for a ping received ``fraction`` ``alpha`` of
    the way through the step ``x_{k-1} -> x_k``: ``x_k - (1 - alpha) w_k``, the node less the share
    of the step's process noise ``w_k = x_k - x_{k-1} - g`` (eq. 2, ``g`` the corrected
    displacement) that is not yet travelled at reception. With the slot's ``offset`` (the
    dead-reckoned rest of the step) it places the slave at reception on the estimated path:
    ``(1 - alpha) (x_{k-1} + g - o) + alpha (x_k - o)``; for a straight, constant-speed step
    (``o = (1 - alpha) g``) that is the interpolation ``(1 - alpha) x_{k-1} + alpha x_k``, exact in the
    paper preset. ``alpha = 1`` gives the node itself. Arrays of 2 (numbers or CasADi symbols)."""
    return np.asarray(node) - (1.0 - fraction) * (np.asarray(node) - np.asarray(previous) - np.asarray(step))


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


def slot_offset(m: dict, c: Corrections | None) -> tuple[Scalar, Scalar]:
    """A slot's offset, corrected by the parameters ``c`` if they are estimated."""
    return (m["offset_x"], m["offset_y"]) if c is None else corrected(m["offset_x"], m["offset_y"], c)


def slot_anchor(m: dict, drift: tuple[Scalar, Scalar] | None) -> tuple[Scalar, Scalar]:
    """Where a slot's ping was sent from: the broadcast ``anchor``, less the master's navigation
    error ``d s`` if its drift ``d`` is estimated (``s``: the slot's ``travelled``)."""
    if drift is None:
        return m["anchor_x"], m["anchor_y"]
    return m["anchor_x"] - m["travelled"] * drift[0], m["anchor_y"] - m["travelled"] * drift[1]


def range_residual(
    x: Scalar, y: Scalar, m: dict, model: str, c: Corrections | None = None, drift: tuple[Scalar, Scalar] | None = None
) -> Scalar:
    """Normalized residual ``(h(x) - z) / sigma`` of one range slot: the one definition of the
    range model, which the MHE problem differentiates symbolically (:func:`slot_residuals` is its
    compiled value and gradient).

    ``m`` maps the slot's fields (see :class:`estimators.measurements.Ranges`) to arrays or
    symbols. ``model`` is ``"range"`` (one-way-travel-time slant range, known depths: ``h = (1 +
    rho) sqrt(q)``) or ``"squared"`` (the paper's squared range, eq. 5, ``h = (1 + rho)^2 q``
    against ``z^2`` with ``sigma_{r^2} = 2 z sigma_r``). ``c``: the bias parameters, if estimated;
    ``drift``: the slot's master's drift ``d``, if estimated (:func:`slot_anchor`).
    """
    q = squared_slant_range(x, y, *slot_anchor(m, drift), m["depth_difference"], *slot_offset(m, c))
    z, sigma = m["range"], m["sigma"]
    scale = 1.0 if c is None else c.range
    if model == "range":
        return (scale * q**0.5 - z) / sigma
    return (scale * scale * q - z * z) / (2.0 * z * sigma)


_corrected, _reception_offset = njit(corrected), njit(reception_offset)  # the same definitions, compiled


@njit(cache=True)
def slot_residuals(state, index, drift, ranges, j, squared):
    """Value and gradient of :func:`range_residual` for slot ``j`` of every row, compiled.

    ``state``: ``(B, 2 + P)`` positions and parameters; ``index``: the positions of ``heading``,
    ``dvl_scale``, ``range_scale`` in ``theta`` (``-1``: not estimated); ``drift``: the position of
    the slot's master's ``drift_x`` in ``theta`` (``drift_y`` follows; ``-1``: not estimated);
    ``ranges``: the slot fields as ``(range, sigma, anchor, depth_difference, offset, travelled)``.
    Returns ``r (B,)`` and the gradient ``a = dr/dstate (B, 2 + P)`` (eq. 7 over ``sigma``, and
    the parameters' columns). A slot at its anchor (undefined gradient) gets a NaN residual, so
    that it is skipped.
    """
    batch, n = state.shape
    r, grad = np.empty(batch), np.zeros((batch, n))
    for b in range(batch):
        r[b] = slot_residual_row(state[b], index, drift, ranges, b, j, squared, grad[b])
    return r, grad


@njit(cache=True)
def slot_residual_row(state, index, drift, ranges, b, j, squared, grad):
    """:func:`slot_residuals` of row ``b`` at ``state`` ``(2 + P,)``: returns ``r`` and writes
    ``dr/dstate`` into ``grad`` ``(2 + P,)`` (zeros where ``r`` is NaN)."""
    z, sigma, anchor, depth_difference, offset, travelled = ranges
    i_heading, i_dvl, i_range = index
    for i in range(len(grad)):
        grad[i] = 0.0
    beta = state[2 + i_heading] if i_heading >= 0 else 0.0
    dvl = 1.0 + state[2 + i_dvl] if i_dvl >= 0 else 1.0
    scale = 1.0 + state[2 + i_range] if i_range >= 0 else 1.0
    cos, sin = np.cos(beta), np.sin(beta)
    ox, oy = offset[b, j, 0], offset[b, j, 1]
    cx, cy = _corrected(ox, oy, Corrections(cos, sin, dvl, scale))
    ax, ay, s = anchor[b, j, 0], anchor[b, j, 1], travelled[b, j]
    if drift >= 0:  # the ping was sent from a - d s (slot_anchor)
        ax, ay = ax - s * state[2 + drift], ay - s * state[3 + drift]
    ex, ey = _reception_offset(state[0], state[1], ax, ay, cx, cy)
    q = ex * ex + ey * ey + depth_difference[b, j] ** 2
    zb, sb = z[b, j], sigma[b, j]
    if squared:
        r = (scale * scale * q - zb * zb) / (2.0 * zb * sb)
        w, d_scale = scale * scale / (zb * sb), scale * q / (zb * sb)
    else:
        h = np.sqrt(q)
        if h == 0.0:
            return np.nan
        r = (scale * h - zb) / sb
        w, d_scale = scale / (h * sb), h / sb
    grad[0], grad[1] = w * ex, w * ey
    # d(ex, ey) / d(beta) = -dvl R'(beta) o and d / d(kappa) = -R(beta) o
    if i_heading >= 0:
        grad[2 + i_heading] = w * dvl * (ex * (sin * ox + cos * oy) - ey * (cos * ox - sin * oy))
    if i_dvl >= 0:
        grad[2 + i_dvl] = -w * (ex * (cos * ox - sin * oy) + ey * (sin * ox + cos * oy))
    if i_range >= 0:
        grad[2 + i_range] = d_scale
    if drift >= 0:  # d(ex, ey) / d(d) = s I
        grad[2 + drift], grad[3 + drift] = w * ex * s, w * ey * s
    return r
