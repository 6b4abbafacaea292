"""Extended Kalman filter of the paper, eq. (9)-(17), batched over vehicles."""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np
from numba import njit
from scipy.stats import chi2

from estimators.biases import NO_BIASES, BiasModel
from estimators.measurements import Fixes, Motion, Ranges, check_covariance, finite_array, is_count
from estimators.models import Corrections, corrected, receiver_node, slot_residual_row, slot_residuals

_corrected, _receiver_node = njit(corrected), njit(receiver_node)

RANGE_MODELS = ("range", "squared")


def check_range_model(model: str) -> str:
    if model not in RANGE_MODELS:
        raise ValueError(f"range_model: must be one of {RANGE_MODELS}, got {model!r}")
    return model


def predict(
    mean: np.ndarray, cov: np.ndarray, motion: Motion, biases: BiasModel = NO_BIASES
) -> tuple[np.ndarray, np.ndarray]:
    """Prediction eq. (9)-(10) of positions and parameters ``(B, 2 + P)``.

    ``F_x = I`` for the position state and ``F_u Q F_u^T`` is in ``motion``; with parameters the
    displacement is corrected, ``(1 + kappa) R(beta) Gamma`` (:func:`estimators.models.corrected`),
    ``F`` gains its columns ``d/d(beta, kappa)``, and ``theta`` may random-walk
    (:meth:`BiasModel.walk_cov` per step).
    """
    if not biases.size:
        return mean + motion.displacement, cov + motion.covariance
    new_mean, new_cov, _ = _predict(mean, cov, motion, biases)
    return new_mean, new_cov


def _predict(mean, cov, motion: Motion, biases: BiasModel, theta: np.ndarray | None = None):
    """:func:`predict` and ``F P[:, :2]`` ``(B, n, 2)``, the covariance of the predicted state
    with the previous position (``F`` the state transition Jacobian), with the corrected
    displacement linearized at ``theta`` ``(B, P)`` (default: the mean's):
    ``g(theta) + dg/dtheta (theta_mean - theta)``."""
    point = mean[:, 2:] if theta is None else theta
    step, jac = corrected_motion(point, motion.displacement, biases)
    new_mean = mean.copy()
    new_mean[:, :2] += step
    if theta is not None:
        new_mean[:, :2] += np.einsum("bij,bj->bi", jac, mean[:, 2:] - theta)
    new_cov, cross = np.empty_like(cov), np.empty(cov.shape[:2] + (2,))
    _propagate_rows(np.ascontiguousarray(cov, float), jac, motion.covariance, biases.walk_cov(), new_cov, cross)
    return new_mean, new_cov, cross


@njit(cache=True)
def _propagate_rows(cov, jac, motion_cov, walk_cov, new_cov, cross):
    """Eq. (10) per row, ``F P F^T + diag(F_u Q F_u^T, W)`` with ``F = [[I, J], [0, I]]`` (``J``
    ``(B, 2, P)``, the displacement's Jacobian in ``theta``), into ``new_cov``; and ``F P[:, :2]``
    into ``cross``."""
    batch, n = cov.shape[:2]
    fp = np.empty((n, n))
    for b in range(batch):
        for i in range(n):
            for k in range(n):
                v = cov[b, i, k]
                if i < 2:
                    for j in range(n - 2):
                        v += jac[b, i, j] * cov[b, 2 + j, k]
                fp[i, k] = v
        for i in range(n):
            for k in range(n):
                v = fp[i, k]
                if k < 2:
                    cross[b, i, k] = v
                    for j in range(n - 2):
                        v += fp[i, 2 + j] * jac[b, k, j]
                    if i < 2:
                        v += motion_cov[b, i, k]
                elif i >= 2:
                    v += walk_cov[i - 2, k - 2]
                new_cov[b, i, k] = v


