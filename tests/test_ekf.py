"""The EKF against a textbook Kalman filter on a linear problem, and its outlier gate."""

import numpy as np
import pytest
from conftest import subset
from scipy.optimize import least_squares
from scipy.stats import chi2

from estimators import (
    BiasModel,
    ExtendedKalmanFilter,
    Fixes,
    FullInformationEstimator,
    Motion,
    Ranges,
    SolveStatus,
)
from estimators.ekf import FilterUpdate, RejectionRuns, augmented_prior, offset_misfit, predict_update, update_ranges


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


def one_range(anchor: list[float], depth_difference: float = 0.0, rows: int = 1) -> Ranges:
    """A heard 100 m range to ``anchor`` in every one of ``rows`` rows."""
    return Ranges(
        range=np.full((rows, 1), 100.0),
        sigma=np.ones((rows, 1)),
        anchor=np.broadcast_to(anchor, (rows, 1, 2)),
        depth_difference=np.full((rows, 1), depth_difference),
        offset=np.zeros((rows, 1, 2)),
        mask=np.ones((rows, 1), bool),
    )


def test_range_update_is_float_for_integer_input_and_skips_a_slot_at_its_anchor():
    """An integer prior is updated in floating point (not truncated); an estimate exactly at the
    anchor, where the range's gradient is undefined, leaves the slot unused instead of failing."""
    mean, cov = np.zeros((1, 2), int), np.eye(2, dtype=int)[None] * 100
    updated, _, used, *_ = update_ranges(mean, cov, one_range([30.5, 0.0]))
    expected, *_ = update_ranges(mean.astype(float), cov.astype(float), one_range([30.5, 0.0]))
    np.testing.assert_array_equal(updated, expected)
    assert used.all() and updated[0, 0] != round(updated[0, 0])
    at_anchor, cov_after, used, *_ = update_ranges(np.zeros((1, 2)), 100.0 * np.eye(2)[None], one_range([0.0, 0.0]))
    assert not used.any()
    np.testing.assert_array_equal(at_anchor, 0.0)
    np.testing.assert_array_equal(cov_after, 100.0 * np.eye(2)[None])


def test_range_update_with_another_batch_raises_a_clear_error():
    with pytest.raises(ValueError, match="the ranges' batch"):
        update_ranges(np.zeros((4, 2)), np.broadcast_to(np.eye(2), (4, 2, 2)), one_range([30.0, 0.0], rows=1))


@pytest.mark.parametrize("model", ["range", "squared"])
def test_pings_between_nodes_update_to_the_one_step_full_information_solution(rng, model):
    """Linearized at the optimum of the one-step full-information problem (prior, motion, two
    pings heard part-way through the step; DVL-scale and range-scale parameters, in which the
    motion is linear), the delayed-state update returns that optimum: at it, the linearized
    problem it solves has the same stationary point."""
    batch, floor = 5, 1e-6
    biases = BiasModel(dvl_scale=0.02, range_scale=0.01)
    mean, cov = rng.normal(0, 20, (batch, 2)), np.tile([[30.0, 5.0], [5.0, 20.0]], (batch, 1, 1))
    motion = Motion(rng.normal(0, 15, (batch, 2)), np.tile([[4.0, 1.0], [1.0, 2.0]], (batch, 1, 1)))
    anchor = mean[:, None] + rng.normal(0, 300, (batch, 2, 2))
    ranges = Ranges(
        np.linalg.norm(mean[:, None] - anchor, axis=-1) + rng.normal(0, 5, (batch, 2)),
        np.full((batch, 2), 2.0),
        anchor,
        np.full((batch, 2), 10.0),
        rng.normal(0, 5, (batch, 2, 2)),
        np.ones((batch, 2), bool),
        rng.uniform(0.1, 0.9, (batch, 2)),
    )
    fie = FullInformationEstimator(mean, cov, slots=2, range_model=model, biases=biases, process_floor=floor)
    fie.step(motion, ranges)
    trajectory, status = fie.solve()
    assert (status == SolveStatus.OK).all()
    optimum = np.concatenate([trajectory[:, 1], fie.parameters], 1)
    state, state_cov = augmented_prior(mean, cov, biases)
    point = trajectory[:, 0], optimum
    updated, _, used, *_ = predict_update(state, state_cov, motion, ranges, model, None, biases, floor, point)
    assert used.all()
    np.testing.assert_allclose(updated, optimum, atol=1e-7)


