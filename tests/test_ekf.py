"""The EKF against a textbook Kalman filter on a linear problem, and its outlier gate."""

import numpy as np

from estimators import ExtendedKalmanFilter, Fixes, Motion, Ranges


def kalman_filter(mean, cov, motions, fixes):
    """Textbook KF for x_{k+1} = x_k + d_k + w, z = x + v (an oracle written independently)."""
    out = []
    for motion, fix in zip(motions, fixes):
        mean, cov = mean + motion.displacement, cov + motion.covariance
        gain = cov @ np.linalg.inv(cov + fix.covariance)
        gain[~fix.mask] = 0.0
        mean = mean + np.einsum("bij,bj->bi", gain, fix.position - mean)
        cov = (np.eye(2) - gain) @ cov
        out.append((mean, cov))
    return out


def linear_problem(rng, batch, steps):
    motions, fixes = [], []
    for _ in range(steps):
        a = rng.normal(0, 0.5, (batch, 2, 2))
        motions.append(Motion(rng.normal(0, 5, (batch, 2)), a @ np.swapaxes(a, 1, 2) + 0.1 * np.eye(2)))
        c = rng.normal(0, 2, (batch, 2, 2))
        fixes.append(
            Fixes(rng.normal(0, 50, (batch, 2)), c @ np.swapaxes(c, 1, 2) + np.eye(2), rng.random(batch) < 0.6)
        )
    return np.zeros((batch, 2)), np.broadcast_to(100.0 * np.eye(2), (batch, 2, 2)).copy(), motions, fixes


def test_ekf_with_fixes_is_the_kalman_filter(rng):
    mean, cov, motions, fixes = linear_problem(rng, 4, 20)
    f = ExtendedKalmanFilter(mean, cov)
    for (m_ref, p_ref), motion, fix in zip(kalman_filter(mean, cov, motions, fixes), motions, fixes):
        f.step(motion, fixes=fix)
        np.testing.assert_allclose(f.mean, m_ref, atol=1e-10)
        np.testing.assert_allclose(f.cov, p_ref, atol=1e-9)


def test_gate_rejects_an_outlier_and_keeps_good_ranges():
    mean, cov = np.zeros((2, 2)), np.broadcast_to(np.eye(2), (2, 2, 2)).copy()
    ranges = Ranges(
        range=np.array([[100.0], [180.0]]),  # the second is 80 m too long: multipath
        sigma=np.ones((2, 1)),
        anchor=np.array([[[100.0, 0.0]], [[100.0, 0.0]]]),
        depth_difference=np.zeros((2, 1)),
        offset=np.zeros((2, 1, 2)),
        mask=np.ones((2, 1), bool),
    )
    f = ExtendedKalmanFilter(mean, cov, gate=9.0)
    f.step(Motion(np.zeros((2, 2)), np.zeros((2, 2, 2))), ranges)
    np.testing.assert_array_equal(f.used, [[True], [False]])
    np.testing.assert_array_equal(f.mean[1], [0.0, 0.0])
