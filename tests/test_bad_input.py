"""Bad input: a ValueError that names the argument and what is allowed; state left intact."""

import numpy as np
import pytest

from estimators import (
    Constraints,
    ExtendedKalmanFilter,
    Fixes,
    FullInformationEstimator,
    Motion,
    MovingHorizonEstimator,
    Ranges,
    SolverSettings,
    dvl_motion,
    make_backend,
)
from estimators.synthetic import simulate

EYE = np.broadcast_to(np.eye(2), (2, 2, 2)).copy()


@pytest.mark.parametrize(
    ("build", "message"),
    [
        (lambda: Motion(np.zeros((2, 3)), EYE), "displacement: expected shape"),
        (lambda: dvl_motion(1.0, 0.0, 1.0, 0.1, 0.01), "speed: expected shape"),
        (lambda: dvl_motion(np.ones(2), np.zeros(3), 1.0, 0.1, 0.01), "heading: expected shape"),
        (lambda: dvl_motion(np.ones(2), np.zeros(2), np.ones(3), 0.1, 0.01), "dt: expected a scalar or shape"),
        (lambda: Motion(np.zeros((2, 2)), np.eye(2)), "covariance: expected shape"),
        (lambda: Motion(np.array([[np.nan, 0], [0, 0]]), EYE), "displacement: must be finite"),
        (lambda: Motion(np.zeros((2, 2)), -EYE), "covariance: must be positive semidefinite"),
        (lambda: Motion(np.zeros((2, 2)), EYE + np.array([[0, 1], [0, 0]])), "covariance: must be symmetric"),
        (lambda: Fixes(np.zeros((2, 2)), 0 * EYE, np.ones(2, bool)), "covariance: must be positive definite"),
        (lambda: Fixes(np.zeros((2, 2)), EYE, np.ones(2)), "mask: expected a bool array"),
        (lambda: Ranges.empty(2, 1).with_mask(np.ones((2, 2), bool)), "mask: expected a bool array of shape"),
        (
            lambda: Ranges(
                np.ones((1, 1)),
                np.zeros((1, 1)),
                np.zeros((1, 1, 2)),
                np.zeros((1, 1)),
                np.zeros((1, 1, 2)),
                np.ones((1, 1), bool),
            ),
            "sigma: range standard deviations must be > 0",
        ),
        (
            lambda: Ranges(
                np.full((1, 1), np.inf),
                np.ones((1, 1)),
                np.zeros((1, 1, 2)),
                np.zeros((1, 1)),
                np.zeros((1, 1, 2)),
                np.zeros((1, 1), bool),
            ),
            "range: must be finite",
        ),
        (lambda: MovingHorizonEstimator(np.zeros((2, 2)), EYE, window=0), "window: must be an integer >= 1"),
        (lambda: MovingHorizonEstimator(np.zeros((2, 2)), EYE, backend="cvxpy"), "backend: must be one of"),
        (lambda: MovingHorizonEstimator(np.zeros((2, 2)), EYE, range_model="tdoa"), "range_model: must be one of"),
        (lambda: MovingHorizonEstimator(np.zeros((2, 2)), EYE, gate=-1.0), "gate: must be > 0"),
        (lambda: MovingHorizonEstimator(np.zeros((2, 2)), EYE, slots=-1), "slots: must be an integer >= 0"),
        (lambda: MovingHorizonEstimator(np.zeros((2, 2)), EYE, slots=1.0), "slots: must be an integer >= 0"),
        (lambda: MovingHorizonEstimator(np.zeros((2, 2)), EYE, window=2.5), "window: must be an integer >= 1"),
        (lambda: MovingHorizonEstimator(np.zeros((2, 2)), EYE, process_floor=0.0), "process_floor: must be > 0"),
        (lambda: MovingHorizonEstimator(np.zeros((2, 2)), np.zeros((2, 2, 2))), "cov: must be positive definite"),
        (lambda: ExtendedKalmanFilter(np.full((2, 2), np.nan), EYE), "mean: must be finite"),
        (lambda: FullInformationEstimator(np.zeros((2, 2)), EYE, backend="nope"), "backend: must be one of"),
        (lambda: Constraints(area=(1, 0, 0, 1)), "area: need x_min < x_max"),
        (lambda: Constraints(area=(0, 1, 0)), "area: expected four finite numbers"),
        (lambda: Constraints(max_range=-5), "max_range: must be a finite number > 0"),
        (lambda: Constraints(noise_bound=np.inf), "noise_bound: must be a finite number > 0"),
        (lambda: SolverSettings(max_iter=0), "max_iter: must be >= 1"),
        (lambda: make_backend("fast", settings=SolverSettings(tol=2.0)), "tol: must be in"),
    ],
)
def test_bad_arguments_raise_naming_the_argument(build, message):
    with pytest.raises(ValueError, match=message):
        build()


def test_a_rejected_step_leaves_the_estimator_as_it_was():
    sc = simulate(np.random.default_rng(0), 2, 4, sigma_range=1.0)
    clean = MovingHorizonEstimator(sc.prior_mean, sc.prior_cov)
    probed = MovingHorizonEstimator(sc.prior_mean, sc.prior_cov)
    wrong_batch = Motion(np.zeros((3, 2)), np.zeros((3, 2, 2)))
    two_slots = Ranges.empty(2, 2)
    for motion, ranges in zip(sc.motions, sc.ranges):
        with pytest.raises(ValueError, match="motion: batch size 3"):
            probed.step(wrong_batch, ranges)
        with pytest.raises(ValueError, match="ranges: expected 1 slots"):
            probed.step(motion, two_slots)
        with pytest.raises(ValueError, match="fixes: this estimator was built with fixes=False"):
            probed.step(motion, ranges, Fixes.empty(2))
        clean.step(motion, ranges)
        probed.step(motion, ranges)
        np.testing.assert_array_equal(probed.trajectory, clean.trajectory)
        np.testing.assert_array_equal(probed.cov, clean.cov)
