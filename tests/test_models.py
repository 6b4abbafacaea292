"""Process and measurement models against independent derivations."""

import casadi as ca
import numpy as np
import pytest

from estimators import Motion, Ranges, compose_motions, dvl_motion, paired_ranges
from estimators.models import Corrections, bias_covariance, range_residual, slot_residuals


def test_dvl_motion_is_eq_1_and_its_covariance_matches_monte_carlo(rng):
    speed, heading, dt = np.array([2.0, 1.0]), np.array([0.3, -2.0]), 10.0
    m = dvl_motion(speed, heading, dt, 0.05, np.deg2rad(2.0))
    np.testing.assert_allclose(m.displacement, dt * speed[:, None] * np.stack([np.cos(heading), np.sin(heading)], -1))
    v = speed + rng.normal(0, 0.05, (200_000, 2))
    phi = heading + rng.normal(0, np.deg2rad(2.0), (200_000, 2))
    samples = dt * v[..., None] * np.stack([np.cos(phi), np.sin(phi)], -1)
    for b in range(2):
        np.testing.assert_allclose(np.cov(samples[:, b].T), m.covariance[b], rtol=0.03, atol=1e-3)


def test_compose_motions_adds_displacements_and_covariances():
    a = dvl_motion(np.ones(1), np.zeros(1), 1.0, 0.1, 0.1)
    b = dvl_motion(np.ones(1), np.full(1, np.pi / 2), 1.0, 0.1, 0.1)
    c = compose_motions([a, b])
    np.testing.assert_allclose(c.displacement, [[1.0, 1.0]], atol=1e-12)
    np.testing.assert_allclose(c.covariance, a.covariance + b.covariance)
    with pytest.raises(ValueError, match="motions"):
        compose_motions([])


def _slot(rng, b):
    return {
        "range": rng.uniform(50, 500, b),
        "sigma": rng.uniform(0.5, 5, b),
        "anchor_x": rng.normal(0, 300, b),
        "anchor_y": rng.normal(0, 300, b),
        "depth_difference": rng.normal(0, 30, b),
        "offset_x": rng.normal(0, 5, b),
        "offset_y": rng.normal(0, 5, b),
        "travelled": rng.uniform(0, 8000, b),
    }


@pytest.mark.parametrize("model", ["range", "squared"])
@pytest.mark.parametrize(
    "index, drift",
    [((-1, -1, -1), -1), ((0, 1, 2), -1), ((0, -1, 1), -1), ((-1, 0, -1), -1), ((-1, -1, -1), 0), ((0, 1, 2), 3)],
)
def test_compiled_residual_and_gradient_are_the_model_and_its_casadi_derivative(rng, model, index, drift):
    """slot_residuals (the EKF's) against CasADi's automatic derivative of range_residual (the MHE's),
    with the sensor parameters of ``index`` and the master's drift at column ``drift`` (-1: none)."""
    b, p = 6, sum(i >= 0 for i in index) + 2 * (drift >= 0)
    slot, x = _slot(rng, b), rng.normal(0, 300, (b, 2))
    state = np.concatenate([x, rng.normal(0, 0.03, (b, p))], 1)
    fields = (
        slot["range"][:, None],
        slot["sigma"][:, None],
        np.stack([slot["anchor_x"], slot["anchor_y"]], -1)[:, None],
        slot["depth_difference"][:, None],
        np.stack([slot["offset_x"], slot["offset_y"]], -1)[:, None],
        slot["travelled"][:, None],
    )
    r, grad = slot_residuals(state, index, drift, fields, 0, model == "squared")
    z = ca.SX.sym("z", 2 + p)

    def theta(i):
        return z[2 + i] if i >= 0 else 0.0

    c = Corrections(ca.cos(theta(index[0])), ca.sin(theta(index[0])), 1 + theta(index[1]), 1 + theta(index[2]))
    d = (z[2 + drift], z[3 + drift]) if drift >= 0 else None
    for row in range(b):
        sensors = max(index) >= 0
        expr = range_residual(z[0], z[1], {k: v[row] for k, v in slot.items()}, model, c if sensors else None, d)
        value, jac = ca.Function("f", [z], [expr, ca.jacobian(expr, z)])(state[row])
        np.testing.assert_allclose(r[row], float(value), rtol=1e-12)
        np.testing.assert_allclose(grad[row], np.asarray(jac).ravel(), rtol=1e-9, atol=1e-12)


