"""Filter consistency: NEES, NIS and the chi-square band their means must fall in.

A consistent estimator's normalized estimation error squared ``e^T P^-1 e`` (NEES; ``e`` the
error of a ``d``-dimensional estimate, ``P`` its reported covariance) is chi-square with ``d``
degrees of freedom, mean ``d``; its normalized innovation squared (NIS) of a scalar measurement is
chi-square with 1. The mean of ``n`` independent samples, times ``n``, is chi-square with ``n d``,
so it lies in :func:`chi2_band` with the band's probability; above it the estimator is
overconfident (its covariance too small), below it too cautious. Samples of one track are
correlated in time, which widens the spread of their mean: the band of independent samples is
then a reference, not an exact test.
"""

from __future__ import annotations

import numpy as np

CONFIDENCE = 0.95  #: the default two-sided probability of :func:`chi2_band`


def nees(errors: np.ndarray, covariances: np.ndarray) -> np.ndarray:
    """``(...)`` NEES ``e^T P^-1 e`` of ``errors`` ``(..., d)`` under ``covariances`` ``(..., d, d)``.

    Solves ``P x = e`` (no inverse); the leading axes broadcast. In 2-D, the env's hot path, the
    solve is the covariance's ``L D L^T`` factorization in closed form (``P`` taken as symmetric),
    ten times faster than LAPACK's per-matrix calls. Covariances must be positive definite: a
    singular one gives inf or NaN in 2-D and raises ``numpy.linalg.LinAlgError`` otherwise.
    """
    errors, covariances = np.asarray(errors, dtype=float), np.asarray(covariances, dtype=float)
    if errors.ndim < 1:
        raise ValueError(f"errors: expected shape (..., d), got {errors.shape}")
    d = errors.shape[-1]
    if covariances.shape[-2:] != (d, d):
        raise ValueError(f"covariances: expected shape (..., {d}, {d}) to match errors, got {covariances.shape}")
    if d == 2:
        pivot, ratio = covariances[..., 0, 0], covariances[..., 0, 1] / covariances[..., 0, 0]
        x, w = errors[..., 0], errors[..., 1] - ratio * errors[..., 0]
        return x * x / pivot + w * w / (covariances[..., 1, 1] - ratio * covariances[..., 0, 1])
    solved = np.linalg.solve(covariances, errors[..., None])[..., 0]
    return np.einsum("...i,...i->...", errors, solved)


def nis(innovations: np.ndarray, variances: np.ndarray) -> np.ndarray:
    """NIS ``nu^2 / s`` of scalar ``innovations`` and their predicted ``variances`` (same shape, > 0)."""
    innovations, variances = np.asarray(innovations, dtype=float), np.asarray(variances, dtype=float)
    if variances.shape != innovations.shape:
        raise ValueError(f"variances: expected the innovations' shape {innovations.shape}, got {variances.shape}")
    if not (variances > 0).all():
        raise ValueError("variances: must be > 0")
    return innovations**2 / variances


def chi2_band(samples: int, dof: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """Two-sided ``confidence`` band ``(lo, hi)`` of the mean of ``samples`` independent
    chi-square variables of ``dof`` degrees of freedom: ``chi2.ppf(q, samples * dof) / samples``
    at ``q = (1 -+ confidence) / 2``."""
    if samples < 1:
        raise ValueError(f"samples: must be >= 1, got {samples}")
    if dof < 1:
        raise ValueError(f"dof: must be >= 1, got {dof}")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence: must be in (0, 1), got {confidence}")
    from scipy.stats import chi2  # seconds to import: only where a band is asked for, not in the env

    tail = (1 - confidence) / 2
    lo, hi = chi2.ppf([tail, 1 - tail], samples * dof) / samples
    return float(lo), float(hi)


def inside_band(mean: float, samples: int, dof: int, confidence: float = CONFIDENCE) -> bool:
    """Whether a mean NEES (or NIS) of ``samples`` samples lies in its :func:`chi2_band`."""
    lo, hi = chi2_band(samples, dof, confidence)
    return lo <= mean <= hi