def corrected_motion(theta: np.ndarray, displacement: np.ndarray, biases: BiasModel) -> tuple[np.ndarray, np.ndarray]:
    """The corrected displacement ``g = (1 + kappa) R(beta) Gamma`` ``(B, 2)`` at the parameters
    ``theta`` ``(B, P)`` and its Jacobian in ``theta`` ``(B, 2, P)`` (zero for ``rho``)."""
    i_heading, i_dvl, _ = biases.index
    beta = theta[:, i_heading] if i_heading >= 0 else np.zeros(len(theta))
    dvl = 1.0 + theta[:, i_dvl] if i_dvl >= 0 else np.ones(len(theta))
    gx, gy = corrected(displacement[:, 0], displacement[:, 1], Corrections(np.cos(beta), np.sin(beta), dvl, 1.0))
    jac = np.zeros((len(theta), 2, biases.size))
    if i_heading >= 0:
        jac[:, 0, i_heading], jac[:, 1, i_heading] = -gy, gx  # d R(beta) / d beta = R(beta + pi / 2)
    if i_dvl >= 0:
        jac[:, 0, i_dvl], jac[:, 1, i_dvl] = gx / dvl, gy / dvl
    return np.stack([gx, gy], -1), jac


@njit(cache=True)
def _update_rows(mean, cov, r, a, mask, gate, readmit, nis, inflation):
    """Scalar Kalman update of every row with a normalized residual ``r (B,)`` and gradient
    ``a (B, n)`` (unit variance), eq. (13)-(17) in Joseph form, in place.

    A heard slot (``mask``) is used unless its normalized innovation squared ``r^2 / S`` exceeds
    ``gate`` or is undefined (NaN); where ``readmit`` it is used after inflating the position
    variance (:func:`_update_row`). Writes ``nis (B,)`` (NaN where not heard), adds the inflation
    to ``inflation (B,)`` and returns ``used``.
    """
    batch, n = mean.shape
    used = np.zeros(batch, dtype=np.bool_)
    scratch = np.empty(n), np.empty(n), np.empty((n, n)), np.empty((n, n))
    for b in range(batch):
        nis[b] = np.nan
        if mask[b]:
            nis[b], used[b], added = _update_row(mean[b], cov[b], r[b], a[b], gate, readmit[b], -1, scratch)
            inflation[b] += added
    return used


@njit(cache=True)
def _update_row(mean, cov, r, a, gate, readmit, delayed, scratch):
    """:func:`_update_rows` of one row ``mean (n,)``, ``cov (n, n)``: returns ``(nis, used,
    inflation)``.

    A range over the gate is re-admitted where ``readmit``: the vehicle's position gains a common
    offset of isotropic variance ``q``, on ``mean[:2]`` and, if ``delayed >= 0``, on the delayed
    previous position ``mean[delayed:delayed + 2]`` too (so it was there before the step), that
    brings the innovation to the gate, ``r^2 / (S + q |a_xy|^2) = gate`` with ``a_xy`` the
    gradient in the offset; then the range is used. ``q`` is returned as ``inflation`` (0 if none)."""
    pa, gain, ikh, tmp = scratch
    n = len(mean)
    for i in range(n):
        pa[i] = 0.0
        for k in range(n):
            pa[i] += cov[i, k] * a[k]
    s = 1.0  # eq. (15), R = 1 after normalization
    for i in range(n):
        s += a[i] * pa[i]
    nis, q = r * r / s, 0.0
    if not nis <= gate:
        copies = 2 if delayed >= 0 else 1  # x_k, and x_{k-1} at ``delayed``
        offset = np.zeros(2)
        for axis in range(2):
            for u in range(copies):
                offset[axis] += a[axis + u * delayed]
        along = offset[0] * offset[0] + offset[1] * offset[1]
        if not (readmit and np.isfinite(nis) and along > 0.0):
            return nis, False, 0.0
        q = (r * r / gate - s) / along
        for axis in range(2):
            for u in range(copies):
                pa[axis + u * delayed] += q * offset[axis]
                for v in range(copies):
                    cov[axis + u * delayed, axis + v * delayed] += q
        s = r * r / gate
    for i in range(n):
        gain[i] = pa[i] / s  # eq. (16)
        mean[i] -= gain[i] * r  # eq. (17): K (z - h) with z - h = -r sigma
    for i in range(n):
        for k in range(n):
            ikh[i, k] = (1.0 if i == k else 0.0) - gain[i] * a[k]
    for i in range(n):  # eq. (13), Joseph form: (I - K H) P (I - K H)^T + K K^T
        for k in range(n):
            tmp[i, k] = 0.0
            for m in range(n):
                tmp[i, k] += ikh[i, m] * cov[m, k]
    for i in range(n):
        for k in range(i + 1):
            v = gain[i] * gain[k]
            for m in range(n):
                v += tmp[i, m] * ikh[k, m]
            cov[i, k] = cov[k, i] = v
    return nis, True, q


