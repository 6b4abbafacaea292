"""MHE against its oracles: the batch least-squares posterior (linear), full information (N >=
history), and Monte Carlo accuracy; the EKF fallback (a textbook EKF step) when a solve fails."""

from dataclasses import replace

import casadi as ca
import numpy as np
import pytest
from conftest import FailingBackend, subset
from test_ekf import linear_problem

from estimators import (
    Constraints,
    FastBackend,
    Fixes,
    FullInformationEstimator,
    Motion,
    MovingHorizonEstimator,
    SolverSettings,
    SolveStatus,
)
from estimators.measurements import Ranges
from estimators.mhe import EstimationProblemSpec, resolve_backend, solve_window
from estimators.problem import WindowData, WindowProblem
from estimators.synthetic import position_errors, simulate

FLOOR = 1e-6


def whitened(cov: np.ndarray) -> np.ndarray:
    """``W`` with ``W^T W = cov^-1``: weighs a residual of covariance ``cov`` to unit variance."""
    return np.linalg.cholesky(np.linalg.inv(cov)).T


def batch_least_squares(mean, cov, motions, fixes, b):
    """Oracle for vehicle ``b`` of a linear-Gaussian problem, independent of any recursion: the
    posterior of the newest node, from the whole history as one weighted least-squares problem in
    the stacked nodes (prior on node 0, each motion between two nodes, each fix on its node).
    Returns its mean ``(2,)`` and covariance ``(2, 2)``, the last block of the inverse information."""
    n = 2 * (len(motions) + 1)
    rows, rhs = [], []

    def residual(weight, columns, target):
        block = np.zeros((2, n))
        for node, sign in columns:
            block[:, 2 * node : 2 * node + 2] = sign * weight
        rows.append(block)
        rhs.append(weight @ target)

    residual(whitened(cov[b]), [(0, 1.0)], mean[b])
    for k, (motion, fix) in enumerate(zip(motions, fixes)):
        residual(whitened(motion.covariance[b]), [(k + 1, 1.0), (k, -1.0)], motion.displacement[b])
        if fix.mask[b]:
            residual(whitened(fix.covariance[b]), [(k + 1, 1.0)], fix.position[b])
    a, z = np.concatenate(rows), np.concatenate(rhs)
    information = a.T @ a
    return np.linalg.solve(information, a.T @ z)[-2:], np.linalg.inv(information)[-2:, -2:]


@pytest.mark.parametrize(("backend", "window"), [("fast", 1), ("fast", 2), ("fast", 4), ("fast", 20), ("casadi", 4)])
def test_linear_gaussian_newest_node_is_the_batch_least_squares_posterior(rng, backend, window):
    """Any window, shorter or longer than the 14 steps: the newest node's estimate and reported
    covariance are the whole history's posterior (the arrival filter and the window count every
    fix once), against :func:`batch_least_squares`, not against a filter recursion like the MHE's own."""
    mean, cov, motions, fixes = linear_problem(rng, 3, 14)
    floored = [Motion(m.displacement, m.covariance + FLOOR * np.eye(2)) for m in motions]
    mhe = MovingHorizonEstimator(mean, cov, window=window, slots=0, fixes=True, backend=backend, process_floor=FLOOR)
    for k, (motion, fix) in enumerate(zip(motions, fixes)):
        mhe.step(motion, fixes=fix)
        assert (mhe.status == SolveStatus.OK).all()
        for b in range(3):
            posterior_mean, posterior_cov = batch_least_squares(mean, cov, floored[: k + 1], fixes[: k + 1], b)
            np.testing.assert_allclose(mhe.mean[b], posterior_mean, atol=1e-7)
            np.testing.assert_allclose(mhe.cov[b], posterior_cov, atol=1e-7)


@pytest.mark.parametrize("constraints", [Constraints(), Constraints(area=(-3000, 3000, -3000, 3000), max_range=5000)])
def test_mhe_with_window_covering_the_history_is_full_information(constraints):
    sc = simulate(np.random.default_rng(7), 4, 9, sigma_range=2.0)
    mhe = MovingHorizonEstimator(sc.prior_mean, sc.prior_cov, window=10, constraints=constraints)
    fie = FullInformationEstimator(sc.prior_mean, sc.prior_cov, constraints=constraints, backend="casadi")
    for motion, ranges in zip(sc.motions, sc.ranges):
        mhe.step(motion, ranges)
        fie.step(motion, ranges)
    trajectory, status = fie.solve()
    assert (status == SolveStatus.OK).all()
    np.testing.assert_allclose(mhe.trajectory, trajectory, atol=1e-6)


