"""Scripted master policies: interface, prediction helpers against independent oracles, behaviour,
and a small Monte Carlo showing the greedy information planner beats the trivial baselines."""

import pickle
from dataclasses import replace

import numpy as np
import pytest

from agents.episodes import run_episode
from agents.policies import (
    SCRIPTED,
    Greedy,
    MasterView,
    SlaveTracker,
    bias_transition,
    joint_covariance,
    make_policy,
    path_at,
    penalty_cost,
    ping_schedule,
    ping_update,
    predict_joint,
    predict_master,
    range_gradient,
    range_update,
    read_observation,
    scripted_factory,
    step_process_noise,
)
from agents.policy_spec import load_policy, parse_spec
from coop_auv_env import coop_auv_v0, make_config, sensors
from coop_auv_env.acoustic import believed_range_sigma
from coop_auv_env.dataset import own_copies
from coop_auv_env.env import CoopAUVEnv
from estimators.biases import BiasModel
from estimators.models import Corrections, corrected, range_residual

ALL_BIASES = BiasModel(0.05, 0.02, 0.003)
WITH_DRIFT = BiasModel(0.05, 0.02, 0.003, master_drift=7e-4)  # and one master's drift


def episode(name, seed, steps, **env_kwargs):
    """Per step: the master's action, its true position, the slaves' true positions and MHE errors."""
    env = coop_auv_v0.parallel_env(max_cycles=steps, **env_kwargs)
    obs, infos = env.reset(seed=seed)
    policy = make_policy(name)
    policy.reset(env.config, seed)
    log = {"start": infos["master_0"]["true_position"], "action": [], "master": [], "slaves": [], "mhe": []}
    while env.agents:
        action = policy.act(obs["master_0"])
        obs, _, _, _, infos = env.step({"master_0": action})
        log["action"].append(action)
        log["master"].append(infos["master_0"]["true_position"])
        log["slaves"].append([infos[s]["true_position"] for s in env.slaves])
        log["mhe"].append([infos[s]["errors"]["mhe"] for s in env.slaves])
    return {k: np.asarray(v) for k, v in log.items()}


@pytest.mark.parametrize("name", sorted(SCRIPTED))
def test_actions_are_finite_and_in_bounds(name):
    actions = episode(name, seed=3, steps=40)["action"]
    assert actions.shape == (40, 2) and actions.dtype == np.float32
    assert np.isfinite(actions).all() and (np.abs(actions) <= 1.0).all()


def test_make_policy_names_and_errors():
    for name in SCRIPTED:
        assert make_policy(name).name == name
    with pytest.raises(ValueError, match=r"'nope'.*abeam.*greedy.*transit"):
        make_policy("nope")
    with pytest.raises(ValueError, match="criterion"):
        Greedy(criterion="volume")


def test_scripted_parameters_reach_the_policy_with_their_types():
    circle = make_policy("circle: radius = 150 :gain=2")  # spaces around the parts are ignored
    assert (circle.radius, circle.gain) == (150.0, 2.0) and isinstance(circle.radius, float)
    greedy = make_policy(" greedy:lookahead=6:criterion=trace:loss_weighting=False ")
    assert (greedy.lookahead, greedy.criterion, greedy.loss_weighting) == (6, "trace", False)
    assert len(make_policy("greedy:n_speeds=2:n_turns=5").commands) == 10
    assert make_policy("transit:speed=1.5").speed == 1.5  # a float | None parameter
    factory = scripted_factory("circle:radius=200")
    assert factory().radius == 200.0 and factory() is not factory()
    assert pickle.loads(pickle.dumps(factory))().radius == 200.0  # sent to Ray workers


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("circle:radius=-1", "'circle:radius=-1': radius: must be a finite number > 0, got -1.0"),
        ("circle:radius=nan", "radius: must be a finite number > 0, got nan"),
        ("circle:gain=inf", "gain: must be a finite number > 0, got inf"),
        ("circle:radius=200:radius=300", "'radius': given twice (KEY one of radius, gain, speed)"),
        ("circle:radius", "'radius' is not KEY=VALUE (KEY one of radius, gain, speed)"),
        ("stationary:speed=1", "'speed': unknown key (stationary takes no parameters)"),
        ("greedy:lookahead=0", "lookahead: must be a finite number >= 1, got 0"),
        ("greedy:n_turns=1", "n_turns: must be a finite number >= 2, got 1"),
        ("greedy:lookahead=2.5", "lookahead: must be an int, got '2.5'"),
        ("greedy:penalty=-1", "penalty: must be a finite number >= 0, got -1.0"),
        ("zigzag:period=0", "period: must be a finite number > 0"),
        ("abeam:standoff=-10", "standoff: must be a finite number >= 0"),
    ],
)
def test_bad_scripted_parameters_name_the_key_and_the_allowed_range(text, message):
    with pytest.raises(ValueError) as raised:
        make_policy(text)
    assert message in str(raised.value)


