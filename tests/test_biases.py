"""Bias-aware estimation: augmented EKF, MHE and full information with shared parameters."""

from dataclasses import replace

import numpy as np
import pytest
from scipy.stats import chi2

from estimators import (
    PARAMETERS,
    BiasModel,
    BiasParameters,
    ExtendedKalmanFilter,
    Fixes,
    FullInformationEstimator,
    Motion,
    MovingHorizonEstimator,
    Ranges,
    pcrlb_covariances,
)

FLOOR = 1e-6  # the estimators' default process floor, m^2


def spd(rng, batch, scale):
    a = rng.normal(0, 1, (batch, 2, 2))
    return scale * (a @ np.swapaxes(a, 1, 2) + np.eye(2))


def test_mhe_with_a_dvl_scale_parameter_is_the_augmented_kalman_filter_on_a_linear_problem(rng):
    """Position fixes and a DVL scale factor: ``x' = x + (1 + kappa) Gamma + w`` is linear in
    ``(x, kappa)``, so the MHE's newest node and parameter must be the augmented Kalman filter's,
    which the test writes out itself."""
    batch, steps, sigma_kappa = 5, 14, 0.05
    biases = BiasModel(dvl_scale=sigma_kappa)
    mean0, cov0 = rng.normal(0, 10, (batch, 2)), spd(rng, batch, 4.0)
    mhe = MovingHorizonEstimator(mean0, cov0, window=4, slots=0, fixes=True, biases=biases)
    fie = FullInformationEstimator(mean0, cov0, slots=0, fixes=True, biases=biases, backend="fast")
    x = np.concatenate([mean0, np.zeros((batch, 1))], 1)
    p = np.zeros((batch, 3, 3))
    p[:, :2, :2], p[:, 2, 2] = cov0, sigma_kappa**2
    for _ in range(steps):
        motion = Motion(rng.normal(0, 20, (batch, 2)), spd(rng, batch, 0.5))
        fixes = Fixes(rng.normal(0, 50, (batch, 2)), spd(rng, batch, 3.0), rng.uniform(size=batch) < 0.7)
        f = np.broadcast_to(np.eye(3), (batch, 3, 3)).copy()
        f[:, :2, 2] = motion.displacement
        x = np.einsum("bij,bj->bi", f, x) + np.concatenate([motion.displacement, np.zeros((batch, 1))], 1)
        q = np.zeros((batch, 3, 3))
        q[:, :2, :2] = motion.covariance + FLOOR * np.eye(2)
        p = f @ p @ np.swapaxes(f, 1, 2) + q
        s = p[:, :2, :2] + fixes.covariance
        gain = p[:, :, :2] @ np.linalg.inv(s) * fixes.mask[:, None, None]
        x = x + np.einsum("bij,bj->bi", gain, fixes.position - x[:, :2])
        p = p - gain @ p[:, :2, :]
        mhe.step(motion, fixes=fixes)
        fie.step(motion, fixes=fixes)
    np.testing.assert_allclose(mhe.state, x, atol=1e-8)
    np.testing.assert_allclose(mhe.state_cov, p, rtol=1e-8, atol=1e-12)
    trajectory, status = fie.solve()
    assert (status == 0).all()
    np.testing.assert_allclose(trajectory[:, -1], x[:, :2], atol=1e-8)
    np.testing.assert_allclose(fie.parameters, x[:, 2:], atol=1e-10)