def test_batched_solve_equals_problem_by_problem():
    sc = simulate(np.random.default_rng(3), 5, 12, sigma_range=1.0)
    batched = MovingHorizonEstimator(sc.prior_mean, sc.prior_cov)
    singles = [MovingHorizonEstimator(sc.prior_mean[[b]], sc.prior_cov[[b]]) for b in range(5)]
    for motion, ranges in zip(sc.motions, sc.ranges):
        batched.step(motion, ranges)
        for b, single in enumerate(singles):
            single.step(subset(motion, [b]), subset(ranges, [b]))
    np.testing.assert_allclose(batched.trajectory, np.concatenate([s.trajectory for s in singles]), atol=1e-9)


def rmse(e, start=0, stop=None):
    return float(np.sqrt((e[start:stop] ** 2).mean()))


def test_monte_carlo_paper_noise_dr_drifts_and_filters_stay_bounded():
    """Paper noise (0.5 kn, 0.3 deg, 10 m), a ping each step: DR grows, EKF and MHE do not."""
    sc = simulate(np.random.default_rng(0), 40, 400, sigma_range=10.0, prior_sigma=1.0, master_radius=300.0)
    e = position_errors(sc)
    dr_blocks = [rmse(e["dr"], k, k + 100) for k in range(0, 400, 100)]
    assert np.all(np.diff(dr_blocks) > 0) and dr_blocks[-1] > 2 * dr_blocks[0]  # random walk: ~sqrt(k)
    for name in ("ekf", "mhe"):
        blocks = [rmse(e[name], k, k + 100) for k in range(0, 400, 100)]
        assert blocks[-1] < 1.25 * blocks[1] and blocks[-1] < 4.0  # no growth after convergence
        assert blocks[-1] < 0.6 * dr_blocks[-1]


def test_monte_carlo_30m_prior_mhe_is_well_below_ekf():
    """Accurate ranges (1 m) and a 30 m prior: the EKF linearizes at a poor prior and locks in
    its error; the MHE relinearizes over the window and converges."""
    sc = simulate(np.random.default_rng(3), 60, 150, sigma_range=1.0, prior_sigma=30.0, master_radius=300.0)
    e = position_errors(sc)
    assert rmse(e["mhe"], 50) < 5.0
    assert rmse(e["mhe"], 50) < 0.2 * rmse(e["ekf"], 50)


def textbook_range_update(mean, cov, motion, ranges):
    """Oracle, written out: one EKF step of the slant-range model with one heard slot at the
    node (fraction 1, no offset): predict ``x + d``, ``P + Q + floor I``; then ``r = sqrt(|x - a|^2
    + dz^2)``, ``H = (x - a)^T / r``, ``S = H P H^T + sigma^2``, ``K = P H^T / S``, ``x + K (z - r)``."""
    x = mean + motion.displacement
    p = cov + motion.covariance + FLOOR * np.eye(2)
    delta = x - ranges.anchor[:, 0]
    predicted = np.sqrt((delta**2).sum(-1) + ranges.depth_difference[:, 0] ** 2)
    h = delta / predicted[:, None]
    s = np.einsum("bi,bij,bj->b", h, p, h) + ranges.sigma[:, 0] ** 2
    gain = np.einsum("bij,bj->bi", p, h) / s[:, None]
    return x + gain * (ranges.range[:, 0] - predicted)[:, None]


def test_not_converged_falls_back_to_the_ekf_estimate_and_says_so():
    sc = simulate(np.random.default_rng(5), 3, 3, sigma_range=1.0)
    assert np.all(sc.ranges[0].fraction == 1.0) and np.all(sc.ranges[0].offset == 0.0)  # as the oracle assumes
    backend = FastBackend(SolverSettings(max_iter=1, lm_max_iter=1))
    mhe = MovingHorizonEstimator(sc.prior_mean, sc.prior_cov, backend=backend)
    previous = (mhe.mean.copy(), mhe.cov.copy())
    mhe.step(sc.motions[0], sc.ranges[0])
    assert (mhe.status == SolveStatus.NOT_CONVERGED).all()
    np.testing.assert_allclose(mhe.mean, textbook_range_update(*previous, sc.motions[0], sc.ranges[0]), rtol=1e-10)


