"""Full information (and the MHE while its window holds the whole history) against an
independent least-squares solve of the same cost."""

import numpy as np
import pytest
from scipy.optimize import least_squares

from estimators import Constraints, FullInformationEstimator, Motion, MovingHorizonEstimator, SolveStatus
from estimators.measurements import Ranges

FLOOR = 1e-6


def _history(steps, between=False):
    """Two vehicles, the first with its prior mean exactly at the origin (where node 0's empty
    range slot has its anchor), ranged from a master about 100 m off at each later node (with
    ``between``, received part-way through the step, ``Ranges.fraction``)."""
    rng = np.random.default_rng(21)
    mean, cov = np.array([[0.0, 0.0], [0.5, 0.5]]), np.array([4.0 * np.eye(2), [[3.0, 1.0], [1.0, 2.0]]])
    truth, motions, ranges = mean + rng.normal(0, 2, (2, 2)), [], []
    for k in range(steps):
        step = np.array([[10.0, 1.0], [-8.0, 5.0]]) * (1 + 0.1 * k)
        truth = truth + step
        motions.append(Motion(step + rng.normal(0, 0.5, (2, 2)), np.broadcast_to(0.25 * np.eye(2), (2, 2, 2))))
        anchor = truth + [[60.0, 80.0], [-90.0, 40.0]] + rng.normal(0, 10, (2, 2))
        offset = rng.normal(0, 1, (2, 1, 2))
        depth = np.array([[5.0], [-12.0]])
        slant = np.sqrt((((truth - anchor)[:, None] - offset) ** 2).sum(-1) + depth**2)
        heard = np.ones((2, 1), bool)
        fraction = rng.uniform(0, 1, (2, 1)) if between else np.ones((2, 1))
        z = slant + rng.normal(0, 1, (2, 1))
        ranges.append(Ranges(z, np.ones((2, 1)), anchor[:, None], depth, offset, heard, fraction))
    return mean, cov, motions, ranges


def least_squares_trajectory(mean, cov, motions, ranges, b):
    """Vehicle ``b``'s minimizer of the window cost written out: prior, process (covariance plus
    the floor) and slant-range terms, node 0 unheard; from dead reckoning. A range received a
    fraction ``alpha`` into step ``i -> i + 1`` measures the point ``alpha`` of the way between the
    two nodes' estimates of the slave at reception, ``x_i + u_i - o`` and ``x_{i+1} - o``."""
    n = len(motions) + 1

    def whitened(c, e):  # ||e||^2 in the metric c^-1
        return np.linalg.solve(np.linalg.cholesky(c), e)

    def residuals(flat):
        x = flat.reshape(n, 2)
        out = [whitened(cov[b], x[0] - mean[b])]
        for i, m in enumerate(motions):
            out.append(whitened(m.covariance[b] + FLOOR * np.eye(2), x[i + 1] - x[i] - m.displacement[b]))
        for i, (m, r) in enumerate(zip(motions, ranges)):
            o, alpha = r.offset[b, 0], r.fraction[b, 0]
            e = (1 - alpha) * (x[i] + m.displacement[b] - o) + alpha * (x[i + 1] - o) - r.anchor[b, 0]
            out.append([(np.sqrt(e @ e + r.depth_difference[b, 0] ** 2) - r.range[b, 0]) / r.sigma[b, 0]])
        return np.concatenate(out)

    start = mean[b] + np.cumsum([np.zeros(2)] + [m.displacement[b] for m in motions], 0)
    sol = least_squares(residuals, start.ravel(), xtol=1e-15, ftol=1e-15, gtol=1e-15)
    assert sol.success
    return sol.x.reshape(n, 2)


CONSTRAINTS = [Constraints(), Constraints(area=(-1e4, 1e4, -1e4, 1e4), max_range=1e4)]


@pytest.mark.parametrize("between", [False, True])
@pytest.mark.parametrize("constraints", CONSTRAINTS)
@pytest.mark.parametrize("backend", ["casadi", "fast"])
def test_full_information_with_the_prior_at_an_empty_slots_anchor_is_the_least_squares_solution(
    backend, constraints, between
):
    mean, cov, motions, ranges = _history(4, between)
    fie = FullInformationEstimator(mean, cov, constraints=constraints, backend=backend, process_floor=FLOOR)
    for motion, r in zip(motions, ranges):
        fie.step(motion, r)
    trajectory, status = fie.solve()
    np.testing.assert_array_equal(status, SolveStatus.OK)
    for b in range(2):
        np.testing.assert_allclose(trajectory[b], least_squares_trajectory(mean, cov, motions, ranges, b), atol=1e-6)


@pytest.mark.parametrize("between", [False, True])
@pytest.mark.parametrize("constraints", CONSTRAINTS)
def test_mhe_before_its_window_is_full_with_the_prior_at_the_origin_is_the_least_squares_solution(constraints, between):
    mean, cov, motions, ranges = _history(4, between)
    mhe = MovingHorizonEstimator(mean, cov, window=6, constraints=constraints, process_floor=FLOOR)
    for k, (motion, r) in enumerate(zip(motions, ranges)):
        mhe.step(motion, r)
        np.testing.assert_array_equal(mhe.status, SolveStatus.OK)
        for b in range(2):
            expected = least_squares_trajectory(mean, cov, motions[: k + 1], ranges[: k + 1], b)
            np.testing.assert_allclose(mhe.trajectory[b], expected, atol=1e-6)


def test_mhe_warm_started_in_a_mirror_minimum_still_equals_full_information():
    """The paper preset read with centimetre ranges (run 13): the window of node 4 warm-started
    from node 3's solution, which is 127-137 m off in a mirror minimum of the ranges, stays there
    (155-317 m from the full-information solution without a second start); its cost fails the
    chi-square test, and solved again from dead reckoning it is the full-information solution."""
    from agents.experiments.reproduce import master_policy, paper_config
    from coop_auv_env import dataset

    data = dataset.record(paper_config(10, range_sigma=0.01), master_policy("curved"), 1, seed=13)
    mean, cov = data.prior_mean[0], data.prior_cov[0]
    mhe, fie = MovingHorizonEstimator(mean, cov, window=12), FullInformationEstimator(mean, cov)
    for k in range(data.steps):
        mhe.step(data.motion(0, k), data.ranges(0, k))
        fie.step(data.motion(0, k), data.ranges(0, k))
        trajectory, status = fie.solve()
        assert (status == SolveStatus.OK).all() and (mhe.status == SolveStatus.OK).all()
        np.testing.assert_allclose(mhe.trajectory, trajectory, atol=1e-4)
    assert np.linalg.norm(trajectory[0, -1] - data.truth[0, -1, 0]) < 5.0