@njit(cache=True)
def _delayed_rows(
    joint_mean, joint_cov, linearization, displacement, ranges, fraction, mask, index, drift, gate, readmit, squared
):
    """The slot loop of :func:`predict_update` on the joint ``(x_k, theta, x_{k-1})``
    ``(B, n + 2)``, in place; ``linearization`` ``(B, n + 2)`` in the same order, or an empty
    array (linearize at the current joint mean); ``drift`` ``(J,)``, each slot's drift column
    (:meth:`BiasModel.drift_columns`). Returns ``used``, ``nis``, the reception states
    ``(B, J, n)`` (:class:`FilterUpdate`) and the inflation ``(B,)`` of ``x_{k-1}`` and ``x_k``
    (:func:`_update_row`)."""
    batch, m = joint_mean.shape
    n, slots = m - 2, fraction.shape[1]
    i_heading, i_dvl, _ = index
    used, nis = np.zeros((batch, slots), dtype=np.bool_), np.full((batch, slots), np.nan)
    reception = np.full((batch, slots, n), np.nan)
    inflation = np.zeros(batch)
    scratch = np.empty(m), np.empty(m), np.empty((m, m)), np.empty((m, m))
    point, receiver, a, grad = np.empty(m), np.empty(n), np.empty(n), np.empty(m)
    for j in range(slots):
        for b in range(batch):
            if not mask[b, j]:
                continue
            for i in range(m):
                point[i] = linearization[b, i] if len(linearization) else joint_mean[b, i]
            beta = point[2 + i_heading] if i_heading >= 0 else 0.0
            dvl = 1.0 + point[2 + i_dvl] if i_dvl >= 0 else 1.0
            c = Corrections(np.cos(beta), np.sin(beta), dvl, 1.0)
            gx, gy = _corrected(displacement[b, 0], displacement[b, 1], c)
            share = 1.0 - fraction[b, j]
            receiver[:2] = _receiver_node(point[n:], point[:2], np.array([gx, gy]), fraction[b, j])
            receiver[2:] = point[2:n]
            r = slot_residual_row(receiver, index, drift[j], ranges, b, j, squared, a)
            grad[0], grad[1], grad[n], grad[n + 1] = (1 - share) * a[0], (1 - share) * a[1], share * a[0], share * a[1]
            for i in range(2, n):
                grad[i] = a[i]
            if i_heading >= 0:  # through g: dg/dbeta = (-gy, gx)
                grad[2 + i_heading] += share * (-a[0] * gy + a[1] * gx)
            if i_dvl >= 0:  # dg/dkappa = g / (1 + kappa)
                grad[2 + i_dvl] += share * (a[0] * gx + a[1] * gy) / dvl
            if len(linearization):
                for i in range(m):
                    r += grad[i] * (joint_mean[b, i] - point[i])
            reception[b, j] = receiver
            nis[b, j], used[b, j], added = _update_row(
                joint_mean[b], joint_cov[b], r, grad, gate, readmit[b, j], n, scratch
            )
            inflation[b] += added
    return used, nis, reception, inflation


class FilterUpdate(NamedTuple):
    """A filter update: ``mean`` ``(B, n)``, ``cov`` ``(B, n, n)``, the ``(B, J)`` mask of range
    slots ``used``, their normalized innovations squared ``nis`` (NIS; before any re-admission's
    inflation), the ``reception`` states ``(B, J, n)`` at which each slot's range model was
    evaluated (the slave's position at reception and the parameters, at the linearization point;
    NaN where nothing was heard), and the position variance ``inflation`` ``(B,)`` m^2 that
    re-admitted ranges added (see :func:`update_ranges`)."""

    mean: np.ndarray
    cov: np.ndarray
    used: np.ndarray
    nis: np.ndarray
    reception: np.ndarray
    inflation: np.ndarray