def test_failed_solve_never_raises_and_only_that_vehicle_falls_back():
    sc = simulate(np.random.default_rng(6), 3, 4, sigma_range=1.0)
    mhe = MovingHorizonEstimator(sc.prior_mean, sc.prior_cov, backend=FailingBackend())
    for motion, ranges in zip(sc.motions, sc.ranges):
        previous = (mhe.mean.copy(), mhe.cov.copy())
        mhe.step(motion, ranges)
        np.testing.assert_array_equal(mhe.status, [SolveStatus.OK, SolveStatus.FAILED, SolveStatus.OK])
        assert np.isfinite(mhe.trajectory).all()
        np.testing.assert_allclose(mhe.mean[1], textbook_range_update(*previous, motion, ranges)[1], rtol=1e-10)


def _random_window(rng, batch, nodes, slots):
    def spd(*shape):
        a = rng.normal(0, 1, (*shape, 2, 2))
        return a @ np.swapaxes(a, -1, -2) + 0.1 * np.eye(2)

    motions = [Motion(rng.normal(0, 5, (batch, 2)), spd(batch)) for _ in range(nodes - 1)]
    ranges = [
        Ranges(
            rng.uniform(50, 500, (batch, slots)),
            rng.uniform(1, 5, (batch, slots)),
            rng.normal(0, 300, (batch, slots, 2)),
            rng.normal(0, 30, (batch, slots)),
            rng.normal(0, 5, (batch, slots, 2)),
            rng.random((batch, slots)) < 0.5,
            rng.uniform(0, 1, (batch, slots)),
            rng.uniform(0, 5000, (batch, slots)),
        )
        for _ in range(nodes)
    ]
    fixes = [Fixes(rng.normal(0, 50, (batch, 2)), spd(batch), rng.random(batch) < 0.5) for _ in range(nodes)]
    return WindowData(rng.normal(0, 10, (batch, 2)), spd(batch), motions, ranges, fixes)


def _is_sqrt_information(blocks, covs):
    """Each ``L`` is upper triangular with ``L^T L = cov^-1``."""
    np.testing.assert_array_equal(blocks[..., 1, 0], 0.0)
    np.testing.assert_allclose(
        np.swapaxes(blocks, -1, -2) @ blocks @ covs, np.broadcast_to(np.eye(2), covs.shape), atol=1e-12
    )


