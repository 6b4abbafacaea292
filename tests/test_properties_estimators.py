"""Property-based tests of the estimators' inputs (Hypothesis): any Motion, Ranges, Fixes or prior
either raises a ``ValueError`` naming a field that the documented rules call bad, or is valid and
every estimator steps on it to finite estimates with positive (semi)definite covariances."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from properties import anything, arrays, fast, is_symmetric_psd, junk, maybe_broken, positive_definite

from estimators import (
    DeadReckoning,
    ExtendedKalmanFilter,
    Fixes,
    FullInformationEstimator,
    Motion,
    MovingHorizonEstimator,
    Ranges,
)
from estimators.synthetic import simulate

B, J = 2, 2  #: batch and slots of the generated inputs
RANGE_SHAPES = {"range": (B, J), "sigma": (B, J), "anchor": (B, J, 2), "depth_difference": (B, J)}
RANGE_SHAPES |= {"offset": (B, J, 2), "fraction": (B, J)}


def real(value) -> np.ndarray | None:
    """``value`` as a float array if it is an array of real numbers (bool, int, float), else ``None``."""
    try:
        array = np.asarray(value)
    except ValueError:  # ragged
        return None
    return array.astype(float) if array.dtype.kind in "biuf" else None


def bad_array(value, shape: tuple[int, ...], rule=None) -> bool:
    """Whether ``value`` breaks the documented rules: real numbers of ``shape``, finite, and ``rule``."""
    array = real(value)
    if array is None or array.shape != shape or not np.isfinite(array).all():
        return True
    return rule is not None and not rule(array)


def batch_of(value) -> int | None:
    """``B`` if ``value`` is a valid ``(B, 2)`` array (real, finite), else ``None``."""
    array = real(value)
    if array is None or array.ndim != 2 or array.shape[1] != 2 or not np.isfinite(array).all():
        return None
    return array.shape[0]


def bad_mask(value, shape: tuple[int, ...]) -> bool:
    """Whether ``value`` is not a bool array of ``shape``."""
    array = np.asarray(value, dtype=object) if isinstance(value, list) else np.asarray(value)
    return array.dtype != bool or array.shape != shape


def named_field(error: ValueError) -> str:
    return str(error).split(":")[0]


def assert_raises_naming_one_of(build, bad: set[str]):
    """``build()`` raises a ValueError naming one of ``bad`` if any, else returns its result."""
    if not bad:
        return build()
    with pytest.raises(ValueError) as error:
        build()
    assert named_field(error.value) in bad, str(error.value)
    return None


def covariances(batch: int) -> st.SearchStrategy:
    """Covariances, valid or not: positive definite, any 2x2 of finite numbers (asymmetric,
    indefinite, singular), or broken (shape, NaN/inf, junk)."""
    return st.one_of(
        positive_definite(batch), arrays((batch, 2, 2)), maybe_broken(positive_definite(batch), [(batch, 2), (2, 2)])
    )


def psd(definite: bool):
    return lambda cov: is_symmetric_psd(cov, definite)


MEAN = np.array([[0.0, 0.0], [300.0, -200.0]])
COV = np.broadcast_to(25.0 * np.eye(2), (B, 2, 2)).copy()
STEP = Motion(np.array([[3.0, 1.0], [-2.0, 0.5]]), np.broadcast_to(0.2 * np.eye(2), (B, 2, 2)).copy())


#: a 400 m range to a master 400 m east of each vehicle's prior mean
HEARD = Ranges(
    np.full((B, 1), 400.0),
    np.ones((B, 1)),
    MEAN[:, None] + np.array([400.0, 0.0]),
    np.full((B, 1), 10.0),
    np.zeros((B, 1, 2)),
    np.ones((B, 1), bool),
)


@fast()
@given(displacement=maybe_broken(arrays((B, 2)), [(B, 3), (B,), (B, 2, 1), ()]), covariance=covariances(B))
def test_a_motion_is_valid_or_names_its_bad_field(displacement, covariance):
    rows = batch_of(displacement)
    bad = {"displacement"} if rows is None else set()
    if not bad and bad_array(covariance, (rows, 2, 2), psd(definite=False)):
        bad = {"covariance"}
    motion = assert_raises_naming_one_of(lambda: Motion(displacement, covariance), bad)
    if motion is not None:
        dr = DeadReckoning(np.zeros((motion.batch, 2)), np.broadcast_to(np.eye(2), (motion.batch, 2, 2)))
        np.testing.assert_array_equal(dr.step(motion), motion.displacement)
        np.testing.assert_allclose(dr.cov, np.eye(2) + motion.covariance)
        assert is_symmetric_psd(dr.cov, definite=True)


GOOD_RANGES = {
    "range": arrays((B, J), st.floats(1.0, 1e4)),
    "sigma": arrays((B, J), st.floats(1e-2, 100.0)),
    "anchor": arrays((B, J, 2)),
    "depth_difference": arrays((B, J), st.floats(-100.0, 100.0)),
    "offset": arrays((B, J, 2), st.floats(-1e3, 1e3)),
    "mask": arrays((B, J), st.booleans()).map(lambda a: a.astype(bool)),
    "fraction": st.one_of(st.none(), arrays((B, J), st.floats(0.0, 1.0))),
}


def broken_range_field(name: str) -> st.SearchStrategy:
    """A value that may break field ``name`` of a Ranges: another shape, NaN/inf or any finite
    number (out of its domain: range and sigma <= 0, fraction outside [0, 1]), an int mask, junk."""
    if name == "mask":
        return st.one_of(arrays((B, J), st.integers(0, 1)), arrays((B,), st.booleans()), junk)
    return maybe_broken(arrays(RANGE_SHAPES[name], anything), [(B,), (J, B, 2), (B, J + 1)])


@st.composite
def range_fields(draw) -> dict:
    """The fields of a Ranges, valid (finite, range and sigma > 0, fraction in [0, 1], a bool
    mask) except, in most examples, one of them."""
    fields = {name: draw(strategy) for name, strategy in GOOD_RANGES.items()}
    broken = draw(st.sampled_from([None, *GOOD_RANGES]))
    if broken is not None:
        fields[broken] = draw(broken_range_field(broken))
    return fields


DOMAIN = {
    "range": lambda a: (a > 0).all(),
    "sigma": lambda a: (a > 0).all(),
    "fraction": lambda a: ((a >= 0) & (a <= 1)).all(),
}


def bad_ranges(fields: dict) -> set[str]:
    """The fields of ``fields`` that break the rules of :class:`estimators.Ranges`."""
    if real(fields["range"]) is None or real(fields["range"]).ndim != 2:
        return {"range"}
    b, j = real(fields["range"]).shape
    shapes = {"range": (b, j), "sigma": (b, j), "anchor": (b, j, 2), "depth_difference": (b, j), "offset": (b, j, 2)}
    bad = {name for name, shape in shapes.items() if bad_array(fields[name], shape, DOMAIN.get(name))}
    if fields["fraction"] is not None and bad_array(fields["fraction"], (b, j), DOMAIN["fraction"]):
        bad.add("fraction")
    return bad | ({"mask"} if bad_mask(fields["mask"], (b, j)) else set())


@fast()
@given(fields=range_fields())
def test_ranges_are_valid_or_name_a_bad_field_and_the_filters_take_them(fields):
    ranges = assert_raises_naming_one_of(lambda: Ranges(**fields), bad_ranges(fields))
    if ranges is None:
        return
    for estimator in (
        ExtendedKalmanFilter(MEAN, COV),
        MovingHorizonEstimator(MEAN, COV, window=3, slots=J),
    ):
        for _ in range(2):
            estimate = estimator.step(STEP, ranges)
            assert np.isfinite(estimate).all() and is_symmetric_psd(estimator.cov, definite=True)


@fast()
@given(
    position=maybe_broken(arrays((B, 2)), [(B, 3), (2 * B, 2), ()]),
    covariance=covariances(B),
    mask=st.one_of(
        *[arrays((B,), st.booleans()).map(lambda a: a.astype(bool))] * 3, arrays((B,), st.integers(0, 1)), junk
    ),
)
def test_fixes_are_valid_or_name_a_bad_field_and_the_filters_take_them(position, covariance, mask):
    rows = batch_of(position)
    bad = {"position"} if rows is None else set()
    if not bad:
        bad = {"covariance"} if bad_array(covariance, (rows, 2, 2), psd(definite=True)) else set()
        bad |= {"mask"} if bad_mask(mask, (rows,)) else set()
    fixes = assert_raises_naming_one_of(lambda: Fixes(position, covariance, mask), bad)
    if fixes is None:
        return
    for estimator in (
        ExtendedKalmanFilter(MEAN, COV),
        MovingHorizonEstimator(MEAN, COV, window=2, slots=0, fixes=True),
    ):
        estimate = estimator.step(STEP, fixes=fixes)
        assert np.isfinite(estimate).all() and is_symmetric_psd(estimator.cov, definite=True)


ESTIMATORS = {
    "dr": DeadReckoning,
    "ekf": ExtendedKalmanFilter,
    "mhe": lambda mean, cov: MovingHorizonEstimator(mean, cov, window=2),
    "fie": lambda mean, cov: FullInformationEstimator(mean, cov, backend="fast"),
}


@fast()
@given(
    name=st.sampled_from(sorted(ESTIMATORS)),
    mean=maybe_broken(arrays((B, 2)), [(B, 3), (B,), (1, B, 2)]),
    cov=covariances(B),
)
def test_a_prior_is_valid_or_names_its_bad_field_and_every_estimator_steps_from_it(name, mean, cov):
    rows = batch_of(mean)
    bad = {"mean"} if rows is None else set()
    if not bad and bad_array(cov, (rows, 2, 2), psd(definite=True)):
        bad = {"cov"}
    estimator = assert_raises_naming_one_of(lambda: ESTIMATORS[name](mean, cov), bad)
    if estimator is None:
        return
    for _ in range(2):
        if name == "dr":
            estimator.step(STEP)
        else:
            estimator.step(STEP, HEARD)
    if name == "fie":
        trajectory, _ = estimator.solve()
        assert np.isfinite(trajectory).all()
        return
    assert np.isfinite(estimator.mean).all() and is_symmetric_psd(estimator.cov, definite=name != "dr")


@fast(25)
@given(masks=arrays((6, 3), st.booleans()).map(lambda a: a.astype(bool)), seed=st.integers(0, 2**16))
def test_any_mask_gives_finite_estimates_and_a_vehicle_that_hears_nothing_dead_reckons(masks, seed):
    """Oracle: with every range masked out a vehicle's EKF is dead reckoning (mean ``x_0 + sum d``,
    covariance ``P_0 + sum Q``) and so is its MHE (the window's only terms are the prior and the
    motions, minimal at dead reckoning), whatever the other vehicles hear."""
    sc = simulate(np.random.default_rng(seed), 3, len(masks), sigma_range=2.0)
    ekf, mhe = (
        ExtendedKalmanFilter(sc.prior_mean, sc.prior_cov),
        MovingHorizonEstimator(sc.prior_mean, sc.prior_cov, window=3),
    )
    for motion, ranges, mask in zip(sc.motions, sc.ranges, masks):
        for estimator in (ekf, mhe):
            assert np.isfinite(estimator.step(motion, ranges.with_mask(mask[:, None]))).all()
    deaf = ~masks.any(axis=0)
    reckoned = sc.prior_mean + np.sum([m.displacement for m in sc.motions], axis=0)
    np.testing.assert_allclose(ekf.mean[deaf], reckoned[deaf], atol=1e-9)
    np.testing.assert_allclose(ekf.cov[deaf], (sc.prior_cov + np.sum([m.covariance for m in sc.motions], axis=0))[deaf])
    np.testing.assert_allclose(mhe.mean[deaf], reckoned[deaf], atol=1e-6)