def far_range(mean: np.ndarray, anchor: np.ndarray, excess: float, fraction: float = 1.0) -> Ranges:
    """One range per row from ``anchor`` ``(B, 2)``, ``excess`` m longer than the slant range at
    ``mean`` (depth difference 30 m, sigma 1 m), received at ``fraction`` of the step."""
    batch = len(mean)
    slant = np.sqrt(((mean - anchor) ** 2).sum(-1) + 30.0**2)
    return Ranges(
        (slant + excess)[:, None], np.ones((batch, 1)), anchor[:, None], np.full((batch, 1), 30.0),
        np.zeros((batch, 1, 2)), np.ones((batch, 1), bool), np.full((batch, 1), fraction),
    )  # fmt: skip


def test_a_run_of_agreeing_rejections_ends_in_the_kalman_update_that_brings_its_last_range_to_the_gate(rng):
    """A filter 30 m off with a 2 m sigma, exact ranges from anchors 1 km away: the first two are
    rejected (it only predicts); the third, which with them fits one common offset, is used, and
    the step is the textbook EKF update (written out here) with the predicted covariance plus
    ``q I``, ``q`` solved from its innovation so that its NIS is the gate."""
    batch, gate = 4, 9.0
    truth, cov = rng.normal(0, 10, (batch, 2)), np.tile([[4.0, 1.0], [1.0, 3.0]], (batch, 1, 1))
    mean = truth + [24.0, -18.0]
    motion = Motion(rng.normal(0, 10, (batch, 2)), np.tile(0.5 * np.eye(2), (batch, 1, 1)))
    f = ExtendedKalmanFilter(mean, cov, gate=gate, readmit_after=3)
    for step in range(3):
        x, p, truth = mean + motion.displacement, cov + motion.covariance, truth + motion.displacement
        angle = np.arctan2(-18.0, 24.0) + 0.5 * (step - 1) + rng.normal(0, 0.05, batch)  # near the offset
        anchor = truth + 1000.0 * np.stack([np.cos(angle), np.sin(angle)], -1)
        ranges = far_range(truth, anchor, 0.0)
        f.step(motion, ranges)
        if step < 2:
            assert not f.used.any() and not f.inflation.any()
            np.testing.assert_allclose(f.mean, x, atol=1e-12)
            mean, cov = x, p
    delta = x - anchor
    predicted = np.sqrt((delta**2).sum(-1) + 30.0**2)
    h = delta / predicted[:, None]
    innovation = ranges.range[:, 0] - predicted
    q = (innovation**2 / gate - np.einsum("bi,bij,bj->b", h, p, h) - 1.0) / (h**2).sum(-1)
    p_inflated = p + q[:, None, None] * np.eye(2)
    s = np.einsum("bi,bij,bj->b", h, p_inflated, h) + 1.0
    np.testing.assert_allclose(innovation**2 / s, gate)
    gain = np.einsum("bij,bj->bi", p_inflated, h) / s[:, None]
    i_kh = np.eye(2) - gain[:, :, None] * h[:, None, :]
    assert f.used.all()
    np.testing.assert_allclose(f.inflation, q, rtol=1e-9)
    np.testing.assert_allclose(f.mean, x + gain * innovation[:, None], atol=1e-8)
    np.testing.assert_allclose(f.cov, i_kh @ p_inflated, atol=1e-7)
    np.testing.assert_allclose(f.nis[:, 0], innovation**2 / (s - q * (h**2).sum(-1)), rtol=1e-9)  # before it


def test_a_range_between_nodes_is_readmitted_as_a_common_offset_of_both_positions(rng):
    """Received early in the step (``fraction`` 0.1), a range mostly measures the previous
    position: its re-admission inflates the previous and the current position alike, so the step
    is the plain (ungated) update from the previous covariance plus ``q I`` on the position, whose
    NIS is then the gate; parameters (compass, DVL, sound speed) included."""
    batch, gate = 5, 9.0
    biases = BiasModel(heading=0.02, dvl_scale=0.01, range_scale=0.005)
    state, state_cov = augmented_prior(rng.normal(0, 10, (batch, 2)), np.tile(4.0 * np.eye(2), (batch, 1, 1)), biases)
    motion = Motion(rng.normal(0, 15, (batch, 2)), np.tile(0.5 * np.eye(2), (batch, 1, 1)))
    ranges = far_range(state[:, :2], state[:, :2] + rng.normal(0, 300, (batch, 2)), 40.0, fraction=0.1)
    args = "range", gate, biases, 0.0, None
    readmitted = predict_update(state, state_cov, motion, ranges, *args, np.ones((batch, 1), bool))
    assert readmitted.used.all() and (readmitted.inflation > 0).all()
    inflated = state_cov.copy()
    inflated[:, :2, :2] += readmitted.inflation[:, None, None] * np.eye(2)
    plain = predict_update(state, inflated, motion, ranges, "range", None, biases)
    np.testing.assert_allclose(plain.nis, gate, rtol=1e-9)
    np.testing.assert_allclose(readmitted.mean, plain.mean, atol=1e-9)
    np.testing.assert_allclose(readmitted.cov, plain.cov, atol=1e-9)
    rejected = predict_update(state, state_cov, motion, ranges, *args)
    assert not rejected.used.any() and not rejected.inflation.any()
    np.testing.assert_allclose(rejected.nis, readmitted.nis)