def test_packed_parameters_follow_the_segments_and_a_ring_packs_like_the_list(rng):
    batch, nodes, slots = 3, 4, 2
    constraints = Constraints(area=(-1e3, 1e3, -2e3, 2e3), noise_bound=4.0, max_range=900.0)
    data = _random_window(rng, batch, nodes, slots)
    problem = WindowProblem(nodes, slots, True, "range", constraints.kinds)
    packed = problem.pack(data, constraints, FLOOR)
    blocks, offset = {}, 0
    for name, shape in problem.segments:
        size = int(np.prod(shape))
        blocks[name], offset = packed[:, offset : offset + size].reshape(batch, *shape), offset + size
    assert offset == problem.n_p
    np.testing.assert_array_equal(blocks["arrival_mean"], data.arrival_mean)
    _is_sqrt_information(blocks["arrival_sqrt_info"], data.arrival_cov)
    np.testing.assert_array_equal(blocks["displacement"], np.stack([m.displacement for m in data.motions], 1))
    _is_sqrt_information(
        blocks["process_sqrt_info"], np.stack([m.covariance for m in data.motions], 1) + FLOOR * np.eye(2)
    )
    for i, r in enumerate(data.ranges):
        fields = [
            r.range,
            r.sigma,
            *np.moveaxis(r.anchor, -1, 0),
            r.depth_difference,
            *np.moveaxis(r.offset, -1, 0),
            r.fraction,
            r.mask,
            r.travelled,
        ]
        np.testing.assert_array_equal(blocks["ranges"][:, i], np.stack(fields, -1))
    np.testing.assert_array_equal(blocks["fix_position"], np.stack([f.position for f in data.fixes], 1))
    _is_sqrt_information(blocks["fix_sqrt_info"], np.stack([f.covariance for f in data.fixes], 1))
    np.testing.assert_array_equal(blocks["fix_mask"], np.stack([f.mask for f in data.fixes], 1))
    np.testing.assert_array_equal(blocks["area"], np.broadcast_to(constraints.area, (batch, 4)))
    np.testing.assert_array_equal(blocks["noise_bound"][:, 0], 4.0)
    np.testing.assert_array_equal(blocks["max_range"][:, 0], 900.0)

    arrays = data.arrays(slots, True)

    def in_ring(rows):  # the window's nodes at rows 3, 4, 5, 0 of a ring of 6 rows, the others unused
        return np.roll(np.concatenate([rows, np.full((2, *rows.shape[1:]), np.nan)]), 3, axis=0)

    ring_fields = ("displacement", "process_cov", "ranges", "fix_position", "fix_cov", "fix_mask")
    ring = arrays._replace(first=3, **{name: in_ring(getattr(arrays, name)) for name in ring_fields})
    np.testing.assert_array_equal(problem.pack(ring, constraints, FLOOR), packed)

    singular = replace(data, arrival_cov=np.zeros((batch, 2, 2)))
    with pytest.raises(np.linalg.LinAlgError):
        problem.pack(singular, constraints, FLOOR)
    one_singular = replace(data, arrival_cov=data.arrival_cov.copy())
    one_singular.arrival_cov[1] = 0.0
    rows, ok = problem.pack_rows(one_singular, constraints, FLOOR)
    np.testing.assert_array_equal(ok, [True, False, True])
    np.testing.assert_array_equal(rows[ok], packed[ok])
    np.testing.assert_array_equal(np.flatnonzero(np.isnan(rows[1])), [2, 3, 4, 5])  # the arrival's sqrt information
    # the compiled packing does not check bounds: a batch that disagrees must raise, not read past the end
    with pytest.raises(ValueError, match="data.ranges: expected shape"):
        problem.pack(ring._replace(ranges=ring.ranges[:, :2]), constraints, FLOOR)
    with pytest.raises(ValueError, match="cannot hold"):
        problem.pack(arrays._replace(first=9), constraints, FLOOR)


@pytest.mark.parametrize("range_model", ["range", "squared"])
def test_a_masked_slot_at_its_anchor_has_zero_value_and_derivatives(range_model):
    """sqrt has no derivative at 0: a masked slot must not turn the cost's derivatives into 0 * inf."""
    constraints = Constraints(max_range=100.0)
    problem = WindowProblem(1, 1, False, range_model, constraints.kinds)
    z, p = problem.symbols
    r, g = problem.residuals, problem.constraints
    cost = 0.5 * ca.dot(r, r)
    f = ca.Function("f", [z, p], [r, ca.jacobian(r, z), ca.hessian(cost, z)[0], g, ca.jacobian(g, z)])
    params = problem.pack(WindowData(np.zeros((1, 2)), np.eye(2)[None], [], [Ranges.empty(1, 1)]), constraints, FLOOR)
    res, jac, hess, con, con_jac = (np.asarray(v) for v in f(np.zeros(2), params[0]))
    np.testing.assert_array_equal(res[2], 0.0)
    np.testing.assert_array_equal(jac[2], 0.0)
    np.testing.assert_array_equal(hess, np.eye(2))  # the prior's alone
    np.testing.assert_array_equal(con, -1.0)
    np.testing.assert_array_equal(con_jac, 0.0)


def _window(seed, batch, nodes):
    """A window as WindowArrays (node 0 unheard, its arrays copies to poison) and a dead-reckoned guess."""
    sc = simulate(np.random.default_rng(seed), batch, nodes - 1, sigma_range=1.0)
    empty = sc.ranges[0].with_mask(np.zeros((batch, 1), bool))
    data = WindowData(sc.prior_mean, sc.prior_cov, sc.motions, [empty] + sc.ranges).arrays(1, False)
    data = data._replace(arrival_cov=data.arrival_cov.copy(), process_cov=data.process_cov.copy())
    steps = np.stack([np.zeros((batch, 2))] + [m.displacement for m in sc.motions], 1)
    return data, sc.prior_mean[:, None] + np.cumsum(steps, 1)