def update_ranges(
    mean: np.ndarray,
    cov: np.ndarray,
    ranges: Ranges,
    model: str = "range",
    gate: float | None = None,
    biases: BiasModel = NO_BIASES,
    linearization: np.ndarray | None = None,
    readmit: np.ndarray | None = None,
) -> FilterUpdate:
    """Sequential EKF update with each heard range slot, eq. (13)-(17), in Joseph form.

    ``mean`` ``(B, 2 + P)`` and ``cov`` hold positions and the parameters of ``biases``. A slot
    whose normalized innovation squared exceeds ``gate`` (a chi-square quantile with one degree
    of freedom, e.g. 9 for 3 sigma) is rejected as an outlier, unless ``readmit`` ``(B, J)``
    marks it: then the position covariance gains the isotropic variance that brings the
    innovation to the gate, and the range is used (a filter whose own error has outgrown its
    covariance, shown by a run of rejections, takes the ranges back; :class:`RejectionRuns`). The
    range model is linearized at the current mean, or at ``linearization`` ``(B, 2 + P)`` when
    given (a better estimate of the same state, as in an iterated EKF): ``h(x) ~ h(x_l) + H (x - x_l)``.
    """
    mean, cov = np.array(mean, dtype=float), np.array(cov, dtype=float)
    n = 2 + biases.size
    if mean.shape != (ranges.batch, n) or cov.shape != (ranges.batch, n, n):
        raise ValueError(
            f"mean, cov: expected shapes {(ranges.batch, n)} and {(ranges.batch, n, n)} (the ranges' batch), "
            f"got {mean.shape} and {cov.shape}"
        )
    squared, gate, readmit = model == "squared", gate_threshold(gate), readmit_mask(readmit, ranges)
    used, nis, inflation = np.zeros_like(ranges.mask), np.empty(ranges.mask.shape), np.zeros(ranges.batch)
    reception = np.full(ranges.mask.shape + (n,), np.nan)
    fields, drift = slot_fields(ranges), biases.drift_columns(ranges.slots)
    column = np.empty(ranges.batch)
    for j in range(ranges.slots):
        point = mean if linearization is None else linearization
        r, a = slot_residuals(point, biases.index, drift[j], fields, j, squared)
        if linearization is not None:
            r = r + np.einsum("bi,bi->b", a, mean - linearization)
        heard = ranges.mask[:, j]
        reception[heard, j] = point[heard]
        used[:, j] = _update_rows(mean, cov, r, a, heard, gate, readmit[:, j], column, inflation)
        nis[:, j] = column
    return FilterUpdate(mean, cov, used, nis, reception, inflation)


def gate_threshold(gate: float | None) -> float:
    """The kernels' gate: ``inf`` for none."""
    return np.inf if gate is None else float(gate)


def readmit_mask(readmit: np.ndarray | None, ranges: Ranges) -> np.ndarray:
    """``(B, J)`` bool: ``readmit``, or nowhere."""
    if readmit is None:
        return np.zeros(ranges.mask.shape, dtype=bool)
    return np.ascontiguousarray(np.broadcast_to(readmit, ranges.mask.shape), dtype=bool)


def predict_update(
    mean: np.ndarray,
    cov: np.ndarray,
    motion: Motion,
    ranges: Ranges,
    model: str = "range",
    gate: float | None = None,
    biases: BiasModel = NO_BIASES,
    floor: float = 0.0,
    linearization: tuple[np.ndarray, np.ndarray] | None = None,
    readmit: np.ndarray | None = None,
) -> FilterUpdate:
    """One filter step, eq. (9)-(17): predict ``(x, theta)`` ``(B, 2 + P)`` with ``motion`` (and
    ``floor`` m^2 added to the position covariance), then update with the ranges received during
    the step, gated (and re-admitted) as in :func:`update_ranges`.

    A range received a ``fraction`` ``alpha < 1`` into the step measures the slave at reception,
    :func:`estimators.models.receiver_node`, a function of ``x_{k-1}`` as well as ``x_k``: the
    previous position is kept as a delayed state through the update and marginalized out after
    it, which is exact for a linear model (the information form is :mod:`estimators.pcrlb`'s eq.
    A4). At ``alpha = 1`` that is the plain update at the node (:func:`update_ranges`). A
    re-admission's inflation is then a common offset of ``x_{k-1}`` and ``x_k``, as if the previous
    position had been that much less certain.

    ``linearization``: ``(previous (B, 2), current (B, 2 + P))``, the points at which to linearize
    the range model and, at ``current``'s parameters, the motion (default: the current mean, as
    an EKF does). Returns the update of ``(x_k, theta)`` (:class:`FilterUpdate`).
    """
    theta = None if linearization is None else linearization[1][:, 2:]
    prediction = _predict(mean, cov, motion, biases, theta)
    prediction[1][:, :2, :2] += floor * np.eye(2)
    return update_predicted(mean, cov, prediction, motion, ranges, model, gate, biases, linearization, readmit)