def slant_run(rng, runs, k, offset, noise):
    """``runs`` runs of ``k`` ranges (sigma 2 m, depth difference 30 m) from anchors 300-1500 m
    away, measured from the reception states (no parameters) moved by ``offset`` ``(runs, 2)``,
    plus ``noise`` m: the states ``(runs, k, 2)`` and fields ``(runs, k, 7)``."""
    states = rng.normal(0, 50, (runs, k, 2))
    angle, distance = rng.uniform(-0.6, 0.6, (runs, k)), rng.uniform(300, 1500, (runs, k))
    anchor = states + distance[..., None] * np.stack([np.cos(angle), np.sin(angle)], -1)
    true = np.sqrt(((states + offset[:, None] - anchor) ** 2).sum(-1) + 30.0**2)
    z = true + noise * rng.normal(size=(runs, k))
    fields = np.concatenate([np.stack([z, np.full_like(z, 2.0)], -1), anchor, np.full((runs, k, 1), 30.0)], -1)
    return states, np.concatenate([fields, np.zeros((runs, k, 3))], -1)


def test_offset_misfit_is_the_nonlinear_least_squares_minimum(rng):
    """Runs of ranges from a vehicle 20-60 m off: the misfit is the minimum of the written-out
    slant-range problem over a common offset, solved by SciPy; ranges that are random fractions
    of the true ones (an interference burst) fit no offset."""
    runs, k = 6, 5
    offset = rng.uniform(20, 60, (runs, 1)) * np.stack([np.cos(a := rng.uniform(0, 6.3, runs)), np.sin(a)], -1)
    states, fields = slant_run(rng, runs, k, offset, noise=2.0)
    for row in range(runs):

        def residual(d, row=row):
            delta = states[row] + d - fields[row, :, 2:4]
            return (np.sqrt((delta**2).sum(-1) + 30.0**2) - fields[row, :, 0]) / 2.0

        solved = least_squares(residual, np.zeros(2), xtol=1e-12, ftol=1e-12)
        np.testing.assert_allclose(
            offset_misfit(states[row, None], fields[row, None], (-1, -1, -1), -1, False), 2 * solved.cost, rtol=1e-6
        )
    burst = fields.copy()
    burst[..., 0] *= rng.uniform(0.05, 0.95, (runs, k))
    assert (offset_misfit(states, burst, (-1, -1, -1), -1, False) > chi2.ppf(0.999, k - 2)).all()


def fake_update(used, reception) -> FilterUpdate:
    """A filter update that only carries what :class:`RejectionRuns` reads."""
    return FilterUpdate(None, None, np.asarray(used), None, np.asarray(reception), None)


def test_rejection_runs_readmit_only_the_last_of_a_run_that_agrees(rng):
    """``after=3``, two slots: slot 0's rejected ranges come from one offset of the vehicle, slot
    1's are a burst. The first two of each run are never re-admitted, the third only where the
    run agrees; a slot not heard keeps its run, a used range ends it."""
    states, fields = slant_run(rng, 2, 3, np.array([[30.0, -20.0], [30.0, -20.0]]), noise=0.0)
    fields[1, :, 0] *= [0.3, 0.8, 0.5]
    runs, calls = RejectionRuns(3), []

    def ranges(k, heard=True):
        f = fields[:, k]
        return Ranges(
            f[None, :, 0], f[None, :, 1], f[None, :, 2:4], f[None, :, 4], f[None, :, 5:7], np.full((1, 2), heard)
        )

    def step_at(k):
        def step(readmit):
            calls.append(readmit)
            return fake_update([[False, False]] if readmit is None else readmit, states[None, :, k])

        return step

    for k in range(2):
        runs.update(step_at(k), ranges(k))
        assert calls[-1] is None and len(calls) == k + 1
    runs.update(step_at(0), ranges(0, heard=False))  # nothing heard: the runs go on
    np.testing.assert_array_equal(runs.count, [[2, 2]])
    update = runs.update(step_at(2), ranges(2))
    np.testing.assert_array_equal(calls[-1], [[True, False]])  # stepped again, re-admitting slot 0
    np.testing.assert_array_equal(update.used, [[True, False]])
    np.testing.assert_array_equal(runs.count, [[0, 3]])
    assert RejectionRuns(None).update(lambda readmit: readmit, ranges(0)) is None
    for bad in (2, 3.0, True):
        with pytest.raises(ValueError, match=r"readmit_after: must be an integer >= 3 or None"):
            ExtendedKalmanFilter(np.zeros((1, 2)), np.eye(2)[None], gate=9.0, readmit_after=bad)


