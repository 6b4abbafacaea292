"""The posterior Cramér-Rao bound: the Kalman filter on a linear problem, the inverse of the joint
Fisher information on range-only problems, and Monte Carlo errors of every estimator above it."""

import dataclasses

import numpy as np
import pytest
from test_ekf import kalman_filter, linear_problem

from estimators import BiasParameters, Motion, PosteriorCRLB, Ranges, pcrlb_covariances
from estimators.models import range_residual
from estimators.pcrlb import PARAMETERS
from estimators.synthetic import Scenario, position_errors, simulate


def test_linear_gaussian_bound_is_the_kalman_filter_covariance(rng):
    mean, cov, motions, fixes = linear_problem(rng, 5, 30)
    bound = PosteriorCRLB(cov)
    for (_, p_ref), motion, fix in zip(kalman_filter(mean, cov, motions, fixes), motions, fixes):
        bound.step(motion, np.zeros((5, 2)), fixes=fix)
        np.testing.assert_allclose(bound.covariance, p_ref, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(bound.rmse, np.sqrt(np.trace(p_ref, axis1=1, axis2=2)), rtol=1e-10)


def numerical_gradients(receivers: np.ndarray, ranges: Ranges, model: str, h: float = 1e-4) -> np.ndarray:
    """``(B, J, 2)`` central-difference gradients of the normalized residual of
    ``estimators.models.range_residual`` at the ``(B, J, 2)`` receiver positions (zero offset,
    noise-free measurement), zero where a slot is masked."""
    out = np.zeros((ranges.batch, ranges.slots, 2))
    for j in range(ranges.slots):
        slot = ranges.slot(j) | {"offset_x": 0.0, "offset_y": 0.0}
        e = receivers[:, j] - ranges.anchor[:, j]
        slot["range"] = np.sqrt((e**2).sum(-1) + slot["depth_difference"] ** 2)
        for i, step in enumerate(h * np.eye(2)):
            up, down = (range_residual(*(receivers[:, j] + d).T, slot, model) for d in (step, -step))
            out[:, j, i] = np.where(ranges.mask[:, j], (up - down) / (2 * h), 0.0)
    return out


def with_fractions(ranges, fractions):
    """``ranges`` received at ``fractions`` of their steps (``None``: at the nodes)."""
    if fractions is None:
        return ranges
    return [dataclasses.replace(r, fraction=a) for r, a in zip(ranges, fractions)]


def joint_information(prior_cov, motions, gradients, fractions) -> np.ndarray:
    """``(B, 2n, 2n)`` Fisher information of the whole trajectory ``x_0 .. x_K``: the prior,
    ``x_{k+1} - x_k ~ N(u_k, Q_k)`` and each range of step ``k``, a function of
    ``(1 - alpha) x_k + alpha x_{k+1}`` with gradient ``g`` there."""
    b, n = len(prior_cov), len(motions) + 1
    full = np.zeros((b, 2 * n, 2 * n))
    full[:, :2, :2] = np.linalg.inv(prior_cov)
    for k, (motion, g, alpha) in enumerate(zip(motions, gradients, fractions)):
        jac = np.concatenate([(1 - alpha)[..., None] * g, alpha[..., None] * g], -1)  # (B, J, 4)
        block = np.linalg.inv(motion.covariance)
        block = np.block([[block, -block], [-block, block]]) + np.einsum("bji,bjk->bik", jac, jac)
        full[:, 2 * k : 2 * k + 4, 2 * k : 2 * k + 4] += block
    return full


@pytest.mark.parametrize("between", ["none", "all", "mixed"])
@pytest.mark.parametrize("model", ["range", "squared"])
def test_range_bound_is_the_last_block_of_the_inverse_joint_information(rng, model, between):
    """Tichavský's recursion equals the filtering block of the inverted joint Fisher information,
    built here independently with the measurement Jacobians by finite differences of the model;
    ranges heard at the node (offset known) or part-way through the step (``fraction``), or
    (``mixed``) the first vehicle at its nodes and the others between them, which must not change
    the first vehicle's bound."""
    sc = simulate(rng, batch=4, steps=12, sigma_range=2.0, prior_sigma=20.0)
    heard = rng.random((len(sc.ranges), 4, 1)) < 0.7
    offsets = rng.normal(0, 5, (len(sc.ranges), 4, 1, 2))
    alphas = rng.uniform(0, 1, (len(sc.ranges), 4, 1)) if between != "none" else np.ones((len(sc.ranges), 4, 1))
    alphas[:, 0] = 1.0 if between == "mixed" else alphas[:, 0]
    alphas = list(alphas)
    ranges = [
        Ranges(r.range, r.sigma, r.anchor, r.depth_difference, o, m, a)
        for r, o, m, a in zip(sc.ranges, offsets, heard, alphas)
    ]
    covariances = pcrlb_covariances(sc.prior_cov, sc.motions, sc.truth, ranges)
    receivers = [
        (1 - a[..., None]) * sc.truth[:, k, None]
        + a[..., None] * sc.truth[:, k + 1, None]
        - np.where(a[..., None] == 1.0, r.offset, 0.0)
        for k, (r, a) in enumerate(zip(ranges, alphas))
    ]
    gradients = [numerical_gradients(x, r, model) for x, r in zip(receivers, ranges)]
    for k in range(1, len(ranges) + 1):
        inverse = np.linalg.inv(joint_information(sc.prior_cov, sc.motions[:k], gradients[:k], alphas[:k]))
        np.testing.assert_allclose(covariances[:, k], inverse[:, -2:, -2:], rtol=1e-5)


def test_bad_batch_names_the_argument():
    bound = PosteriorCRLB(np.broadcast_to(np.eye(2), (3, 2, 2)))
    with pytest.raises(ValueError, match="motion: batch size 2"):
        bound.step(Motion(np.zeros((2, 2)), np.zeros((2, 2, 2))), np.zeros((2, 2)))
    motion = Motion(np.zeros((3, 2)), np.broadcast_to(np.eye(2), (3, 2, 2)))
    ranges = dataclasses.replace(Ranges.empty(3, 1), fraction=np.full((3, 1), 0.5))
    with pytest.raises(ValueError, match="ranges.fraction < 1: needs the node-0 truth"):
        bound.step(motion, np.zeros((3, 2)), ranges)
    with pytest.raises(ValueError, match=r"fraction: must be in \[0, 1\]"):
        dataclasses.replace(ranges, fraction=np.full((3, 1), 2.0))


@pytest.mark.parametrize(("sigma_range", "prior_sigma"), [(10.0, 30.0), (1.0, 30.0), (1.0, 5.0)])
def test_monte_carlo_errors_of_every_estimator_stay_above_the_bound(sigma_range, prior_sigma):
    """Fixed seed, 300 slaves, 60 steps of the estimators' own model. The RMSE over the nodes after
    the first window is at least 0.97 of the bound's, and at every node at least 0.9 of it; the
    well-initialized EKF and MHE come within 10 % of it, so the bound is not trivially low."""
    window = 6
    sc = simulate(np.random.default_rng(7), 300, 60, sigma_range=sigma_range, prior_sigma=prior_sigma)
    errors = position_errors(sc, window=window)
    bound = np.trace(pcrlb_covariances(sc.prior_cov, sc.motions, sc.truth, sc.ranges), axis1=2, axis2=3)
    per_node = np.sqrt(bound[:, 1:].mean(0))
    after = np.sqrt(bound[:, window + 1 :].mean())
    ratio = {}
    for name, e in errors.items():  # e: (K, B), nodes 1 .. K
        ratio[name] = np.sqrt((e[window:] ** 2).mean()) / after
        assert ratio[name] >= 0.97, (name, ratio)
        assert np.all(np.sqrt((e**2).mean(1)) >= 0.9 * per_node), name
    if ratio["ekf"] < 2:  # the EKF is efficient where its linearization holds
        assert ratio["ekf"] <= 1.1 and ratio["mhe"] <= 1.1, ratio
    assert ratio["mhe"] <= 1.6, ratio


# Bias parameters theta = (beta, kappa, rho): the oracles below write the models of eq. A1-A2 out
# again, independently of estimators.pcrlb.


def rotate(angle: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``(B, ..., 2)`` vectors ``v`` turned counter-clockwise by the ``(B,)`` angles."""
    c, s = (f(angle).reshape(-1, *[1] * (v.ndim - 2)) for f in (np.cos, np.sin))
    return np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], -1)


def slant_range(x: np.ndarray, theta: np.ndarray, ranges: Ranges, offset: np.ndarray) -> np.ndarray:
    """``(B, J)`` noise-free range of eq. A2 at ``(B, J, 2)`` ``x`` and full ``(B, 3)`` ``theta``."""
    beta, kappa, rho = theta.T
    e = x - (1 + kappa)[:, None, None] * rotate(beta, offset) - ranges.anchor
    return (1 + rho)[:, None] * np.sqrt((e**2).sum(-1) + ranges.depth_difference**2)


def range_rows(x, theta, ranges, offset, columns) -> tuple[np.ndarray, np.ndarray]:
    """Central-difference gradients over sigma of eq. A2 (steps 1e-4 m, 1e-6), in ``x`` ``(B, J,
    2)`` and in the ``theta`` ``columns`` ``(B, J, m)``, zero where masked."""
    grads = []
    for step in [1e-4 * np.eye(2)[i] for i in range(2)]:
        up, down = (slant_range(x + s, theta, ranges, offset) for s in (step, -step))
        grads.append((up - down) / 2e-4)
    for step in [1e-6 * np.eye(3)[c] for c in columns]:
        up, down = (slant_range(x, theta + s, ranges, offset) for s in (step, -step))
        grads.append((up - down) / 2e-6)
    g = np.where(ranges.mask[..., None], np.stack(grads, -1) / ranges.sigma[..., None], 0.0)
    return g[..., :2], g[..., 2:]


def motion_jacobian(motion: Motion, theta: np.ndarray, columns) -> np.ndarray:
    """``(B, 2, m)`` ``dg/dtheta`` of ``g = (1 + kappa) R(beta) Gamma``, differentiated by hand:
    ``(1 + kappa) R(beta + pi/2) Gamma``, ``R(beta) Gamma``, 0."""
    beta, kappa = theta[:, 0], theta[:, 1]
    full = [
        (1 + kappa)[:, None] * rotate(beta + np.pi / 2, motion.displacement),
        rotate(beta, motion.displacement),
        np.zeros_like(motion.displacement),
    ]
    return np.stack([full[c] for c in columns], -1)


def offset_ranges(rng, sc, heard: float = 0.7) -> list[Ranges]:
    """The scenario's ranges with random offsets and about ``heard`` of them received."""
    batch = len(sc.truth)
    return [
        Ranges(
            r.range,
            r.sigma,
            r.anchor,
            r.depth_difference,
            rng.normal(0, 5, (batch, 1, 2)),
            rng.random((batch, 1)) < heard,
        )
        for r in sc.ranges
    ]


def test_without_parameters_the_bound_is_the_white_noise_recursion(rng):
    """No parameter, or all known exactly at zero: ``J_{k+1} = (Q_k + J_k^-1)^-1 + H^T R^-1 H`` with
    ``H = e^T / (r sigma)`` (the module's formula before the parameters), written out here."""
    sc = simulate(rng, batch=5, steps=20, sigma_range=3.0, prior_sigma=20.0)
    ranges = offset_ranges(rng, sc)
    info, reference = np.linalg.inv(sc.prior_cov), [sc.prior_cov]
    for k, (motion, r) in enumerate(zip(sc.motions, ranges)):
        e = sc.truth[:, k + 1, None] - r.offset - r.anchor
        a = np.where(r.mask[..., None], e / (np.sqrt((e**2).sum(-1) + r.depth_difference**2) * r.sigma)[..., None], 0)
        info = np.linalg.inv(motion.covariance + np.linalg.inv(info)) + np.einsum("bji,bjk->bik", a, a)
        reference.append(np.linalg.inv(info))
    white = pcrlb_covariances(sc.prior_cov, sc.motions, sc.truth, ranges)
    np.testing.assert_allclose(white, np.stack(reference, 1), rtol=1e-12)
    known = BiasParameters(PARAMETERS, (0.0, 0.0, 0.0), np.zeros((5, 3)))
    for fractions in (None, list(rng.uniform(0, 1, (20, 5, 1)))):
        heard = with_fractions(ranges, fractions)
        white = pcrlb_covariances(sc.prior_cov, sc.motions, sc.truth, heard)
        empty = pcrlb_covariances(sc.prior_cov, sc.motions, sc.truth, heard, BiasParameters.none(5))
        np.testing.assert_array_equal(empty, white)
        bound = pcrlb_covariances(sc.prior_cov, sc.motions, sc.truth, heard, known)
        np.testing.assert_allclose(bound[..., :2, :2], white, rtol=1e-12)
        np.testing.assert_array_equal(bound[..., 2:, :], 0.0)


def test_parameters_known_exactly_enter_the_models_at_their_true_values(rng):
    """Prior sigma 0 at nonzero truth: the white-noise bound of ranges with offsets ``(1 + kappa)
    R(beta) o`` and sigmas ``sigma / (1 + rho)`` (eq. A2 with ``theta`` known)."""
    sc = simulate(rng, batch=5, steps=15, sigma_range=3.0, prior_sigma=20.0)
    ranges = offset_ranges(rng, sc)
    theta = rng.normal(0, [0.05, 0.02, 0.01], (5, 3))
    known = BiasParameters(PARAMETERS, (0.0, 0.0, 0.0), theta)
    moved = [
        Ranges(
            r.range,
            r.sigma / (1 + theta[:, 2, None]),
            r.anchor,
            r.depth_difference,
            (1 + theta[:, 1, None, None]) * rotate(theta[:, 0], r.offset),
            r.mask,
        )
        for r in ranges
    ]
    bound = pcrlb_covariances(sc.prior_cov, sc.motions, sc.truth, ranges, parameters=known)
    np.testing.assert_allclose(
        bound[..., :2, :2], pcrlb_covariances(sc.prior_cov, sc.motions, sc.truth, moved), rtol=1e-12
    )


@pytest.mark.parametrize("enabled", [("dvl_scale",), ("heading", "dvl_scale", "range_scale")])
def test_linear_gaussian_bound_is_the_augmented_kalman_filter(rng, enabled):
    """Position fixes and ``x_{k+1} = x_k + (1 + kappa) R(beta) Gamma_k + w_k``: exactly linear
    in ``(x, kappa)``; with ``beta`` the bound is the Kalman filter linearized at the true ``theta``
    (its small-noise limit). The augmented KF is written out here; ``kappa`` walks."""
    _, cov, motions, fixes = linear_problem(rng, 5, 30)
    p = len(enabled)
    columns = [PARAMETERS.index(name) for name in enabled]
    truth = rng.normal(0, 0.05, (5, p))
    walk = tuple(1e-3 if name == "dvl_scale" else 0.0 for name in enabled)
    sigma = tuple({"heading": 0.02, "dvl_scale": 0.05, "range_scale": 0.01}[name] for name in enabled)
    parameters = BiasParameters(enabled, sigma, truth, walk)
    theta = np.zeros((5, 3))
    theta[:, columns] = truth
    bound = PosteriorCRLB(cov, parameters=parameters)
    kf = np.zeros((5, 2 + p, 2 + p))
    kf[:, :2, :2], kf[:, 2:, 2:] = cov, np.diag(np.square(sigma))
    h = np.concatenate([np.eye(2), np.zeros((2, p))], 1)
    for motion, fix in zip(motions, fixes):
        f = np.broadcast_to(np.eye(2 + p), kf.shape).copy()
        f[:, :2, 2:] = motion_jacobian(motion, theta, columns)
        noise = np.zeros_like(kf)
        noise[:, :2, :2], noise[:, 2:, 2:] = motion.covariance, np.diag(np.square(walk))
        kf = f @ kf @ np.swapaxes(f, 1, 2) + noise
        gain = kf @ h.T @ np.linalg.inv(h @ kf @ h.T + fix.covariance)
        gain[~fix.mask] = 0.0
        kf = (np.eye(2 + p) - gain @ h) @ kf
        bound.step(motion, np.zeros((5, 2)), fixes=fix)
        np.testing.assert_allclose(bound.joint_covariance, kf, rtol=1e-9, atol=1e-12)
    told = np.array([name != "range_scale" for name in enabled])  # fixes tell beta and kappa, not rho
    assert np.all(bound.parameter_rmse[:, told] < np.array(sigma)[told])
    np.testing.assert_allclose(bound.parameter_rmse[:, ~told], 0.01, rtol=1e-12)


def bias_joint_information(sc, ranges, fractions, sigma, truth, walk) -> np.ndarray:
    """``(B, n, n)`` Fisher information of ``x_0 .. x_K`` and ``theta`` (one per node, ``theta_0 ..
    theta_K`` after the positions, if it walks with the ``(3,)`` per-step sigmas ``walk``): the
    prior, the rows ``[-I, I, -dg/dtheta_k]`` of each step, ``[(1 - alpha) a, alpha a, dh/dtheta]``
    of each range (``theta_{k+1}``), ``[-I, I]`` of each walk step; all at the truth."""
    b, steps = len(sc.truth), len(sc.motions)
    size = 2 * (steps + 1) + 3 * (steps + 1 if walk is not None else 1)

    def at_theta(k: int) -> slice:
        start = 2 * (steps + 1) + (3 * k if walk is not None else 0)
        return slice(start, start + 3)

    full = np.zeros((b, size, size))
    full[:, :2, :2] = np.linalg.inv(sc.prior_cov)
    full[:, at_theta(0), at_theta(0)] = np.diag(1 / np.square(sigma))
    for k, (motion, r) in enumerate(zip(sc.motions, ranges)):
        rows = np.zeros((b, 2, size))
        rows[:, :, 2 * k : 2 * k + 2], rows[:, :, 2 * k + 2 : 2 * k + 4] = -np.eye(2), np.eye(2)
        rows[:, :, at_theta(k)] = -motion_jacobian(motion, truth, [0, 1, 2])
        full += np.swapaxes(rows, 1, 2) @ np.linalg.inv(motion.covariance) @ rows
        alpha = np.ones((b, 1)) if fractions is None else fractions[k]
        x = (1 - alpha[..., None]) * sc.truth[:, k, None] + alpha[..., None] * sc.truth[:, k + 1, None]
        a, c = range_rows(x, truth, r, r.offset if fractions is None else 0 * r.offset, [0, 1, 2])
        rows = np.zeros((b, 1, size))
        rows[:, :, 2 * k : 2 * k + 2] = (1 - alpha[..., None]) * a
        rows[:, :, 2 * k + 2 : 2 * k + 4] = alpha[..., None] * a
        rows[:, :, at_theta(k + 1)] = c
        full += np.swapaxes(rows, 1, 2) @ rows
        if walk is not None:
            rows = np.zeros((b, 3, size))
            rows[:, :, at_theta(k)], rows[:, :, at_theta(k + 1)] = -np.eye(3), np.eye(3)
            full += np.swapaxes(rows, 1, 2) @ np.diag(1 / np.square(walk)) @ rows
    return full, at_theta


@pytest.mark.parametrize(("between", "walk"), [(False, None), (False, (2e-3, 1e-3, 5e-4)), (True, None)])
def test_bias_bound_is_the_inverse_joint_information(rng, between, walk):
    """Eq. A3 (constant or walking ``theta``) and A4 equal the ``(x_k, theta_k)`` block of the
    inverted Fisher information of the first ``k`` steps, built independently with
    finite-difference range gradients and hand-differentiated motions."""
    b, sigma = 4, (0.02, 0.01, 0.005)
    sc = simulate(rng, batch=b, steps=10, sigma_range=2.0, prior_sigma=20.0)
    ranges = offset_ranges(rng, sc)
    truth = rng.normal(0, sigma, (b, 3))
    fractions = list(rng.uniform(0, 1, (10, b, 1))) if between else None
    parameters = BiasParameters(PARAMETERS, sigma, truth, walk)
    bound = pcrlb_covariances(sc.prior_cov, sc.motions, sc.truth, with_fractions(ranges, fractions), parameters)
    for k in range(1, 11):
        first = Scenario(sc.truth[:, : k + 1], sc.motions[:k], sc.ranges[:k], sc.prior_mean, sc.prior_cov)
        full, at_theta = bias_joint_information(first, ranges[:k], fractions and fractions[:k], sigma, truth, walk)
        index = np.r_[2 * k, 2 * k + 1, np.arange(full.shape[1])[at_theta(k)]]
        inverse = np.linalg.inv(full)[:, index[:, None], index]
        scale = np.sqrt(np.einsum("bi,bj->bij", *2 * [np.diagonal(inverse, axis1=1, axis2=2)]))
        np.testing.assert_allclose(bound[:, k] / scale, inverse / scale, rtol=0, atol=1e-7)  # relative to the sigmas


def test_an_unknown_range_scale_raises_the_position_bound_and_is_learnt_from_the_ranges():
    """Fixed seed, 40 slaves, 200 steps, the master circling each (diverse geometry), rho uniform in
    +-1 % (the env's sound-speed error): the position bound is never below the one with rho known
    at its true value and ends well above the white-noise one; rho's bound never grows and shrinks
    with more ranges; rho known (sigma 0) at zero gives the white-noise bound."""
    sc = simulate(np.random.default_rng(11), 40, 200, sigma_range=2.0, prior_sigma=20.0)
    sigma = 0.01 / np.sqrt(3)
    truth = np.random.default_rng(12).uniform(-0.01, 0.01, (40, 1))
    white = pcrlb_covariances(sc.prior_cov, sc.motions, sc.truth, sc.ranges)
    bound = pcrlb_covariances(
        sc.prior_cov, sc.motions, sc.truth, sc.ranges, parameters=BiasParameters(("range_scale",), (sigma,), truth)
    )
    known = pcrlb_covariances(
        sc.prior_cov, sc.motions, sc.truth, sc.ranges, parameters=BiasParameters(("range_scale",), (0.0,), truth)
    )
    position = np.trace(bound[..., :2, :2], axis1=2, axis2=3)
    assert np.all(position >= (1 - 1e-12) * np.trace(known[..., :2, :2], axis1=2, axis2=3))
    ratio = np.sqrt(position / np.trace(white, axis1=2, axis2=3))
    assert ratio[:, -1].mean() > 1.4, ratio[:, -1].mean()
    rho = np.sqrt(bound[..., 2, 2])
    assert np.all(np.diff(rho, axis=1) <= 1e-12 * sigma)
    assert np.all(rho[:, 200] < rho[:, 100]) and np.all(rho[:, 100] < rho[:, 50])
    assert rho[:, -1].mean() < 0.6 * sigma
    at_zero = BiasParameters(("range_scale",), (0.0,), np.zeros((40, 1)))
    known_bound = pcrlb_covariances(sc.prior_cov, sc.motions, sc.truth, sc.ranges, parameters=at_zero)
    np.testing.assert_allclose(known_bound[..., :2, :2], white, rtol=1e-12)


def test_bad_bias_parameters_name_the_argument():
    with pytest.raises(ValueError, match="enabled: must be distinct names"):
        BiasParameters(("range_scale", "heading"), (0.1, 0.1), np.zeros((1, 2)))
    with pytest.raises(ValueError, match="prior_sigma: expected shape"):
        BiasParameters(("heading",), (0.1, 0.1), np.zeros((1, 1)))
    with pytest.raises(ValueError, match="cannot walk"):
        BiasParameters(("heading",), (0.0,), np.zeros((1, 1)), (0.1,))
    parameters = BiasParameters(("heading",), (0.1,), np.zeros((2, 1)), (0.01,))
    with pytest.raises(ValueError, match="parameters: batch size 2"):
        PosteriorCRLB(np.broadcast_to(np.eye(2), (3, 2, 2)), parameters=parameters)
    bound = PosteriorCRLB(np.broadcast_to(np.eye(2), (2, 2, 2)), np.zeros((2, 2)), parameters)
    motion = Motion(np.ones((2, 2)), np.broadcast_to(np.eye(2), (2, 2, 2)))
    with pytest.raises(ValueError, match="fraction < 1: cannot be combined with a random-walk"):
        bound.step(motion, np.ones((2, 2)), dataclasses.replace(Ranges.empty(2, 1), fraction=np.zeros((2, 1))))