def update_predicted(
    mean: np.ndarray,
    cov: np.ndarray,
    prediction: tuple[np.ndarray, np.ndarray, np.ndarray],
    motion: Motion,
    ranges: Ranges,
    model: str = "range",
    gate: float | None = None,
    biases: BiasModel = NO_BIASES,
    linearization: tuple[np.ndarray, np.ndarray] | None = None,
    readmit: np.ndarray | None = None,
) -> FilterUpdate:
    """:func:`predict_update`'s update, given the previous ``mean``, ``cov`` and their
    ``prediction`` (``_predict``'s mean, covariance and cross covariance with the previous position)."""
    prior_mean, prior_cov, cross = prediction
    heard = ranges.mask & (ranges.fraction < 1.0)
    if not heard.any():
        point = None if linearization is None else linearization[1]
        return update_ranges(prior_mean, prior_cov, ranges, model, gate, biases, point, readmit)
    n = mean.shape[1]
    joint_mean = np.concatenate([prior_mean, mean[:, :2]], 1)  # (x_k, theta, x_{k-1})
    joint_cov = np.empty((len(mean), n + 2, n + 2))
    joint_cov[:, :n, :n], joint_cov[:, n:, n:] = prior_cov, cov[:, :2, :2]
    joint_cov[:, :n, n:] = cross
    joint_cov[:, n:, :n] = np.swapaxes(joint_cov[:, :n, n:], 1, 2)
    point = np.empty((0, n + 2)) if linearization is None else np.concatenate(linearization[::-1], 1)
    used, nis, reception, inflation = _delayed_rows(
        joint_mean, joint_cov, point, motion.displacement, slot_fields(ranges), ranges.fraction, ranges.mask,
        biases.index, biases.drift_columns(ranges.slots), gate_threshold(gate), readmit_mask(readmit, ranges),
        model == "squared",
    )  # fmt: skip
    return FilterUpdate(joint_mean[:, :n], np.ascontiguousarray(joint_cov[:, :n, :n]), used, nis, reception, inflation)


def _receiver(previous, current, motion: Motion, alpha, biases: BiasModel):
    """``(B, 2 + P)``: :func:`estimators.models.receiver_node` of ``previous`` ``(B, 2)`` and
    ``current`` ``(B, 2 + P)`` for receptions at ``alpha`` ``(B, 1)``, with ``current``'s
    parameters; and ``dg/dtheta`` ``(B, 2, P)`` of the step's corrected displacement ``g``."""
    g, g_theta = corrected_motion(current[:, 2:], motion.displacement, biases)
    return np.concatenate([receiver_node(previous, current[:, :2], g, alpha), current[:, 2:]], 1), g_theta


def slot_fields(ranges: Ranges) -> tuple:
    """The fields :func:`estimators.models.slot_residuals` takes."""
    return ranges.range, ranges.sigma, ranges.anchor, ranges.depth_difference, ranges.offset, ranges.travelled


def receiver_residuals(
    previous: np.ndarray,
    current: np.ndarray,
    motion: Motion,
    ranges: Ranges,
    model: str = "range",
    biases: BiasModel = NO_BIASES,
) -> np.ndarray:
    """``(B, J)`` normalized residuals ``(h - z) / sigma`` of every slot with the slave at
    ``previous`` ``(B, 2)`` and ``current`` ``(B, 2 + P)`` before and after the step ``motion``."""
    fields, squared, drift = slot_fields(ranges), model == "squared", biases.drift_columns(ranges.slots)
    out = np.empty(ranges.mask.shape)
    for j in range(ranges.slots):
        receiver, _ = _receiver(previous, current, motion, ranges.fraction[:, j, None], biases)
        out[:, j] = slot_residuals(receiver, biases.index, drift[j], fields, j, squared)[0]
    return out


def update_fixes(mean: np.ndarray, cov: np.ndarray, fixes: Fixes) -> tuple[np.ndarray, np.ndarray]:
    """Kalman update with direct position fixes (``H = [I, 0]``), eq. (13)-(17); ``mean`` ``(B, n)``."""
    pht = cov[:, :, :2]
    gain = pht @ np.linalg.inv(cov[:, :2, :2] + fixes.covariance)
    gain = np.where(fixes.mask[:, None, None], gain, 0.0)
    new_mean = mean + np.einsum("bij,bj->bi", gain, fixes.position - mean[:, :2])
    i_kh = np.broadcast_to(np.eye(mean.shape[1]), cov.shape).copy()
    i_kh[:, :, :2] -= gain
    new_cov = i_kh @ cov @ np.swapaxes(i_kh, 1, 2) + gain @ fixes.covariance @ np.swapaxes(gain, 1, 2)
    return new_mean, new_cov


