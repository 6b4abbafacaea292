"""Oracles for the simulation core: kinematics, sensors, acoustic channel, configuration."""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest

from coop_auv_env import acoustic, sensors
from coop_auv_env.config import PATTERNS, EnvConfig, make_config
from coop_auv_env.simulator import Simulator, StepResult
from coop_auv_env.world import MissionPaths, wrap_angle
from estimators import DeadReckoning, ExtendedKalmanFilter, compose_motions, dvl_motion

NOISE_OFF = {
    "dvl_sigma_fraction": 0.0,
    "dvl_sigma_floor": 0.0,
    "dvl_scale_bias_sigma": 0.0,
    "heading_sigma": 0.0,
    "heading_bias_sigma": 0.0,
    "depth_sigma": 0.0,
    "master_nav_drift": 0.0,
    "sound_speed_error": 0.0,
    "range_sigma": 0.0,
    "range_resolution": 0.0,
    "loss_near": 0.0,
    "loss_far": 0.0,
    "multipath_rate": 0.0,
    "burst_rate": 0.0,
}


def run(config: EnvConfig, seed: int, steps: int, turn: float | None = None) -> tuple[Simulator, list[StepResult]]:
    """An episode with random actions (or a constant master turn command ``turn`` and zero slave actions)."""
    sim = Simulator(config)
    rng = np.random.default_rng(seed)
    sim.reset([rng])
    results = []
    for _ in range(steps):
        if turn is None:
            master = rng.uniform(-1, 1, (config.n_masters, 2))
            slave = rng.uniform(-1, 1, (config.n_slaves, 2))
        else:
            master, slave = np.tile([0.0, turn], (config.n_masters, 1)), np.zeros((config.n_slaves, 2))
        results.append(sim.step(master[None], slave[None], [rng]))
    return sim, results


def interpolate(times: np.ndarray, track: np.ndarray, t: float) -> np.ndarray:
    return np.array([np.interp(t, times, track[:, 0]), np.interp(t, times, track[:, 1])])


def bisect_reception(r: StepResult, s: int, m: int, send: float, c: float, dz: float) -> tuple[float, float]:
    """Reception time and slant distance by bisection on ``c (t - send) - |slave(t) - master(send)|``."""
    source = interpolate(r.track_times, r.master_track[0, :, m], send)

    def gap(t: float) -> tuple[float, float]:
        ex, ey = interpolate(r.track_times, r.slave_track[0, :, s], t) - source
        d = np.sqrt(ex**2 + ey**2 + dz**2)
        return c * (t - send) - d, d

    lo, hi = send, r.track_times[-1]
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if gap(mid)[0] < 0 else (lo, mid)
    return lo, gap(lo)[1]


def test_dead_reckoning_equals_truth_without_noise():
    config = make_config("realistic", **NOISE_OFF)
    sim = Simulator(config)
    rng = np.random.default_rng(3)
    sim.reset([rng])
    dr = DeadReckoning(sim.state.slaves.position[0], np.broadcast_to(np.eye(2), (config.n_slaves, 2, 2)))
    for _ in range(100):
        r = sim.step(rng.uniform(-1, 1, (1, 1, 2)), rng.uniform(-1, 1, (1, config.n_slaves, 2)), [rng])
        np.testing.assert_allclose(dr.step(r.slave_motion), r.slaves.position[0], rtol=0, atol=1e-9)
        np.testing.assert_array_equal(r.slave_motion.covariance, 0.0)