def test_range_scale_and_corrected_offset_are_the_true_slant_distance(rng):
    """A range measured at assumed/true sound speed 1 + rho from a slave whose dead-reckoned
    offset came from a compass off by b and a DVL off by s: the residual at the true parameters is 0."""
    slot, x = _slot(rng, 4), rng.normal(0, 300, (4, 2))
    b, s, rho = np.deg2rad(2.0), 0.01, -0.007
    true_offset = np.stack([slot["offset_x"], slot["offset_y"]], -1)
    rot = np.array([[np.cos(b), -np.sin(b)], [np.sin(b), np.cos(b)]])
    measured = (1 + s) * true_offset @ rot.T  # what the compass and DVL report
    slot["offset_x"], slot["offset_y"] = measured[:, 0], measured[:, 1]
    anchor = np.stack([slot["anchor_x"], slot["anchor_y"]], -1)
    slant = np.sqrt(((x - true_offset - anchor) ** 2).sum(-1) + slot["depth_difference"] ** 2)
    slot["range"] = (1 + rho) * slant
    c = Corrections(np.cos(-b), np.sin(-b), 1 / (1 + s), 1 + rho)
    np.testing.assert_allclose(range_residual(x[:, 0], x[:, 1], slot, "range", c), 0.0, atol=1e-9)
    assert np.all(np.abs(range_residual(x[:, 0], x[:, 1], slot, "range")) > 1e-3)


def test_range_model_is_the_slant_distance_at_reception(rng):
    slot, x = _slot(rng, 4), rng.normal(0, 300, (4, 2))
    reception = x - np.stack([slot["offset_x"], slot["offset_y"]], -1)
    anchor = np.stack([slot["anchor_x"], slot["anchor_y"]], -1)
    slant = np.sqrt(((reception - anchor) ** 2).sum(-1) + slot["depth_difference"] ** 2)
    np.testing.assert_allclose(range_residual(x[:, 0], x[:, 1], slot, "range"), (slant - slot["range"]) / slot["sigma"])
    squared = range_residual(x[:, 0], x[:, 1], slot, "squared")
    np.testing.assert_allclose(squared, (slant**2 - slot["range"] ** 2) / (2 * slot["range"] * slot["sigma"]))


def test_paired_ranges_carry_the_previous_ping_forward_eq_4():
    prev = Ranges.empty(1, 1).with_mask(np.ones((1, 1), bool))
    cur = Ranges.empty(1, 1)
    motion = Motion(np.array([[3.0, -1.0]]), np.zeros((1, 2, 2)))
    paired = paired_ranges(cur, prev, motion)
    assert paired.slots == 2
    np.testing.assert_array_equal(paired.offset[0, 1], [3.0, -1.0])
    np.testing.assert_array_equal(paired.mask, [[False, True]])


def test_bias_covariance_is_that_of_a_random_scale_factor_and_compass_bias(rng):
    """Monte Carlo: a displacement measured with a DVL scale error s and a compass bias b is off by
    ``(1 + s) R(b) Gamma - Gamma``; its covariance is :func:`bias_covariance` to first order."""
    gamma = np.array([[20.0, -5.0], [-3.0, 12.0]])
    sigma_s, sigma_b = 0.01, np.deg2rad(1.0)
    s, b = rng.normal(0, sigma_s, 400_000), rng.normal(0, sigma_b, 400_000)
    for row in range(2):
        gx, gy = gamma[row]
        err = np.stack(
            [(1 + s) * (np.cos(b) * gx - np.sin(b) * gy) - gx, (1 + s) * (np.sin(b) * gx + np.cos(b) * gy) - gy]
        )
        np.testing.assert_allclose(np.cov(err), bias_covariance(gamma, sigma_s, sigma_b)[row], rtol=0.02, atol=1e-4)
