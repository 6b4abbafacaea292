"""Extended Kalman filter of the paper, eq. (9)-(17), batched over vehicles."""

from __future__ import annotations

import numpy as np
from numba import njit

from estimators.measurements import Fixes, Motion, Ranges, check_covariance, finite_array

RANGE_MODELS = ("range", "squared")


def check_range_model(model: str) -> str:
    if model not in RANGE_MODELS:
        raise ValueError(f"range_model: must be one of {RANGE_MODELS}, got {model!r}")
    return model


@njit(cache=True)
def slot_residual(
    x: float,
    y: float,
    z: float,
    sigma: float,
    anchor_x: float,
    anchor_y: float,
    depth_difference: float,
    offset_x: float,
    offset_y: float,
    squared: bool,
) -> tuple[float, float, float]:
    """Normalized residual ``r = (h(x) - z) / sigma`` of one range slot at ``(x, y)`` and its
    gradient ``a = H / sigma`` (eq. 5, 7), as :func:`estimators.models.range_residual` computes
    them for the MHE; returns ``(r, a_x, a_y)``. A compiled copy of that model: the model function
    also builds CasADi expressions, and numba's cache does not follow calls into other files
    (``tests/test_models.py`` checks that the two agree)."""
    ex, ey = x - offset_x - anchor_x, y - offset_y - anchor_y  # models.reception_offset
    q = ex * ex + ey * ey + depth_difference * depth_difference
    if squared:
        scale = 2.0 / (2.0 * z * sigma)
        return (q - z * z) / (2.0 * z * sigma), ex * scale, ey * scale
    h = np.sqrt(q)
    if h == 0.0:  # at the anchor the gradient is undefined: a NaN residual, so the slot is skipped
        return np.nan, 0.0, 0.0
    scale = 1.0 / (h * sigma)
    return (h - z) / sigma, ex * scale, ey * scale


def predict(mean: np.ndarray, cov: np.ndarray, motion: Motion) -> tuple[np.ndarray, np.ndarray]:
    """Prediction eq. (9)-(10): ``F_x = I`` for the position state, ``F_u Q F_u^T`` in ``motion``."""
    return mean + motion.displacement, cov + motion.covariance


@njit(cache=True)
def _slot_gains(mean, cov, j, z, sigma, anchor, depth_difference, offset, mask, squared, gate):
    """Kalman gain of slot ``j`` of every row (a normalized scalar measurement, unit variance), eq. (13)-(17).

    A heard slot is used unless its normalized innovation squared ``r^2 / S`` exceeds ``gate``.
    Returns the updated mean, ``I - K H`` and ``K K^T`` (identity and zero where unused) and ``used``.
    """
    batch = mean.shape[0]
    mean, used = mean.copy(), np.zeros(batch, dtype=np.bool_)
    i_kh, gain_outer = np.zeros((batch, 2, 2)), np.zeros((batch, 2, 2))
    for b in range(batch):
        i_kh[b, 0, 0] = i_kh[b, 1, 1] = 1.0
        if not mask[b, j]:
            continue
        r, a0, a1 = slot_residual(
            mean[b, 0],
            mean[b, 1],
            z[b, j],
            sigma[b, j],
            anchor[b, j, 0],
            anchor[b, j, 1],
            depth_difference[b, j],
            offset[b, j, 0],
            offset[b, j, 1],
            squared,
        )
        pa0 = cov[b, 0, 0] * a0 + cov[b, 0, 1] * a1
        pa1 = cov[b, 1, 0] * a0 + cov[b, 1, 1] * a1
        s = a0 * pa0 + a1 * pa1 + 1.0  # eq. (15), R = 1 after normalization
        if not r * r <= gate * s:
            continue
        g0, g1 = pa0 / s, pa1 / s  # eq. (16)
        mean[b, 0] -= g0 * r  # eq. (17): K (z - h) with z - h = -r sigma
        mean[b, 1] -= g1 * r
        i_kh[b, 0, 0], i_kh[b, 0, 1] = 1.0 - g0 * a0, -(g0 * a1)
        i_kh[b, 1, 0], i_kh[b, 1, 1] = -(g1 * a0), 1.0 - g1 * a1
        gain_outer[b, 0, 0], gain_outer[b, 0, 1] = g0 * g0, g0 * g1
        gain_outer[b, 1, 0], gain_outer[b, 1, 1] = g1 * g0, g1 * g1
        used[b] = True
    return mean, i_kh, gain_outer, used


def update_ranges(
    mean: np.ndarray,
    cov: np.ndarray,
    ranges: Ranges,
    model: str = "range",
    gate: float | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sequential EKF update with each heard range slot, eq. (13)-(17), in Joseph form.

    A slot whose normalized innovation squared exceeds ``gate`` (a chi-square quantile with one
    degree of freedom, e.g. 9 for 3 sigma) is rejected as an outlier.

    Returns the updated mean and covariance and the ``(B, J)`` mask of slots actually used.
    """
    mean, cov = np.asarray(mean, dtype=float), np.asarray(cov, dtype=float)
    if mean.shape != (ranges.batch, 2) or cov.shape != (ranges.batch, 2, 2):
        raise ValueError(
            f"mean, cov: expected shapes {(ranges.batch, 2)} and {(ranges.batch, 2, 2)} (the ranges' batch), "
            f"got {mean.shape} and {cov.shape}"
        )
    squared, gate = model == "squared", np.inf if gate is None else float(gate)
    used = np.zeros_like(ranges.mask)
    for j in range(ranges.slots):
        mean, i_kh, gain_outer, used[:, j] = _slot_gains(
            mean, cov, j, ranges.range, ranges.sigma, ranges.anchor, ranges.depth_difference, ranges.offset,
            ranges.mask, squared, gate,
        )  # fmt: skip
        # numpy's matmul (BLAS may fuse multiply-adds): plain arithmetic would round differently
        cov = i_kh @ cov @ np.swapaxes(i_kh, 1, 2) + gain_outer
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