@pytest.mark.parametrize("preset", ["realistic", "paper"])
def test_receptions_match_independent_light_time_solution(preset):
    config = make_config(preset, **{**NOISE_OFF, "sound_speed_error": 0.01})
    sim, results = run(config, seed=5, steps=40)
    c, c_assumed = config.acoustic.sound_speed, sim.state.channel.assumed_sound_speed[0]
    assert c_assumed != c
    dz = config.mission.slave_depth - config.mission.master_depth
    checked = 0
    for r in results:
        log, ranges = r.ping_log, r.ranges
        for s, m in zip(*np.nonzero(ranges.mask)):
            send = log.send_time[0, s, m]
            t_rx, distance = bisect_reception(r, s, m, send, c, dz)
            assert log.reception_time[0, s, m] == pytest.approx(t_rx, abs=1e-6)
            assert ranges.range[s, m] == pytest.approx(distance * c_assumed / c, abs=1e-5)
            np.testing.assert_allclose(
                ranges.anchor[s, m], interpolate(r.track_times, r.master_track[0, :, m], send), atol=1e-9
            )
            end_minus_rx = r.slave_track[0, -1, s] - interpolate(r.track_times, r.slave_track[0, :, s], t_rx)
            np.testing.assert_allclose(ranges.offset[s, m], end_minus_rx, atol=1e-5)
            assert ranges.depth_difference[s, m] == pytest.approx(dz)
            checked += 1
    assert checked == 40 * config.n_slaves  # one ping a step, every one heard


def test_nothing_heard_beyond_modem_range():
    config = make_config("realistic", max_range=600.0, loss_near=0.0, loss_far=0.0, multipath_rate=0.0, burst_rate=0.0)
    far = near = 0
    for seed in range(4):
        _, results = run(config, seed, steps=150)
        for r in results:
            arrived = np.isfinite(r.ping_log.reception_time)
            beyond = arrived & (r.ping_log.true_range > config.acoustic.max_range)
            assert not r.ping_log.heard[beyond].any()
            np.testing.assert_array_equal(r.ping_log.heard[arrived & ~beyond], True)
            far, near = far + beyond.sum(), near + (arrived & ~beyond).sum()
    assert far > 100 and near > 100


def test_an_unlimited_modem_range_loses_packets_at_the_near_rate_without_floating_point_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numba's isfinite flags inf as an invalid operation
        loss = acoustic.packet_loss(np.array([0.0, 1e3, 1e6]), np.inf, 0.1, 0.5)
    np.testing.assert_array_equal(loss, 0.1)


def test_packet_loss_grows_with_range():
    config = make_config("realistic", multipath_rate=0.0, burst_rate=0.0)
    distances, heard = [], []
    for seed in range(4):
        _, results = run(config, seed, steps=150)
        for r in results:
            arrived = np.isfinite(r.ping_log.reception_time) & (r.ping_log.true_range <= config.acoustic.max_range)
            distances.append(r.ping_log.true_range[arrived])
            heard.append(r.ping_log.heard[arrived])
    distances, heard = np.concatenate(distances), np.concatenate(heard)
    near, far = distances < 500.0, distances > 1000.0
    assert near.sum() > 100 and far.sum() > 100
    assert 1 - heard[far].mean() > 1 - heard[near].mean() + 0.1


@pytest.mark.parametrize(
    "outliers, low, high",
    [
        ({}, 0.0, 0.0),  # a clean channel: the range is the true slant distance
        ({"multipath_rate": 1.0}, 15.0, 45.0),  # multipath: 30 m x [0.5, 1.5] too long
        ({"burst_rate": 1.0, "burst_duration": 1e5}, None, 0.0),  # a burst: early false detections
    ],
)
def test_heard_ranges_follow_the_outlier_model(outliers, low, high):
    """Noise-free otherwise, a heard range minus the true slant distance is 0 on a clean
    channel, ``multipath_bias * [0.5, 1.5]`` with multipath, and negative (a fraction of the
    travel) during an interference burst; the log flags exactly the outliers."""
    config = make_config("realistic", **(NOISE_OFF | {"max_range": 1e4} | outliers))
    _, results = run(config, seed=4, steps=60)
    excess, truth, outlier = [], [], []
    for r in results[1:]:  # from the second step on, a burst started in the first is on
        heard = r.ping_log.heard[0]
        truth.append(r.ping_log.true_range[0][heard])
        excess.append(r.ranges.range.reshape(heard.shape)[heard] - truth[-1])
        outlier.append(r.ping_log.outlier[0][heard])
    excess, truth, outlier = np.concatenate(excess), np.concatenate(truth), np.concatenate(outlier)
    assert len(excess) > 50
    if low is None:  # the travel times a uniform fraction: shorter than the truth, and positive
        assert np.all((excess < 0) & (excess > -truth))
    else:
        assert np.all((excess >= low - 1e-9) & (excess <= high + 1e-9))
    np.testing.assert_array_equal(outlier, bool(outliers))


