"""Extended Kalman filter of the paper, eq. (9)-(17), batched over vehicles."""

from __future__ import annotations

import numpy as np

from estimators.measurements import Fixes, Motion, Ranges, check_covariance, finite_array
from estimators.models import range_residual, reception_offset

RANGE_MODELS = ("range", "squared")


def check_range_model(model: str) -> str:
    if model not in RANGE_MODELS:
        raise ValueError(f"range_model: must be one of {RANGE_MODELS}, got {model!r}")
    return model


def normalized_range_residual(
    position: np.ndarray, slot: dict[str, np.ndarray], model: str
) -> tuple[np.ndarray, np.ndarray]:
    """Residual ``(h(x) - z) / sigma`` of one range slot and its gradient in ``x``, eq. (7).

    Returns ``(r, a)`` with shapes ``(B,)`` and ``(B, 2)``: the measurement Jacobian ``H`` divided
    by the slot's standard deviation.
    """
    x, y = position[:, 0], position[:, 1]
    r = range_residual(x, y, slot, model)
    ex, ey = reception_offset(x, y, slot["anchor_x"], slot["anchor_y"], slot["offset_x"], slot["offset_y"])
    if model == "range":
        h = np.sqrt(ex * ex + ey * ey + slot["depth_difference"] ** 2)
        scale = 1.0 / (h * slot["sigma"])
    else:
        scale = 2.0 / (2.0 * slot["range"] * slot["sigma"])
    return r, np.stack([ex * scale, ey * scale], -1)


def predict(mean: np.ndarray, cov: np.ndarray, motion: Motion) -> tuple[np.ndarray, np.ndarray]:
    """Prediction eq. (9)-(10): ``F_x = I`` for the position state, ``F_u Q F_u^T`` in ``motion``."""
    return mean + motion.displacement, cov + motion.covariance


def _scalar_update(mean, cov, r, a, mask, gate):
    """Joseph-form update with one normalized scalar measurement (unit variance), eq. (13)-(17).

    Returns the new mean and covariance and where the measurement was used: heard (``mask``)
    and, with a ``gate``, its normalized innovation squared ``r^2 / S`` at most ``gate``.
    """
    pa = np.einsum("bij,bj->bi", cov, a)
    s = np.einsum("bi,bi->b", a, pa) + 1.0  # eq. (15), R = 1 after normalization
    use = mask if gate is None else mask & (r * r <= gate * s)
    gain = np.where(use[:, None], pa / s[:, None], 0.0)  # eq. (16)
    mean = mean - gain * r[:, None]  # eq. (17): K (z - h) with z - h = -r sigma
    i_ka = np.eye(2) - gain[:, :, None] * a[:, None, :]
    cov = i_ka @ cov @ np.swapaxes(i_ka, 1, 2) + gain[:, :, None] * gain[:, None, :]
    return mean, cov, use


def update_ranges(
    mean: np.ndarray,
    cov: np.ndarray,
    ranges: Ranges,
    model: str = "range",
    gate: float | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sequential EKF update with each heard range slot, eq. (13)-(17).

    A slot whose normalized innovation squared exceeds ``gate`` (a chi-square quantile with one
    degree of freedom, e.g. 9 for 3 sigma) is rejected as an outlier.

    Returns the updated mean and covariance and the ``(B, J)`` mask of slots actually used.
    """
    used = np.zeros_like(ranges.mask)
    for j in range(ranges.slots):
        r, a = normalized_range_residual(mean, ranges.slot(j), model)
        mean, cov, used[:, j] = _scalar_update(mean, cov, r, a, ranges.mask[:, j], gate)
    return mean, cov, used


def update_fixes(mean: np.ndarray, cov: np.ndarray, fixes: Fixes) -> tuple[np.ndarray, np.ndarray]:
    """Kalman update with direct position fixes (``H = I``), eq. (13)-(17)."""
    s = cov + fixes.covariance
    gain = cov @ np.linalg.inv(s)
    gain = np.where(fixes.mask[:, None, None], gain, 0.0)
    new_mean = mean + np.einsum("bij,bj->bi", gain, fixes.position - mean)
    i_k = np.eye(2) - gain
    new_cov = i_k @ cov @ np.swapaxes(i_k, 1, 2) + gain @ fixes.covariance @ np.swapaxes(gain, 1, 2)
    return new_mean, new_cov


def check_prior(mean, cov) -> tuple[np.ndarray, np.ndarray]:
    """Validate an initial ``(B, 2)`` mean and ``(B, 2, 2)`` positive definite covariance."""
    mean = finite_array("mean", mean, (None, 2))
    cov = finite_array("cov", cov, (mean.shape[0], 2, 2))
    check_covariance("cov", cov, definite=True)
    return mean.copy(), cov.copy()


def check_batch(name: str, batch: int, expected: int) -> None:
    if batch != expected:
        raise ValueError(f"{name}: batch size {batch} does not match the estimator's {expected}")


class ExtendedKalmanFilter:
    """Batched EKF for slave positions from dead reckoning and acoustic ranges, eq. (9)-(17).

    Parameters:
        mean: ``(B, 2)`` m, initial position estimates.
        cov: ``(B, 2, 2)`` m^2, initial covariances, positive definite.
        range_model: ``"range"`` (slant range) or ``"squared"`` (eq. 5).
        gate: optional chi-square gate on the normalized innovation (1 dof).

    Attributes:
        mean: ``(B, 2)`` current estimate ``X_k`` (eq. 17).
        cov: ``(B, 2, 2)`` current covariance ``P_k`` (eq. 13).
        used: ``(B, J)`` mask of the range slots the last update accepted.
    """

    def __init__(self, mean, cov, *, range_model: str = "range", gate: float | None = None) -> None:
        self.range_model = check_range_model(range_model)
        if gate is not None and not gate > 0:
            raise ValueError(f"gate: must be > 0 or None, got {gate}")
        self.gate = gate
        self.mean, self.cov = check_prior(mean, cov)
        self.used: np.ndarray | None = None

    @property
    def batch(self) -> int:
        return self.mean.shape[0]

    def step(self, motion: Motion, ranges: Ranges | None = None, fixes: Fixes | None = None) -> np.ndarray:
        """Predict with ``motion``, update with ``ranges`` and ``fixes``; return the new mean."""
        check_batch("motion", motion.batch, self.batch)
        for name, data in (("ranges", ranges), ("fixes", fixes)):
            if data is not None:
                check_batch(name, data.batch, self.batch)
        mean, cov = predict(self.mean, self.cov, motion)
        used = self.used
        if ranges is not None:
            mean, cov, used = update_ranges(mean, cov, ranges, self.range_model, self.gate)
        if fixes is not None:
            mean, cov = update_fixes(mean, cov, fixes)
        self.mean, self.cov, self.used = mean, cov, used
        return mean