def check_prior(mean, cov) -> tuple[np.ndarray, np.ndarray]:
    """Validate an initial ``(B, 2)`` mean and ``(B, 2, 2)`` positive definite covariance."""
    mean = finite_array("mean", mean, (None, 2))
    cov = finite_array("cov", cov, (mean.shape[0], 2, 2))
    check_covariance("cov", cov, definite=True)
    return mean.copy(), cov.copy()


def augmented_prior(mean, cov, biases: BiasModel) -> tuple[np.ndarray, np.ndarray]:
    """The validated position prior joined with the parameters' ``N(0, biases.prior_cov())``
    (independent of the positions): ``(B, 2 + P)`` and ``(B, 2 + P, 2 + P)``."""
    mean, cov = check_prior(mean, cov)
    if not biases.size:
        return mean, cov
    n, b = 2 + biases.size, len(mean)
    state_cov = np.zeros((b, n, n))
    state_cov[:, :2, :2], state_cov[:, 2:, 2:] = cov, biases.prior_cov()
    return np.concatenate([mean, np.zeros((b, biases.size))], 1), state_cov


def check_batch(name: str, batch: int, expected: int) -> None:
    if batch != expected:
        raise ValueError(f"{name}: batch size {batch} does not match the estimator's {expected}")


def check_gate(gate: float | None) -> float | None:
    if gate is not None and not gate > 0:
        raise ValueError(f"gate: must be > 0 or None, got {gate}")
    return gate


AGREEMENT = 0.999  #: the chi-square quantile a run of rejected ranges must pass to be re-admitted
#: a kept slot's fields
SLOT_FIELDS = ("range", "sigma", "anchor_x", "anchor_y", "depth_difference", "offset_x", "offset_y", "travelled")


class RejectionRuns:
    """Runs of gate rejections of each vehicle's range slots (one master's pings each), and when
    one says that the filter, not the ranges, is wrong.

    ``after`` rejected ranges in a row that one common offset of the vehicle's positions
    explains (under the range model, eq. 4, at the filter's reception states; their least-squares
    misfit, :func:`offset_misfit`, passes a chi-square test with ``after - 2`` degrees of freedom
    at :data:`AGREEMENT`) say that the filter's own error has outgrown its covariance, which a
    gate alone would lock out for good: the run's last range is re-admitted
    (:func:`update_ranges`'s ``readmit``). Multipath outliers and interference bursts give
    rejected ranges that disagree with one another. A used range ends a run; a slot not heard
    leaves it as it is.

    Parameters:
        after: the length of an agreeing run, ``>= 3`` (the offset has two components), or
            ``None`` (never re-admit).
        biases, range_model: the filter's (the range model the run is fitted with).
    """

    def __init__(self, after: int | None, biases: BiasModel = NO_BIASES, range_model: str = "range") -> None:
        if after is not None and not (is_count(after) and after >= 3):
            raise ValueError(f"readmit_after: must be an integer >= 3 or None, got {after}")
        self.after, self.biases, self.squared = after, biases, range_model == "squared"
        self.threshold = np.inf if after is None else float(chi2.ppf(AGREEMENT, after - 2))
        self.count = np.zeros((0, 0), dtype=int)  #: ``(B, J)`` rejections in a row
        #: ``(B, J, after - 1, n)`` and ``(B, J, after - 1, 8)``: the latest rejections' reception
        #: states and slot fields (:data:`SLOT_FIELDS`), a ring per slot
        self.states, self.fields = np.zeros((0, 0, 0, 0)), np.zeros((0, 0, 0, len(SLOT_FIELDS)))

    def update(self, step: Callable[[np.ndarray | None], FilterUpdate], ranges: Ranges) -> FilterUpdate:
        """``step(None)``, a filter update with ``ranges``; then, if some rejected range ends an
        agreeing run, ``step(readmit)`` re-admitting those (the other rows come out the same);
        the verdicts recorded."""
        if self.after is None:
            return step(None)
        update = step(None)
        if self.count.shape != ranges.mask.shape:  # a new batch or slot layout: no runs yet
            self.count = np.zeros(ranges.mask.shape, dtype=int)
            self.states = np.zeros(ranges.mask.shape + (self.after - 1, update.reception.shape[-1]))
            self.fields = np.zeros(ranges.mask.shape + (self.after - 1, len(SLOT_FIELDS)))
        again = ranges.mask & ~update.used & (self.count >= self.after - 1)
        if again.any():
            b, j = np.nonzero(again)
            states = np.concatenate([self.states[b, j], update.reception[b, j, None]], 1)
            fields = np.concatenate([self.fields[b, j], kept_fields(ranges, b, j)[:, None]], 1)
            again[b, j] = self._misfit(states, fields, j, ranges.slots) <= self.threshold
            if again.any():
                update = step(again)
        self._record(ranges, update)
        return update

    def _misfit(self, states: np.ndarray, fields: np.ndarray, slots: np.ndarray, layout: int) -> np.ndarray:
        """:func:`offset_misfit` of each run, its slot's master's drift columns (of the ``layout``'s
        slots) with it."""
        drift, misfit = self.biases.drift_columns(layout)[slots], np.empty(len(slots))
        for column in np.unique(drift):
            runs = drift == column
            misfit[runs] = offset_misfit(states[runs], fields[runs], self.biases.index, int(column), self.squared)
        return misfit

    def _record(self, ranges: Ranges, update: FilterUpdate) -> None:
        """Keep the step's rejections in each slot's ring, count them; reset the used slots."""
        b, j = np.nonzero(ranges.mask & ~update.used)
        ring = self.count[b, j] % (self.after - 1)
        self.states[b, j, ring], self.fields[b, j, ring] = update.reception[b, j], kept_fields(ranges, b, j)
        self.count = np.where(ranges.mask, np.where(update.used, 0, self.count + 1), self.count)