def test_a_circle_speed_outside_the_masters_limits_is_refused_on_reset():
    circle = make_policy("circle:speed=3")  # the limits are the configuration's
    with pytest.raises(ValueError, match=r"speed: must be in \[0.5, 2.5\] m/s, got 3.0"):
        circle.reset(make_config())
    with pytest.raises(ValueError, match=r"'circle:speed=0.2': speed: must be in \[0.5, 2.5\]"):
        load_policy(parse_spec("circle:speed=0.2"), make_config())
    with pytest.raises(ValueError, match=r"'transit:speed=3': speed: must be in \[0.5, 2.5\]"):
        load_policy(parse_spec("transit:speed=3"), make_config())


def test_range_update_equals_information_form(rng):
    a = rng.standard_normal((5, 2, 2))
    cov = a @ np.swapaxes(a, -1, -2) + 0.1 * np.eye(2)
    gradient, weight = rng.standard_normal((5, 2)), rng.uniform(0.0, 1.0, 5)
    information = np.linalg.inv(cov) + weight[:, None, None] * gradient[:, :, None] * gradient[:, None, :]
    np.testing.assert_allclose(range_update(cov, gradient, weight), np.linalg.inv(information), rtol=1e-10)


def test_range_along_x_leaves_y_alone():
    cov = np.diag([4.0, 9.0])
    updated = range_update(cov, np.array([1.0, 0.0]), np.array(1.0))
    np.testing.assert_allclose(updated, np.diag([4.0 / 5.0, 9.0]))  # 1 / (1/4 + 1/1)
    np.testing.assert_allclose(range_update(cov, np.array([0.6, 0.8]), np.array(0.0)), cov)


def test_ping_information_is_the_slant_range_fisher_information():
    """Hand-computed: a slave 40 m east of the ping and 30 m below it is 50 m away on the slant, so
    the range's gradient is (40 / 50, 0) / sigma, a fifth less than a horizontal line of sight's."""
    config = make_config(loss_far=0.0, loss_near=0.0)
    sigma = float(believed_range_sigma(np.array(50.0), config.acoustic))
    gradient = range_gradient(np.array([[40.0, 0.0]]), np.zeros((1, 2)), -30.0, config.acoustic)
    np.testing.assert_allclose(gradient, [[0.8 / sigma, 0.0]], rtol=1e-12)
    prior = np.diag([25.0, 16.0])[None]
    updated = ping_update(prior, np.zeros((1, 2)), np.array([[40.0, 0.0]]), -30.0, config, loss_weighting=True)
    fisher = np.diag([0.8**2 / sigma**2, 0.0])
    np.testing.assert_allclose(updated[0], np.linalg.inv(np.linalg.inv(prior[0]) + fisher), rtol=1e-10)


def test_a_ping_carries_the_estimators_range_variance_with_what_they_do_not_estimate():
    """Hand-computed on the 50 m slant of the test above, by a master that had flown 2 km: the
    estimators estimate the sound-speed scale and the drift by default, so the range variance is
    the white one; unestimated, they add (sigma_rho 50)^2 and (sigma_d 2000)^2 (per axis), and so
    does the planner."""
    slave, anchor, prior = np.array([[40.0, 0.0]]), np.zeros((1, 2)), np.diag([25.0, 16.0])[None]
    for estimated in (True, False):
        config = make_config(
            loss_far=0.0, loss_near=0.0, estimate_range_scale=estimated, estimate_master_drift=estimated
        )
        variance = float(believed_range_sigma(np.array(50.0), config.acoustic)) ** 2
        if not estimated:
            sigma_rho = config.acoustic.sound_speed_error / np.sqrt(3.0)  # uniform in +-error
            sigma_d = config.sensors.master_nav_drift / np.sqrt(2.0)  # per axis
            variance += (sigma_rho * 50.0) ** 2 + (sigma_d * 2000.0) ** 2
        updated = ping_update(prior, anchor, slave, -30.0, config, loss_weighting=True, travelled=2000.0)
        fisher = np.diag([0.8**2 / variance, 0.0])
        np.testing.assert_allclose(updated[0], np.linalg.inv(np.linalg.inv(prior[0]) + fisher), rtol=1e-10)