def biased_world(rng, batch, steps, *, heading=0.01745, scale=0.003, rho=0.00577, drift=0.0, dt=15.0):
    """Slaves on curved paths whose compass, DVL and sound speed carry constant errors drawn from
    their priors (default: 1 deg, 0.3 %, 1 % / sqrt 3), a master circling each at 400 m and
    pinging every node (range at the node); with ``drift`` (m per m, per axis) the master's
    broadcast position is off by a drift vector drawn from it times the 12 m per step it broadcasts
    it has travelled."""
    b, s, r = rng.normal(0, heading, batch), rng.normal(0, scale, batch), rng.normal(0, rho, batch)
    d = rng.normal(0, drift, (batch, 2))
    true = {"heading": -b, "dvl_scale": 1 / (1 + s) - 1, "range_scale": r, "drift_x_0": d[:, 0], "drift_y_0": d[:, 1]}
    pos, phi, speed = rng.uniform(-100, 100, (batch, 2)), rng.uniform(-np.pi, np.pi, batch), 1.5
    sigma_v, sigma_phi, sigma_r = 0.01, np.deg2rad(2.0), 1.0
    truth, motions, ranges = [pos.copy()], [], []
    for k in range(steps):
        phi = phi + np.deg2rad(0.5) * dt * np.sin(0.01 * k)
        step = dt * speed * np.stack([np.cos(phi), np.sin(phi)], -1)
        pos = pos + step
        measured_phi, measured_v = phi + b, speed * (1 + s)
        var_along, var_across = (dt * sigma_v) ** 2, (dt * measured_v * sigma_phi) ** 2
        u = np.stack([np.cos(measured_phi), np.sin(measured_phi)], -1)
        n = np.stack([-u[:, 1], u[:, 0]], -1)
        cov = var_along * u[:, :, None] * u[:, None] + var_across[:, None, None] * n[:, :, None] * n[:, None]
        noise = np.einsum("bij,bj->bi", np.linalg.cholesky(cov), rng.normal(size=(batch, 2)))
        motions.append(Motion(dt * measured_v[:, None] * u + noise, cov))
        angle = 0.03 * (k + 1)
        anchor = pos + 400 * np.stack([np.cos(angle), np.sin(angle)], -1)
        slant = np.sqrt(((pos - anchor) ** 2).sum(-1) + 30.0**2)
        z = (1 + r) * slant + sigma_r * rng.normal(size=batch)
        travelled = np.full((batch, 1), 12.0 * (k + 1))
        ranges.append(
            Ranges(
                z[:, None], np.full((batch, 1), sigma_r), (anchor + travelled * d)[:, None], np.full((batch, 1), 30.0),
                np.zeros((batch, 1, 2)), np.ones((batch, 1), bool), travelled=travelled,
            )
        )  # fmt: skip
        truth.append(pos.copy())
    model = BiasModel(heading, scale, rho, master_drift=drift)
    return np.stack(truth, 1), motions, ranges, model, model.select(true)


@pytest.mark.parametrize("drift", [0.0, 0.003])
def test_bias_aware_filters_learn_the_biases_and_are_consistent_where_white_noise_ones_are_not(rng, drift):
    """A long synthetic run with every bias (and the master's drift) drawn from its prior: the
    augmented EKF and the MHE recover the parameters within their reported sigmas and their mean
    NEES lies in its 99.9 % chi-square band; the same filters told only white noise are overconfident."""
    batch, steps = 200, 150
    truth, motions, ranges, model, theta = biased_world(rng, batch, steps, drift=drift)
    prior = truth[:, 0] + 5.0 * rng.normal(size=(batch, 2)), np.broadcast_to(25.0 * np.eye(2), (batch, 2, 2))
    ekf = ExtendedKalmanFilter(*prior, biases=model)
    mhe = MovingHorizonEstimator(*prior, window=6, biases=model)
    white = ExtendedKalmanFilter(*prior)
    for motion, r in zip(motions, ranges):
        for f in (ekf, mhe, white):
            f.step(motion, r)
    lo, hi = chi2.ppf([0.0005, 0.9995], 2 * batch) / batch
    for f in (ekf, mhe):
        error = f.mean - truth[:, -1]
        nees = np.einsum("bi,bi->b", error, np.linalg.solve(f.cov, error[..., None])[..., 0]).mean()
        assert lo <= nees <= hi, (type(f).__name__, nees)
        z = (f.parameters - theta) / np.sqrt(np.diagonal(f.parameter_cov, axis1=1, axis2=2))
        assert np.all(np.abs(z.mean(0)) < 4 / np.sqrt(batch) * np.sqrt(np.mean(z**2, 0)) + 0.3)
        assert np.all(np.mean(z**2, 0) < 2.0)
    # the range scale is learned: its posterior sigma is well below its prior
    assert np.sqrt(ekf.parameter_cov[:, 2, 2]).mean() < 0.7 * model.range_scale
    error = white.mean - truth[:, -1]
    assert np.einsum("bi,bi->b", error, np.linalg.solve(white.cov, error[..., None])[..., 0]).mean() > 3 * hi


def test_drift_aware_ekf_covariance_is_the_posterior_crlb_of_the_augmented_state(rng):
    """Accurate ranges from 400 m and a 5 m prior: the models are nearly linear at the filter's
    estimates, so the EKF's covariance of position, sensor parameters and the master's drift is the
    information bound along the truth (:mod:`estimators.pcrlb`, information form, its own drift
    Jacobian): to 1 % on average, 6 % for each vehicle; and the drift is learned only in part
    (weakly observable here)."""
    batch, steps, drift = 100, 150, 0.003
    truth, motions, ranges, model, theta = biased_world(rng, batch, steps, drift=drift)
    prior = truth[:, 0] + 5.0 * rng.normal(size=(batch, 2)), np.broadcast_to(25.0 * np.eye(2), (batch, 2, 2))
    ekf = ExtendedKalmanFilter(*prior, biases=model)
    for motion, r in zip(motions, ranges):
        ekf.step(motion, r)
    sigmas = tuple(getattr(model, name) for name in PARAMETERS)
    parameters = BiasParameters(PARAMETERS, sigmas, theta[:, :3], drift_sigma=drift, masters=1)
    bound = pcrlb_covariances(prior[1], motions, truth, ranges, parameters)[:, -1]

    def correlation(cov):
        sigma = np.sqrt(np.diagonal(cov, axis1=-2, axis2=-1))
        return cov / sigma[..., :, None] / sigma[..., None, :]

    variances = [np.diagonal(c, axis1=1, axis2=2) for c in (ekf.state_cov, bound)]
    np.testing.assert_allclose(*variances, rtol=0.06)  # each vehicle: linearized at its estimate
    np.testing.assert_allclose(*(v.mean(0) for v in variances), rtol=0.01)
    np.testing.assert_allclose(correlation(ekf.state_cov.mean(0)), correlation(bound.mean(0)), atol=0.01)
    learned = np.sqrt(np.diagonal(bound[:, 5:, 5:], axis1=1, axis2=2))
    assert np.all((learned > 0.5 * drift) & (learned < 0.95 * drift))


