"""estimators.consistency: NEES, NIS and the chi-square band of their means."""

import numpy as np
import pytest

from estimators import chi2_band, inside_band, nees, nis


def gaussian_errors(n: int, cov: np.ndarray, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).multivariate_normal(np.zeros(len(cov)), cov, size=n)


def test_nees_of_matching_gaussian_samples_averages_d_inside_its_band():
    cov = np.array([[4.0, 1.5], [1.5, 1.0]])
    errors = gaussian_errors(5000, cov)
    values = nees(errors, np.broadcast_to(cov, (5000, 2, 2)))
    assert values.shape == (5000,)
    assert abs(values.mean() - 2.0) < 0.1
    assert inside_band(values.mean(), 5000, 2)


def test_overconfident_covariance_falls_above_the_band():
    cov = np.array([[4.0, 1.5], [1.5, 1.0]])
    values = nees(gaussian_errors(5000, cov), cov / 4)  # broadcast over the samples
    lo, hi = chi2_band(5000, 2)
    assert values.mean() > hi
    assert not inside_band(values.mean(), 5000, 2)


def test_nees_batched_over_leading_axes_and_dimensions():
    errors = np.array([[[1.0, 2.0, 3.0]], [[0.0, 0.0, 2.0]]])  # (2, 1, 3)
    cov = np.diag([1.0, 4.0, 9.0])
    np.testing.assert_allclose(nees(errors, cov), [[1 + 1 + 1], [4 / 9]])


def test_2d_closed_form_agrees_with_the_general_solve():
    rng = np.random.default_rng(1)
    a = rng.standard_normal((50, 2, 2))
    cov, errors = a @ np.swapaxes(a, 1, 2) + 0.01 * np.eye(2), rng.standard_normal((50, 2))
    embedded = np.zeros((50, 3, 3))  # the same quadratic form plus an independent unit third axis: the LAPACK path
    embedded[:, :2, :2], embedded[:, 2, 2] = cov, 1.0
    padded = np.concatenate([errors, np.ones((50, 1))], axis=1)
    np.testing.assert_allclose(nees(errors, cov) + 1.0, nees(padded, embedded), rtol=1e-9)


def test_band_matches_chi2_tables():
    np.testing.assert_allclose(chi2_band(1, 2), (0.0506, 7.378), rtol=1e-3)
    np.testing.assert_allclose(chi2_band(1, 1), (0.000982, 5.024), rtol=1e-3)
    np.testing.assert_allclose(chi2_band(10, 2), (9.591 / 10, 34.170 / 10), rtol=1e-3)  # chi2 with 20 dof
    np.testing.assert_allclose(chi2_band(1, 2, confidence=0.9), (0.1026, 5.991), rtol=1e-3)


def test_band_narrows_around_d():
    lo, hi = chi2_band(100_000, 2)
    assert 1.98 < lo < 2.0 < hi < 2.02


def test_nis_of_scalar_innovations():
    np.testing.assert_allclose(nis(np.array([2.0, -3.0]), np.array([4.0, 1.0])), [1.0, 9.0])


@pytest.mark.parametrize(
    ("call", "name"),
    [
        (lambda: nees(np.zeros((3, 2)), np.zeros((3, 3, 3))), "covariances"),
        (lambda: nees(np.zeros((3, 2)), np.eye(2)[0]), "covariances"),
        (lambda: nees(np.float64(1.0), np.eye(2)), "errors"),
        (lambda: nis(np.zeros(3), np.ones(2)), "variances"),
        (lambda: nis(np.zeros(2), np.array([1.0, 0.0])), "variances"),
        (lambda: chi2_band(0, 2), "samples"),
        (lambda: chi2_band(1, 0), "dof"),
        (lambda: chi2_band(1, 2, confidence=1.0), "confidence"),
    ],
)
def test_bad_input_names_the_argument(call, name):
    with pytest.raises(ValueError, match=f"^{name}:"):
        call()