def test_a_run_in_the_first_masters_slot_alone_is_checked_with_its_drift(rng):
    """Two masters with their drift estimated: slot 0's rejected ranges agree and end a run while
    slot 1's are used. The pings were sent from ``a - d s`` with master 0's drift ``d`` in the
    states and growing ``s``: the run is checked against slot 0's master's drift columns (of the
    two slots of the layout, not of the one slot that ends a run) and re-admitted; without the
    drift, or with master 1's (zero), the anchors' 1-40 m shifts fit no common offset."""
    states, fields = slant_run(rng, 1, 3, np.array([[30.0, -20.0]]), noise=0.0)
    drift, travelled = np.array([1e-3, -5e-4]), np.array([1000.0, 20000.0, 40000.0])
    fields[0, :, 2:4] += travelled[:, None] * drift  # broadcast a, sent from a - d s
    fields[0, :, 7] = travelled
    states = np.concatenate([states, np.broadcast_to([*drift, 0.0, 0.0], (1, 3, 4))], -1)
    runs = RejectionRuns(3, BiasModel(master_drift=1e-3, masters=2))
    used = []
    for k in range(3):
        f = np.repeat(fields[:, None, k], 2, axis=1)  # (1, 2, 8): the same ping in both slots
        mask = np.ones((1, 2), bool)
        ranges = Ranges(f[..., 0], f[..., 1], f[..., 2:4], f[..., 4], f[..., 5:7], mask, travelled=f[..., 7])

        def step(readmit, k=k):
            verdict = np.array([[False, True]]) if readmit is None else readmit | [[False, True]]
            return fake_update(verdict, np.repeat(states[:, None, k], 2, axis=1))

        used.append(runs.update(step, ranges).used[0].tolist())
    assert used == [[False, True], [False, True], [True, True]]


def test_a_run_slides_past_its_disagreeing_start(rng):
    """``after=3``, one slot: two burst ranges, then ranges from one offset of the vehicle. Each
    rejection tests the last three, so the third agreeing range is the first re-admitted."""
    states, fields = slant_run(rng, 1, 5, np.array([[30.0, -20.0]]), noise=0.0)
    fields[0, :2, 0] *= [0.3, 0.7]
    runs, readmitted = RejectionRuns(3), []
    for k in range(5):
        f = fields[:, None, k]
        ranges = Ranges(f[..., 0], f[..., 1], f[..., 2:4], f[..., 4], f[..., 5:7], np.ones((1, 1), bool))

        def step(readmit, k=k):
            return fake_update(np.zeros((1, 1), bool) if readmit is None else readmit, states[:, None, k])

        readmitted.append(bool(runs.update(step, ranges).used[0, 0]))
    assert readmitted == [False, False, False, False, True]


def test_a_broken_row_in_a_run_neither_raises_nor_changes_the_others(rng):
    """A row whose state is NaN rejects every range, so its run reaches ``readmit_after``: its
    misfit is undefined (``inf``), it is not re-admitted, and the healthy rows step as they would
    alone."""
    states, fields = slant_run(rng, 3, 4, np.tile([30.0, -20.0], (3, 1)), noise=0.0)
    states[1, 2] = np.nan
    misfit = offset_misfit(states, fields, (-1, -1, -1), -1, False)
    assert np.isinf(misfit[1]) and np.isfinite(misfit[[0, 2]]).all()
    mean, cov, truth = np.zeros((3, 2)), np.tile(4.0 * np.eye(2), (3, 1, 1)), np.tile([25.0, -15.0], (3, 1))
    broken, alone = (
        ExtendedKalmanFilter(mean[rows], cov[rows], gate=9.0, readmit_after=3) for rows in ([0, 1, 2], [0, 2])
    )
    broken.state[1] = np.nan
    motion, used = Motion(np.full((3, 2), 10.0), np.tile(0.5 * np.eye(2), (3, 1, 1))), []
    for _ in range(5):
        truth = truth + motion.displacement
        ranges = far_range(truth, np.full((3, 2), 900.0), 0.0)
        broken.step(motion, ranges)
        alone.step(subset(motion, [0, 2]), subset(ranges, [0, 2]))
        np.testing.assert_array_equal(broken.state[[0, 2]], alone.state)
        used.append(broken.used[:, 0])
    assert np.any(used, axis=0).tolist() == [True, False, True]  # the healthy rows were re-admitted