@pytest.mark.parametrize("drift", [0.0, 0.003])
def test_mhe_with_parameters_equals_full_information_over_the_whole_history(rng, drift):
    """With a window longer than the history the MHE solves the full-information problem (eq. 18)
    with the same shared parameters, so their newest node and parameters agree."""
    truth, motions, ranges, model, _ = biased_world(rng, 6, 9, drift=drift)
    prior = truth[:, 0] + 5.0 * rng.normal(size=(6, 2)), np.broadcast_to(25.0 * np.eye(2), (6, 2, 2))
    mhe = MovingHorizonEstimator(*prior, window=20, biases=model)
    fie = FullInformationEstimator(*prior, biases=model, backend="fast")
    for motion, r in zip(motions, ranges):
        mhe.step(motion, r)
        fie.step(motion, r)
    trajectory, status = fie.solve(guess=mhe.trajectory)
    assert (status == 0).all() and (mhe.status == 0).all()
    np.testing.assert_allclose(mhe.trajectory, trajectory, atol=1e-6)
    np.testing.assert_allclose(mhe.parameters, fie.parameters, atol=1e-9)


@pytest.mark.parametrize("huber, drift", [(None, 0.0), (1.5, 0.0), (None, 0.003)])
def test_fast_backend_equals_ipopt_with_bias_parameters(rng, huber, drift):
    truth, motions, ranges, model, _ = biased_world(rng, 3, 7, drift=drift)
    prior = truth[:, 0] + 5.0 * rng.normal(size=(3, 2)), np.broadcast_to(25.0 * np.eye(2), (3, 2, 2))
    fast, ipopt = (
        FullInformationEstimator(*prior, biases=model, backend=name, huber=huber) for name in ("fast", "casadi")
    )
    for motion, r in zip(motions, ranges):
        for f in (fast, ipopt):
            f.step(motion, r)
    (a, status_a), (b, status_b) = fast.solve(), ipopt.solve()
    assert (status_a == 0).all() and (status_b == 0).all()
    np.testing.assert_allclose(a, b, atol=1e-6)
    np.testing.assert_allclose(fast.parameters, ipopt.parameters, atol=1e-8)


def test_huber_window_recovers_from_a_gate_lock_out(rng):
    """A prior 60 m off with a 2 m sigma: the gate then rejects every range (NIS ~ 900), and with
    the gate's mask in the window the MHE never comes back; with the Huber loss the window keeps
    weighing the ranges (each pulls with at most the threshold) and the estimate comes back."""
    truth, motions, ranges, _, _ = biased_world(rng, 20, 100, heading=1e-9, scale=1e-9, rho=1e-9)
    prior = truth[:, 0] + 60.0 / np.sqrt(2), np.broadcast_to(4.0 * np.eye(2), (20, 2, 2))
    gated, robust = (MovingHorizonEstimator(*prior, window=6, gate=9.0, huber=h) for h in (None, 3.0))
    for motion, r in zip(motions, ranges):
        gated.step(motion, r)
        robust.step(motion, r)
    assert np.median(np.linalg.norm(gated.mean - truth[:, -1], axis=1)) > 30.0
    assert np.median(np.linalg.norm(robust.mean - truth[:, -1], axis=1)) < 10.0