def kept_fields(ranges: Ranges, b: np.ndarray, j: np.ndarray) -> np.ndarray:
    """``(R, 8)``: the :data:`SLOT_FIELDS` of the slots ``(b, j)`` (rows, slot indices), only those."""
    r = ranges
    scalars = np.stack([r.range[b, j], r.sigma[b, j]], -1)
    return np.concatenate(
        [scalars, r.anchor[b, j], r.depth_difference[b, j, None], r.offset[b, j], r.travelled[b, j, None]], -1
    )


def offset_misfit(
    states: np.ndarray,
    fields: np.ndarray,
    index: tuple[int, int, int],
    drift: int,
    squared: bool,
    iterations: int = 8,
) -> np.ndarray:
    """``(R,)``: ``min_d sum_k r_k(d)^2``, the least-squares misfit of runs of ``K`` ranges to one
    common offset ``d`` of the reception positions of ``states`` ``(R, K, n)``, the slots' fields
    ``(R, K, 8)`` (:data:`SLOT_FIELDS`), ``r_k`` the normalized residual of the range model
    (:func:`estimators.models.slot_residuals`) with the parameters of ``index`` and ``drift``; by Gauss-Newton
    from ``d = 0``, the least misfit met (a rank-deficient step, pings from one bearing, moves
    ``d`` along it only). A run with an undefined residual (a broken row, a ping at its anchor)
    has misfit ``inf``; none raises."""
    runs, k, n = states.shape
    f = fields.reshape(runs * k, 1, len(SLOT_FIELDS))
    flat = f[..., 0], f[..., 1], f[..., 2:4], f[..., 4], f[..., 5:7], f[..., 7]
    offset, best = np.zeros((runs, 2)), np.full(runs, np.inf)
    for _ in range(iterations):
        shifted = states.copy()
        shifted[..., :2] += offset[:, None]
        r, a = slot_residuals(shifted.reshape(runs * k, n), index, drift, flat, 0, squared)
        r, g = r.reshape(runs, k), a[:, :2].reshape(runs, k, 2)
        defined = np.isfinite(r).all(-1) & np.isfinite(g).all((-1, -2))
        best = np.where(defined, np.fmin(best, (r**2).sum(-1)), best)
        step = np.einsum("rik,rk->ri", np.linalg.pinv(np.where(defined[:, None, None], g, 0.0)), np.nan_to_num(r))
        offset = offset - np.where(defined[:, None], step, 0.0)
    return best