def test_tdma_pings_of_two_masters_do_not_overlap():
    config = make_config("realistic", n_masters=2, **NOISE_OFF)
    slot = config.acoustic.slot_duration
    _, results = run(config, seed=1, steps=60)
    assert config.decision_interval == 2 * slot
    busy = []
    for r in results:
        for s, m in zip(*np.nonzero(np.isfinite(r.ping_log.reception_time[0]))):
            send = r.ping_log.send_time[0, s, m]
            assert send / slot % 2 == pytest.approx(m)  # master m pings at n * cycle + m * slot
            busy.append((send, r.ping_log.reception_time[0, s, m]))
    busy.sort()
    start = np.array([b[0] for b in busy])
    end = np.array([b[1] for b in busy])
    new_ping = start[1:] > start[:-1]
    assert np.all(end[:-1][new_ping] < start[1:][new_ping])
    assert len(set(start)) >= 110


def test_speed_and_turn_limits_hold():
    config = make_config("realistic", physics_dt=15.0, master_speed_time_constant=0.0)
    sim = Simulator(config)
    rng = np.random.default_rng(2)
    sim.reset([rng])
    dt = config.decision_interval
    for _ in range(200):
        before = sim.state.vehicles
        r = sim.step(rng.choice([-1.0, 1.0], (1, 1, 2)) * 3, rng.choice([-1.0, 1.0], (1, 3, 2)), [rng])
        after = sim.state.vehicles
        for group, limits in ((slice(0, 1), config.master), (slice(1, None), config.slave)):
            speed = after.speed[0, group]
            assert np.all((speed >= limits.min_speed - 1e-12) & (speed <= limits.max_speed + 1e-12))
            turn = np.abs(wrap_angle(after.heading[0, group] - before.heading[0, group]))
            assert np.all(turn <= limits.max_turn_rate * dt + 1e-12)
            tracks = np.concatenate([r.master_track[0], r.slave_track[0]], 1)
            ground = np.linalg.norm(np.diff(tracks, axis=0), axis=-1)
            assert np.all(ground[:, group] <= limits.max_speed * dt + 1e-9)


def test_a_constant_turn_traces_the_euler_polygon_and_slaves_hold_their_lane():
    """Oracles in closed form. Explicit Euler with a constant speed ``v`` and turn rate ``w``
    moves along chords of length ``v dt`` that turn by ``w dt``: the vertices lie on a circle of
    radius ``v dt / (2 sin(w dt / 2))``. A slave told to follow its lawnmower lane at zero
    offset stays on the lane's line while on it."""
    config = make_config("realistic", current=(0.0, 0.0), **NOISE_OFF)
    sim, results = run(config, seed=0, steps=40, turn=0.5)
    dt, v = sim.dt, 0.5 * (config.master.min_speed + config.master.max_speed)
    w = 0.5 * config.master.max_turn_rate
    track = np.concatenate([r.master_track[0, :-1, 0] for r in results])
    radius = v * dt / (2 * np.sin(w * dt / 2))
    # the centre is on the left of the initial heading, one radius out, shifted back half a chord
    p0, phi0 = track[0], sim.initial_vehicles().heading[0, 0]
    half_chord = np.sqrt(radius**2 - (v * dt / 2) ** 2)
    centre = p0 + 0.5 * v * dt * np.array([np.cos(phi0), np.sin(phi0)])
    centre += half_chord * np.array([-np.sin(phi0), np.cos(phi0)])
    np.testing.assert_allclose(np.linalg.norm(track - centre, axis=1), radius, rtol=1e-9)
    lane_y = sim.paths.start[:, 0, 1]  # the first lane of each slave's strip is horizontal
    on_lane = np.stack([r.slave_track[0, -1] for r in results[:20]])
    np.testing.assert_allclose(on_lane[..., 1], np.broadcast_to(lane_y, on_lane.shape[:2]), atol=1e-9)


