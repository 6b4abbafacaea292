"""Process and measurement models against independent derivations."""

import numpy as np
import pytest

from estimators import Motion, Ranges, compose_motions, dvl_motion, paired_ranges
from estimators.ekf import slot_residual
from estimators.models import range_residual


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
    }


@pytest.mark.parametrize("model", ["range", "squared"])
def test_ekf_residual_is_the_model_and_its_gradient_matches_finite_differences(rng, model):
    slot, x = _slot(rng, 6), rng.normal(0, 300, (6, 2))
    fields = [slot[k] for k in ("range", "sigma", "anchor_x", "anchor_y", "depth_difference", "offset_x", "offset_y")]
    r, *a = np.array([slot_residual(*x[b], *(f[b] for f in fields), model == "squared") for b in range(6)]).T
    np.testing.assert_allclose(r, range_residual(*x.T, slot, model), rtol=1e-13)
    for k in range(2):
        step = np.zeros(2)
        step[k] = 1e-5
        fd = (range_residual(*(x + step).T, slot, model) - range_residual(*(x - step).T, slot, model)) / 2e-5
        np.testing.assert_allclose(a[k], fd, rtol=1e-6, atol=1e-9)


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