def _poison(data, what, row):
    indefinite = np.array([[1.0, 2.0], [2.0, 1.0]])
    if what == "arrival":
        data.arrival_cov[row] = indefinite
    else:  # the motion that reached node 2; the floor does not make it definite
        data.process_cov[2, row] = indefinite


class RaisingBackend:
    """A solver that raises for any batch holding a problem whose guess is NaN."""

    def __init__(self):
        self.inner = FastBackend()

    def solve(self, problem, z0, p):
        if np.isnan(z0).any():
            raise RuntimeError("evaluation failed")
        return self.inner.solve(problem, z0, p)


POISONED = [
    ("fast", "arrival", 6, 5),
    ("fast", "process", 6, 5),
    ("fast", "guess", 6, 5),  # RaisingBackend
    ("casadi", "arrival", 3, 3),
    ("casadi", "process", 3, 3),
]


@pytest.mark.parametrize("backend, what, batch, nodes", POISONED)
def test_a_poisoned_row_fails_alone_and_the_others_solve_as_without_it(backend, what, batch, nodes):
    spec, row = EstimationProblemSpec(), 1
    data, guess = _window(4, batch, nodes)
    if what == "guess":
        backend, guess[row] = RaisingBackend(), np.nan
    else:
        _poison(data, what, row)
    solver = resolve_backend(backend)
    z, status, _ = solve_window(spec, solver, data, guess)
    assert status[row] == SolveStatus.FAILED and np.isnan(z[row]).all()
    others = np.delete(np.arange(batch), row)
    z_others, status_others, _ = solve_window(spec, solver, data.rows(others), guess[others])
    assert (status_others == SolveStatus.OK).all()
    np.testing.assert_array_equal(status[others], status_others)
    assert np.array_equal(z[others], z_others)  # bit-identical


def test_a_vehicle_whose_filter_covariance_lost_definiteness_stays_alone_and_its_window_is_immune():
    """An indefinite covariance in the newest node's filter changes nothing for the other
    vehicles (bit-identical to a clean run), and nothing in that vehicle's window either: its
    arrival cost comes from the lagging filter, which never reads the newest node's covariance."""
    sc = simulate(np.random.default_rng(9), 4, 6, sigma_range=1.0)
    clean, poisoned = (MovingHorizonEstimator(sc.prior_mean, sc.prior_cov, window=2) for _ in range(2))
    others = [0, 2, 3]
    for k, (motion, ranges) in enumerate(zip(sc.motions, sc.ranges)):
        if k == 2:
            poisoned.cov[1] = [[1.0, 3.0], [3.0, 1.0]]
        clean.step(motion, ranges)
        poisoned.step(motion, ranges)
        assert (clean.status == SolveStatus.OK).all() and (poisoned.status == SolveStatus.OK).all()
        for name in ("status", "trajectory", "mean", "cov"):
            assert np.array_equal(getattr(poisoned, name)[others], getattr(clean, name)[others]), name
        np.testing.assert_allclose(poisoned.trajectory[1], clean.trajectory[1], atol=1e-6)


def test_a_vehicle_whose_arrival_covariance_is_broken_falls_back_alone():
    """Fault injection into the lagging arrival filter (NaN covariance of vehicle 1): no step
    raises, vehicle 1's windows fail and it gets the newest node's filter's estimate, and the
    other vehicles' results are bit-identical to a clean run's."""
    sc = simulate(np.random.default_rng(9), 4, 8, sigma_range=1.0)
    clean, poisoned = (MovingHorizonEstimator(sc.prior_mean, sc.prior_cov, window=3) for _ in range(2))
    others = [0, 2, 3]
    for k, (motion, ranges) in enumerate(zip(sc.motions, sc.ranges)):
        if k == 4:
            poisoned._arrival[1][1] = np.nan
        clean.step(motion, ranges)
        poisoned.step(motion, ranges)
        for name in ("status", "trajectory", "mean", "cov"):
            assert np.array_equal(getattr(poisoned, name)[others], getattr(clean, name)[others]), name
        if k >= 4:
            assert poisoned.status[1] == SolveStatus.FAILED and np.isfinite(poisoned.mean[1]).all()