def test_step_motion_composes_the_sub_steps_dvl_motions():
    """``sensors.dead_reckoning`` against ``compose_motions`` of per-sub-step ``dvl_motion``s
    (eq. 10, composed as the estimators compose; white noise only, the biases are the estimators')."""
    config = make_config("realistic").sensors
    rng = np.random.default_rng(0)
    e, k, n, dt = 2, 5, 3, 2.0
    speed, heading = rng.uniform(-1.0, 2.0, (e, k, n)), rng.uniform(-np.pi, np.pi, (e, k, n))  # also astern
    motion, displacement = sensors.dead_reckoning(speed, heading, dt, config)
    for env, i in np.ndindex(e, n):
        v, phi = speed[env, :, i], heading[env, :, i]
        parts = [
            dvl_motion(v[[j]], phi[[j]], dt, sensors.speed_sigma(v[[j]], config), config.heading_sigma)
            for j in range(k)
        ]
        expected = compose_motions(parts)
        row = env * n + i
        np.testing.assert_allclose(motion.displacement[row], expected.displacement[0], rtol=1e-12)
        np.testing.assert_allclose(motion.covariance[row], expected.covariance[0], rtol=1e-12)
        np.testing.assert_allclose(displacement[env, :, i], np.concatenate([p.displacement for p in parts]), rtol=1e-12)


def flatten(value) -> list:
    if dataclasses.is_dataclass(value):
        return [x for f in dataclasses.fields(value) for x in flatten(getattr(value, f.name))]
    if isinstance(value, tuple):
        return [x for v in value for x in flatten(v)]
    return [np.asarray(value)]


def test_same_seed_same_episode_bit_for_bit_and_seeds_differ():
    config = make_config("realistic")
    a, b, c = (run(config, seed, steps=30)[1] for seed in (7, 7, 8))
    for ra, rb in zip(a, b):
        for x, y in zip(flatten(ra), flatten(rb)):
            np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[-1].slave_motion.displacement, c[-1].slave_motion.displacement)


@pytest.mark.parametrize(
    ("overrides", "key"),
    [
        ({"range_sigmaa": 1.0}, "range_sigmaa"),
        ({"range_sigma": -1.0}, "range_sigma"),
        ({"window": 0}, "window"),
        ({"window": 2.5}, "window"),
        ({"backend": "matlab"}, "backend"),
        ({"n_slaves": 0}, "n_slaves"),
        ({"loss_far": 1.5}, "loss_far"),
        ({"gate": -3.0}, "gate"),
        ({"area": (0, -1, 0, 1)}, "area"),
        ({"master_min_speed": 3.0}, "master_min_speed"),
        ({"decision_interval": 100.0}, "decision_interval"),
        ({"max_range": 1e5}, "max_range"),
        ({"waypoints": [[(0, 0), (1, 0)]]}, "waypoints"),
        ({"constrain_area": 1}, "constrain_area"),
    ],
)
def test_config_errors_name_the_key(overrides, key):
    before = make_config("realistic")
    with pytest.raises(ValueError, match=key):
        make_config("realistic", **overrides)
    assert make_config("realistic") == before


def test_waypoints_outside_the_area_name_the_slave_and_the_point():
    inside, out = [(100.0, 100.0), (500.0, 100.0)], [(100.0, 100.0), (2500.0, 100.0)]
    area = r"\(0.0, 2000.0, 0.0, 2000.0\)"
    with pytest.raises(ValueError, match=rf"waypoints: slave 1's point \(2500, 100\) m lies outside the area {area}"):
        make_config(n_slaves=2, waypoints=[inside, out])
    grown = make_config(n_slaves=2, waypoints=[inside, out], area=(0.0, 3000.0, 0.0, 2000.0))
    assert grown.mission.waypoints[1][1] == (2500.0, 100.0)