class AugmentedState:
    """Positions and bias parameters of a batch of vehicles, with their joint covariance.

    Attributes:
        state: ``(B, 2 + P)`` positions ``(x, y)`` m then ``theta`` (:mod:`estimators.biases`).
        state_cov: ``(B, 2 + P, 2 + P)`` their covariance, cross terms included.
    """

    state: np.ndarray
    state_cov: np.ndarray

    @property
    def batch(self) -> int:
        return self.state.shape[0]

    @property
    def mean(self) -> np.ndarray:
        """``(B, 2)`` m, the position estimates."""
        return self.state[:, :2]

    @property
    def cov(self) -> np.ndarray:
        """``(B, 2, 2)`` m^2, the position covariances (the parameters marginalized)."""
        return self.state_cov[:, :2, :2]

    @property
    def parameters(self) -> np.ndarray:
        """``(B, P)`` the parameter estimates, in ``biases.names`` order."""
        return self.state[:, 2:]

    @property
    def parameter_cov(self) -> np.ndarray:
        """``(B, P, P)`` their covariance."""
        return self.state_cov[:, 2:, 2:]


class ExtendedKalmanFilter(AugmentedState):
    """Batched EKF for slave positions from dead reckoning and acoustic ranges, eq. (9)-(17).

    With ``biases`` the state is augmented with the constant sensor errors (compass bias, DVL
    scale, range scale) of :class:`estimators.biases.BiasModel`, estimated jointly.

    Parameters:
        mean: ``(B, 2)`` m, initial position estimates.
        cov: ``(B, 2, 2)`` m^2, initial covariances, positive definite.
        range_model: ``"range"`` (slant range) or ``"squared"`` (eq. 5).
        gate: optional chi-square gate on the normalized innovation (1 dof).
        readmit_after: re-admit the last of this many rejected ranges of a slot in a row that
            agree with one another (:class:`RejectionRuns`; default ``None``, never).
        biases: the parameters to estimate and their priors (default: none).

    Attributes:
        state, state_cov, mean, cov, parameters, parameter_cov: see :class:`AugmentedState`.
        used: ``(B, J)`` mask of the range slots the last step accepted (``None`` if it had no ranges).
        nis: ``(B, J)`` their normalized innovations squared (NaN where nothing was heard; ``None``
            if the step had no ranges).
        inflation: ``(B,)`` m^2, the position variance the last step's re-admitted ranges added.
        predicted_cov: ``(B, 2, 2)`` m^2, the last step's predicted position covariance
            ``P_{k+1,k}`` (eq. 10), before its update (eq. 13); the prior's before any step.
    """

    def __init__(
        self,
        mean,
        cov,
        *,
        range_model: str = "range",
        gate: float | None = None,
        readmit_after: int | None = None,
        biases: BiasModel = NO_BIASES,
    ) -> None:
        self.range_model = check_range_model(range_model)
        self.gate, self.biases = check_gate(gate), biases
        self.runs = RejectionRuns(readmit_after, biases, range_model)
        self.state, self.state_cov = augmented_prior(mean, cov, biases)
        self.used: np.ndarray | None = None
        self.nis: np.ndarray | None = None
        self.inflation = np.zeros(self.batch)
        self.predicted_cov = self.cov.copy()

    def step(self, motion: Motion, ranges: Ranges | None = None, fixes: Fixes | None = None) -> np.ndarray:
        """Predict with ``motion``, update with ``ranges`` and ``fixes``; return the new ``(B, 2)`` positions."""
        check_batch("motion", motion.batch, self.batch)
        for name, data in (("ranges", ranges), ("fixes", fixes)):
            if data is not None:
                check_batch(name, data.batch, self.batch)
        used = nis = None  # no ranges at this node: nothing used, no innovations
        inflation = np.zeros(self.batch)
        prediction = _predict(self.state, self.state_cov, motion, self.biases)  # predicted once, updated below
        self.predicted_cov = prediction[1][:, :2, :2].copy()
        if ranges is None:
            mean, cov = prediction[:2]
        else:

            def filtered(readmit):
                args = self.range_model, self.gate, self.biases
                return update_predicted(self.state, self.state_cov, prediction, motion, ranges, *args, readmit=readmit)

            mean, cov, used, nis, _, inflation = self.runs.update(filtered, ranges)
        if fixes is not None:
            mean, cov = update_fixes(mean, cov, fixes)
        self.state, self.state_cov, self.used, self.nis, self.inflation = mean, cov, used, nis, inflation
        return self.mean