def test_bias_aware_range_gradient_is_the_range_models_derivative():
    """Central differences of the one range model (:func:`estimators.models.range_residual`) in
    the position and the parameters: the sound-speed column is slant range over sigma, the
    drift's the anchor's gradient times the distance the master travelled."""
    config = make_config()
    slave, anchor, depth, travelled = np.array([310.0, -120.0]), np.array([20.0, 45.0]), -30.0, 4200.0
    sigma = float(believed_range_sigma(np.array(np.sqrt(290.0**2 + 165.0**2 + 30.0**2)), config.acoustic))
    fields = {"anchor_x": anchor[0], "anchor_y": anchor[1], "depth_difference": depth, "range": 0.0, "sigma": sigma}
    fields |= {"offset_x": 0.0, "offset_y": 0.0, "travelled": travelled}

    def residual(z):
        c = Corrections(np.cos(z[2]), np.sin(z[2]), 1.0 + z[3], 1.0 + z[4])
        return range_residual(z[0], z[1], fields, "range", c, (z[5], z[6]))

    z, h = np.concatenate([slave, np.zeros(5)]), 1e-6
    numeric = [(residual(z + h * e) - residual(z - h * e)) / (2 * h) for e in np.eye(7)]
    gradient = range_gradient(slave[None], anchor[None], depth, config.acoustic, WITH_DRIFT, travelled)[0]
    np.testing.assert_allclose(gradient, numeric, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(
        gradient[:5], range_gradient(slave[None], anchor[None], depth, config.acoustic, ALL_BIASES)[0]
    )
    np.testing.assert_allclose(gradient[:2], range_gradient(slave[None], anchor[None], depth, config.acoustic)[0])
    with pytest.raises(ValueError, match="biases: must hold the drift of one master"):
        range_gradient(slave[None], anchor[None], depth, config.acoustic, replace(WITH_DRIFT, masters=2))


def test_bias_transition_is_the_corrected_motions_jacobian():
    """The displacement (1 + kappa) R(beta) g (:func:`estimators.models.corrected`) differentiated
    at zero; the parameters stay, so a known velocity carries their covariance into the position."""
    velocity, elapsed, h = np.array([[1.2, -0.7]]), 15.0, 1e-7
    g = elapsed * velocity[0]

    def moved(theta):
        return corrected(g[0], g[1], Corrections(np.cos(theta[0]), np.sin(theta[0]), 1.0 + theta[1], 1.0))

    columns = [(np.array(moved(h * e)) - np.array(moved(-h * e))) / (2 * h) for e in np.eye(2)]
    f = bias_transition(velocity, elapsed, WITH_DRIFT)[0]
    np.testing.assert_allclose(f[:2, 2:4], np.column_stack(columns), rtol=1e-6)
    np.testing.assert_allclose(f[:2, 4:], 0.0)  # the sound speed and the master's drift move no slave
    np.testing.assert_allclose(f[2:, 2:], np.eye(5))
    prior = np.diag([4.0, 4.0, *ALL_BIASES.sigmas**2])[None]
    grown = predict_joint(prior, velocity, np.zeros((1, 2, 2)), elapsed, ALL_BIASES)[0]
    expected = 4.0 * np.eye(2) + sum(s**2 * np.outer(c, c) for s, c in zip(ALL_BIASES.sigmas[:2], columns))
    np.testing.assert_allclose(grown[:2, :2], expected, rtol=1e-6)


def test_joint_covariance_stays_positive_definite(rng):
    """Cross terms that the reported position covariance cannot carry are shrunk; consistent ones kept."""
    position = np.stack([np.diag([4.0, 1.0])] * 3)
    parameters = np.stack([np.diag(ALL_BIASES.sigmas**2)] * 3)
    cross = rng.standard_normal((3, 2, 3)) * 5.0 * ALL_BIASES.sigmas  # far too strong
    cross[0] = 0.1 * np.array([[2.0, 0.0, 0.0], [0.0, 1.0, 0.0]]) * ALL_BIASES.sigmas  # correlations 0.1
    joint = joint_covariance(position, cross, parameters)
    assert (np.linalg.eigvalsh(joint) > 0).all()
    np.testing.assert_allclose(joint[0, :2, 2:], cross[0])  # consistent: unchanged
    np.testing.assert_allclose(joint[:, :2, :2], position)
    np.testing.assert_allclose(joint_covariance(position, np.zeros((3, 2, 0)), np.zeros((3, 0, 0))), position)


def test_ping_schedule_is_the_tdma_slots():
    config = make_config(n_masters=2, slot_duration=15.0)  # a 30 s cycle: master 1 pings 15 s in
    assert ping_schedule(0.0, 60.0, config) == [(0.0, 0), (15.0, 1), (30.0, 0), (45.0, 1)]
    assert ping_schedule(20.0, 50.0, make_config(n_masters=2, decision_interval=10.0)) == [(30.0, 0), (45.0, 1)]


def test_penalty_costs_what_the_equivalent_error_growth_costs():
    """One reward unit is error_scale m of team error; for slaves at RMS error e, logdet grows by
    4 ln(1 + d / e) each, the log-det of the covariance scaled by ((e + d) / e)^2."""
    config = make_config()
    cov = np.stack([np.diag([9.0, 16.0]), np.diag([1.0, 3.0])])  # RMS errors 5 and 2 m
    d = 0.5 * config.reward.error_scale / config.reward.error_weight
    grown = [c * ((np.sqrt(np.trace(c)) + d) / np.sqrt(np.trace(c))) ** 2 for c in cov]
    expected = sum(np.linalg.slogdet(g)[1] - np.linalg.slogdet(c)[1] for g, c in zip(grown, cov, strict=True))
    np.testing.assert_allclose(penalty_cost(np.array([0.5]), cov, config, "logdet"), [expected], rtol=1e-12)
    np.testing.assert_allclose(
        penalty_cost(np.array([0.5]), cov, config, "trace"),
        [sum(np.trace(g - c) for g, c in zip(grown, cov, strict=True))],
        rtol=1e-12,
    )


def test_greedy_copies_know_their_tdma_slots():
    pilots = own_copies(make_policy("greedy"), ["master_0", "master_1"])
    assert [p.master for p in pilots.values()] == [0, 1]


@pytest.mark.parametrize("command", [(0.5, 0.3), (-1.0, -1.0), (1.0, 0.0)])
def test_master_prediction_matches_the_simulator(command):
    steps = 6
    env = coop_auv_v0.parallel_env(max_cycles=steps, master_nav_drift=0.0, current=(0.1, -0.05))
    obs, _ = env.reset(seed=1)
    view = read_observation(obs["master_0"], env.config.n_slaves)
    path = predict_master(view.position, view.heading, view.speed, np.array([command]), env.config, steps)
    k = env.config.substeps
    for step in range(1, steps + 1):
        _, _, _, _, infos = env.step({"master_0": np.array(command, dtype=np.float32)})
        np.testing.assert_allclose(infos["master_0"]["navigation"], infos["master_0"]["true_position"])
        np.testing.assert_allclose(path[0, step * k], infos["master_0"]["true_position"], atol=0.03)


def test_process_noise_is_the_dead_reckoning_covariance():
    config = make_config()
    k, heading = config.substeps, 0.7
    speed = np.full((1, k, 1), config.mission.cruise_speed)
    motion, _ = sensors.dead_reckoning(speed, np.full((1, k, 1), heading), config.decision_interval / k, config.sensors)
    velocity = np.array([[np.cos(heading), np.sin(heading)], [0.0, 0.0]])
    q = step_process_noise(velocity, config)
    np.testing.assert_allclose(q[0], motion.covariance[0], rtol=1e-10)
    np.testing.assert_allclose(q[1], 0.5 * np.trace(motion.covariance[0]) * np.eye(2), rtol=1e-12)


def test_tracker_extrapolates_reports_with_reported_velocity_and_current():
    config = make_config(n_slaves=2, current=(0.1, -0.2))
    tracker = SlaveTracker(config)
    start, water = np.array([[100.0, 200.0], [300.0, 300.0]]), np.array([[1.0, -0.5], [0.0, 1.0]])
    ground = water + np.array([0.1, -0.2])
    now, age = 45.0, np.array([0.0, 30.0])  # slave 1's last report is two cycles old
    reported = start + ground * (now - age)[:, None]
    cov = np.broadcast_to(np.eye(2), (2, 2, 2))
    tracker.update(MasterView(np.zeros(2), 0.0, 1.0, 20.0, 0.0, reported, cov, age, water), now)
    np.testing.assert_allclose(tracker.velocity, ground, atol=1e-12)
    np.testing.assert_allclose(tracker.positions(np.array([60.0]))[0], start + 60.0 * ground)


def test_stationary_loiters_near_its_start():
    log = episode("stationary", seed=0, steps=100)
    assert np.linalg.norm(log["master"] - log["start"], axis=1).max() < 100.0


@pytest.mark.parametrize(
    ("name", "radius", "speed", "offset"),
    [("circle", 300.0, 2.5, 0.1), ("circle:radius=200:speed=2.2", 200.0, 2.2, 0.15)],
)
def test_circle_keeps_its_radius_around_the_slaves_at_its_ground_speed(name, radius, speed, offset):
    """The centroid moves at about 1.5 m/s: on a tighter, slower orbit the master lags outside it."""
    log = episode(name, seed=0, steps=120)
    distance = np.linalg.norm(log["master"] - log["slaves"].mean(axis=1), axis=1)[30:]  # after the transient
    assert abs(distance.mean() - radius) < offset * radius
    assert (np.abs(distance - radius) < 0.25 * radius).all()
    ground_speed = np.linalg.norm(np.diff(log["master"][30:], axis=0), axis=1) / 15.0  # chords: a bit short
    assert 0.9 * speed < ground_speed.mean() <= speed


def test_greedy_beats_stationary_and_transit():
    seeds, steps = range(4), 100
    names = ("greedy", "stationary", "transit")
    error = {name: np.mean([episode(name, s, steps)["mhe"].mean() for s in seeds]) for name in names}
    assert error["greedy"] < error["stationary"] and error["greedy"] < error["transit"], error


def test_each_master_flies_its_own_copy_of_a_scripted_policy():
    """Shared, a policy's clock would run twice as fast with two masters and mix their tracks."""
    config = make_config(n_masters=2, max_cycles=30)
    env = CoopAUVEnv(config=config)
    episode = run_episode(env, make_policy("zigzag"), seed=3)
    observations, infos = env.reset(seed=3)
    pilots = {agent: make_policy("zigzag") for agent in env.masters}
    for pilot in pilots.values():
        pilot.reset(config, 3)
    masters = [[infos[a]["true_position"] for a in env.masters]]
    while env.agents:
        observations, _, _, _, infos = env.step({a: p.act(observations[a]) for a, p in pilots.items()})
        masters.append([infos[a]["true_position"] for a in env.masters])
    np.testing.assert_array_equal(episode.masters, np.array(masters))


@pytest.mark.parametrize("name", sorted(SCRIPTED))
def test_a_batched_policy_flies_each_row_as_a_copy_flying_it_alone(name):
    """One copy acting on the stacked observations of four envs (other seeds, so other slaves
    and reports) gives, bit for bit, each row's action of a copy that sees that env alone."""
    envs = [coop_auv_v0.parallel_env(max_cycles=40) for _ in range(4)]
    observations = [env.reset(seed=10 + k)[0]["master_0"] for k, env in enumerate(envs)]
    config = envs[0].unwrapped.config
    batched, alone = make_policy(name), [make_policy(name) for _ in envs]
    for policy in (batched, *alone):
        policy.reset(config)
    for _ in range(40):
        actions = batched.act(np.stack(observations))
        assert actions.shape == (4, 2) and actions.dtype == np.float32
        expected = np.stack([policy.act(o) for policy, o in zip(alone, observations)])
        np.testing.assert_array_equal(actions, expected)
        observations = [env.step({"master_0": a})[0]["master_0"] for env, a in zip(envs, actions)]
    if name not in ("stationary", "transit"):  # the rows really differ: the test compares paths
        assert np.ptp(actions, axis=0).max() > 1e-3


def test_batched_greedy_plans_each_row_in_its_own_tdma_slot():
    """Both masters of two 2-master envs as the rows of one greedy planner (``master`` per row)
    fly, bit for bit, what a copy per master told its slot flies, and keep its state (the ping
    it sent, its parameter covariances); a planner told slot 0 for every row flies otherwise."""
    envs = [coop_auv_v0.parallel_env(max_cycles=30, n_masters=2) for _ in range(2)]
    config = envs[0].unwrapped.config
    observations = [env.reset(seed=20 + k)[0] for k, env in enumerate(envs)]
    batched, unslotted, alone = make_policy("greedy"), make_policy("greedy"), [make_policy("greedy") for _ in range(4)]
    batched.master = np.array([0, 1, 0, 1])
    for k, policy in enumerate(alone):
        policy.master = k % 2
    for policy in (batched, unslotted, *alone):
        policy.reset(config)
    differs = False
    for _ in range(30):
        rows = np.stack([o[m] for o in observations for m in ("master_0", "master_1")])
        now = batched.now
        actions = batched.act(rows)
        np.testing.assert_array_equal(actions, np.stack([policy.act(o) for policy, o in zip(alone, rows)]))
        for state in (
            "pinged",
            "last_ping",
            "last_travelled",
            "cross",
            "parameter_covariance",
        ):  # what the next step starts from
            np.testing.assert_array_equal(getattr(batched, state), [getattr(p, state)[0] for p in alone], state)
        assert batched.pinged.all()  # a step is one TDMA cycle: every master pings once
        for row, action in enumerate(actions):  # ... in its own slot, from the path of the command it chose
            view = read_observation(rows[row], config.n_slaves)
            path = predict_master(view.position, view.heading, view.speed, action[None], config, batched.lookahead)
            send = next(t for t, m in ping_schedule(now, now + config.decision_interval, config) if m == row % 2)
            np.testing.assert_allclose(batched.last_ping[row], path_at(path[0], send - now, config), atol=1e-3)
        differs |= not np.array_equal(unslotted.act(rows), actions)
        pairs = actions.reshape(2, 2, 2)
        observations = [env.step({"master_0": a[0], "master_1": a[1]})[0] for env, a in zip(envs, pairs)]
    assert differs


def test_greedy_knows_the_odometer_its_pings_broadcast():
    """Two masters, a copy each: each planner's odometer (from its reported navigation sigma,
    :func:`sensors.travelled_distance`, plus its predicted path: master 1 pings 15 s into a step)
    at each of its pings is the distance the slaves heard its master broadcast; with it, the
    pings heard tell the planner of its drift."""
    env = coop_auv_v0.parallel_env(max_cycles=25, n_masters=2)
    observations, _ = env.reset(seed=6)
    pilots = own_copies(make_policy("greedy"), env.unwrapped.masters)
    for pilot in pilots.values():
        pilot.reset(env.unwrapped.config)
    planned, heard = [], []
    while env.agents:
        actions = {agent: pilot.act(observations[agent]) for agent, pilot in pilots.items()}
        observations, _, _, _, infos = env.step(actions)
        for j, pilot in enumerate(pilots.values()):
            pings = [infos[s]["measurements"]["ranges"][j] for s in env.unwrapped.slaves]
            broadcast = [p["travelled"] for p in pings if p is not None]
            if pilot.pinged and broadcast:
                planned.append(float(pilot.last_travelled[0]))
                heard.append(broadcast[0])
    assert len(heard) > 30 and min(heard[-2:]) > 500.0  # many pings, from far along both paths
    np.testing.assert_allclose(planned, heard, rtol=1e-5)
    prior = np.diag(pilots["master_1"].biases.prior_cov())[-2:]  # with no odometer it would stay there
    drift = np.diagonal(pilots["master_1"].parameter_covariance[0, :, -2:, -2:], 0, -2, -1)  # (S, 2)
    assert (drift < prior).all() and drift.mean() < 0.97 * prior.mean()
    sigma = sensors.navigation_sigma(np.array([0.0, 1234.5]), env.unwrapped.config.sensors)
    np.testing.assert_allclose(sensors.travelled_distance(sigma, env.unwrapped.config.sensors), [0.0, 1234.5])