MAX_SLAVES = {f.name: f for f in dataclasses.fields(EnvConfig)}["n_slaves"].metadata["hi"]


@pytest.mark.parametrize("preset", ["realistic", "paper"])
@pytest.mark.parametrize("pattern", PATTERNS)
@pytest.mark.parametrize("n_slaves", [1, 3, 12, MAX_SLAVES])
def test_generated_missions_lie_in_the_area_for_any_number_of_slaves(preset, pattern, n_slaves):
    config = make_config(preset, pattern=pattern, n_slaves=n_slaves)
    paths = MissionPaths.from_config(config)
    vertices = paths.start[np.arange(paths.start.shape[1]) < paths.count[:, None]]
    x_min, x_max, y_min, y_max = config.mission.area
    assert (vertices[:, 0] >= x_min).all() and (vertices[:, 0] <= x_max).all()
    assert (vertices[:, 1] >= y_min).all() and (vertices[:, 1] <= y_max).all()


def test_curved_paths_keep_the_lane_spacing_where_they_fit_and_close_up_where_not():
    for n_slaves, spacing in ((3, 150.0), (40, 0.15 * 3000.0 / 39)):  # the paper's area, 3 km square
        config = make_config("paper", n_slaves=n_slaves)
        semi_axes = MissionPaths.from_config(config).start[:, 0, 0] - 1500.0  # vertex 0: the centre + (a, 0)
        np.testing.assert_allclose(np.diff(semi_axes), spacing)


def test_presets_and_overrides():
    paper = make_config("paper", n_slaves=4, window=8)
    assert paper.n_slaves == 4 and paper.estimator.window == 8
    assert paper.sensors.dvl_sigma_floor == pytest.approx(0.5 * 1852 / 3600)
    assert paper.sensors.heading_sigma == pytest.approx(np.radians(0.3))
    assert paper.acoustic.range_sigma == 10.0 and paper.substeps == 1
    assert make_config("realistic", n_masters=2).decision_interval == 2 * make_config().acoustic.slot_duration
    with pytest.raises(dataclasses.FrozenInstanceError):
        paper.n_slaves = 2  # type: ignore[misc]


def test_ekf_on_simulated_ranges_stays_bounded_while_dead_reckoning_drifts():
    config = make_config("paper")
    sigma = config.estimator.initial_sigma
    cov = np.broadcast_to(sigma**2 * np.eye(2), (config.n_slaves, 2, 2))
    late_ekf, final_dr = [], []
    for seed in range(11, 15):  # one slave's error wanders a lot: pool a few episodes
        sim = Simulator(config)
        rng = np.random.default_rng(seed)
        sim.reset([rng])
        truth = sim.state.slaves.position[0]
        start = truth + sigma * rng.standard_normal(truth.shape)
        ekf = ExtendedKalmanFilter(start, cov, range_model=config.estimator.range_model)
        dr = DeadReckoning(start, cov)
        for k in range(300):
            r = sim.step(np.array([[[0.0, 0.3]]]), np.zeros((1, config.n_slaves, 2)), [rng])
            ekf_error = np.linalg.norm(ekf.step(r.slave_motion, r.ranges) - r.slaves.position[0], axis=1)
            dr_error = np.linalg.norm(dr.step(r.slave_motion) - r.slaves.position[0], axis=1)
            if k >= 250:
                late_ekf.append(ekf_error)
        final_dr.append(dr_error)
    late_ekf_error = np.mean(late_ekf)  # an EKF on one range a step is noisy (DESIGN: RMSE ~40 m)
    assert late_ekf_error < 30.0
    assert late_ekf_error < 0.5 * np.mean(final_dr)