@pytest.mark.parametrize("window", [1, 2, 6])
def test_readmission_brings_gated_filters_back_from_a_lock_out(rng, window):
    """The lock-out above, gated: after ``readmit_after`` rejections in a row the EKF and the MHE
    take the ranges back and return to the truth; without it the EKF stays lost. (A window of 1
    puts the MHE's inflation into its arrival cost, longer ones into the window's process noise.)"""
    truth, motions, ranges, _, _ = biased_world(rng, 20, 100, heading=1e-9, scale=1e-9, rho=1e-9)
    prior = truth[:, 0] + 60.0 / np.sqrt(2), np.broadcast_to(4.0 * np.eye(2), (20, 2, 2))
    locked = ExtendedKalmanFilter(*prior, gate=9.0)
    ekf = ExtendedKalmanFilter(*prior, gate=9.0, readmit_after=3)
    mhe = MovingHorizonEstimator(*prior, window=window, gate=9.0, readmit_after=3)
    for motion, r in zip(motions, ranges):
        for f in (locked, ekf, mhe):
            f.step(motion, r)
    assert np.median(np.linalg.norm(locked.mean - truth[:, -1], axis=1)) > 30.0
    for f in (ekf, mhe):
        assert np.median(np.linalg.norm(f.mean - truth[:, -1], axis=1)) < 5.0


def test_the_mhe_puts_a_readmission_on_the_step_into_the_previous_node(rng):
    """The position variance the newest node's filter adds on re-admitting a range at node ``k``
    is in the window's process covariance of the step into node ``k - 1``, and nowhere else."""
    truth, motions, ranges, _, _ = biased_world(rng, 20, 30, heading=1e-9, scale=1e-9, rho=1e-9)
    prior = truth[:, 0] + 60.0 / np.sqrt(2), np.broadcast_to(4.0 * np.eye(2), (20, 2, 2))
    mhe = MovingHorizonEstimator(*prior, window=6, gate=9.0, readmit_after=3)
    k = 0  # the node just added
    while not mhe.inflation.any():
        mhe.step(motions[k], ranges[k])
        k += 1
    assert 3 <= k < 6 and (mhe.inflation > 0).sum() > 10  # a full run first; the window not yet full
    for node in range(1, k + 1):
        extra = mhe.inflation[:, None, None] * np.eye(2) if node == k - 1 else 0.0
        np.testing.assert_allclose(mhe._ring.process_cov[mhe._ring.row(node)], motions[node - 1].covariance + extra)


def test_a_burst_of_outliers_is_never_readmitted(rng):
    """Eight early detections in a row (an interference burst: each a random fraction of the
    true range) against ``readmit_after=4``: they disagree with one another, so none is used, and
    every estimate is bit for bit the one without re-admission."""
    truth, motions, ranges, model, _ = biased_world(rng, 10, 40)
    fractions = iter(rng.uniform(0.05, 0.95, (8, 10, 1)))
    burst = [replace(r, range=r.range * next(fractions)) if 20 <= k < 28 else r for k, r in enumerate(ranges)]
    prior = truth[:, 0], np.broadcast_to(4.0 * np.eye(2), (10, 2, 2))
    for kind, options in (ExtendedKalmanFilter, {}), (MovingHorizonEstimator, {"window": 6}):
        plain, readmitting = (kind(*prior, gate=9.0, biases=model, readmit_after=k, **options) for k in (None, 4))
        for k, (motion, r) in enumerate(zip(motions, burst)):
            plain.step(motion, r)
            readmitting.step(motion, r)
            if 20 <= k < 28:
                assert not readmitting.used.any()
            np.testing.assert_array_equal(readmitting.state, plain.state)
            np.testing.assert_array_equal(readmitting.state_cov, plain.state_cov)


def test_bias_model_validates_and_orders_its_parameters():
    model = BiasModel(range_scale=0.01, heading=0.02)
    assert model.names == ("heading", "range_scale") and model.index == (0, -1, 1)
    np.testing.assert_allclose(model.prior_cov(), np.diag([0.02**2, 0.01**2]))
    for bad in ({"heading": -1.0}, {"dvl_scale": float("nan")}, {"range_scale": float("inf")}, {"random_walk": True}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            BiasModel(**bad)


def test_the_masters_drift_follows_the_sensor_parameters_one_pair_per_master():
    """Slot ``j`` is master ``j % M``'s (the paired model's second set of slots in the same order);
    the drift never walks; slots that are not whole sets of one per master are refused."""
    model = BiasModel(heading=0.02, range_scale=0.01, random_walk=0.1, master_drift=0.001, masters=2)
    assert model.names == ("heading", "range_scale", "drift_x_0", "drift_y_0", "drift_x_1", "drift_y_1")
    np.testing.assert_array_equal(model.drift_columns(4), [2, 4, 2, 4])
    np.testing.assert_allclose(np.diag(model.walk_cov()), [0.1 * 0.02**2, 0.1 * 0.01**2, 0, 0, 0, 0])
    np.testing.assert_allclose(np.diag(model.prior_cov())[2:], 0.001**2)
    with pytest.raises(ValueError, match="3 slots"):
        model.drift_columns(3)
    for bad in ({"masters": 0}, {"masters": 1.5}, {"master_drift": -0.1}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            BiasModel(**bad)
