"""The PettingZoo environment: PettingZoo's own test suite, reproducibility, the offline rerun
of the estimators on logged measurements, and behaviour under bad input."""

import ctypes
import subprocess
import sys

import numpy as np
import pettingzoo
import pytest
from conftest import FailingBackend
from pettingzoo.test import (
    api_test,
    max_cycles_test,
    parallel_api_test,
    parallel_seed_test,
    render_test,
    state_test,
)

import coop_auv_env
from agents.policies import make_policy
from coop_auv_env import coop_auv_v0
from coop_auv_env.config import make_config
from coop_auv_env.core import EnvCore
from coop_auv_env.logs import measurements_from_infos
from coop_auv_env.pipeline import SlavePipeline, consider_variance
from estimators import SolveStatus, chi2_band

SHORT = {"max_cycles": 25}


def rollout(env, seed, steps, policy=None):
    """Observations, rewards and infos of ``steps`` steps with seeded random actions."""
    obs, infos = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    log = [(obs, None, infos)]
    for _ in range(steps):
        actions = policy(obs) if policy else {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents}
        obs, rewards, _, _, infos = env.step(actions)
        log.append((obs, rewards, infos))
    return log


def test_pettingzoo_parallel_api():
    parallel_api_test(coop_auv_v0.parallel_env(**SHORT), num_cycles=60)


def test_pettingzoo_parallel_seed():
    parallel_seed_test(lambda: coop_auv_v0.parallel_env(**SHORT), num_cycles=30)


def test_pettingzoo_aec_api():
    api_test(coop_auv_v0.env(**SHORT), num_cycles=30)


def test_pettingzoo_max_cycles():
    max_cycles_test(coop_auv_v0)


def test_pettingzoo_state():
    state_test(coop_auv_v0.env(**SHORT), coop_auv_v0.parallel_env(**SHORT))


def test_registered_with_pettingzoo():
    env = pettingzoo.make("parallel", coop_auv_env.ENV_ID, n_slaves=2)
    assert env.possible_agents == ["master_0", "slave_0", "slave_1"]
    assert pettingzoo.make("aec", coop_auv_env.ENV_ID).possible_agents[0] == "master_0"


@pytest.mark.parametrize("preset", ["realistic", "paper"])
def test_same_seed_same_episode_bit_for_bit_and_other_seeds_differ(preset):
    def run(seed):
        return rollout(coop_auv_v0.parallel_env(preset=preset, max_cycles=300), seed, 150)

    a, b, c = run(4), run(4), run(5)
    for (obs_a, rew_a, inf_a), (obs_b, rew_b, inf_b) in zip(a, b):
        for agent in obs_a:
            np.testing.assert_array_equal(obs_a[agent], obs_b[agent])
        assert rew_a == rew_b
        if rew_a is not None:
            np.testing.assert_array_equal(inf_a["slave_1"]["estimates"]["mhe"], inf_b["slave_1"]["estimates"]["mhe"])
    assert not np.array_equal(a[-1][0]["slave_0"], c[-1][0]["slave_0"])


@pytest.mark.parametrize("preset", ["realistic", "paper"])
def test_estimators_rerun_offline_on_logged_measurements_reproduce_the_pipeline(preset):
    env = coop_auv_v0.parallel_env(preset=preset, max_cycles=60, n_masters=2, n_slaves=3)
    log = rollout(env, 11, 60)
    reset_infos = log[0][2]
    offline = SlavePipeline(env.config)
    offline.reset(
        np.stack([reset_infos[a]["estimates"]["mhe"] for a in env.slaves]),
        np.stack([reset_infos[a]["covariances"]["mhe"] for a in env.slaves]),
    )
    for _, _, infos in log[1:]:
        motion, ranges = measurements_from_infos(infos, env.slaves)
        estimates = offline.step(motion, ranges)
        for i, agent in enumerate(env.slaves):
            for name in ("dr", "ekf", "mhe"):
                np.testing.assert_array_equal(estimates.mean[name][i], infos[agent]["estimates"][name])


def test_observations_hold_estimates_not_truth():
    env = coop_auv_v0.parallel_env(max_cycles=20)
    obs, _, infos = rollout(env, 2, 10)[-1]
    for agent in env.slaves:
        np.testing.assert_allclose(obs[agent][:2], infos[agent]["estimates"]["mhe"], rtol=1e-6)
        assert np.linalg.norm(obs[agent][:2] - infos[agent]["true_position"]) > 1e-3
    master = obs["master_0"]
    np.testing.assert_allclose(master[:2], infos["master_0"]["navigation"], rtol=1e-6)
    assert env.observation_space("master_0").contains(master)


def test_infos_nees_is_each_estimate_error_under_its_covariance():
    """Written out with the 2x2 inverse ``[[d, -b], [-c, a]] / (a d - b c)``, independent of
    :func:`estimators.nees`; the masters' ``mean_nees`` is its mean over the slaves."""
    env = coop_auv_v0.parallel_env(max_cycles=30, n_slaves=3)
    for _, _, infos in rollout(env, 3, 30)[1:]:
        for name in ("dr", "ekf", "mhe"):
            values = []
            for agent in env.slaves:
                info = infos[agent]
                x, y = info["estimates"][name] - info["true_position"]
                (a, b), (c, d) = info["covariances"][name]
                expected = (d * x * x - (b + c) * x * y + a * y * y) / (a * d - b * c)
                assert info["nees"][name] == pytest.approx(expected, rel=1e-9)
                values.append(expected)
            assert infos["master_0"]["mean_nees"][name] == pytest.approx(np.mean(values), rel=1e-9)


def test_infos_nis_covers_the_heard_pings_and_is_chi_square_in_a_white_noise_world():
    """Without biases, drift or outliers the filters' models are right, so the NIS of the pings
    heard is chi-square with 1 dof: its mean lies in the two-sided 95 % band (innovations of a
    consistent filter are white, so the samples are independent)."""
    white = dict(heading_bias_sigma=0.0, dvl_scale_bias_sigma=0.0, master_nav_drift=0.0, sound_speed_error=0.0)
    env = coop_auv_v0.parallel_env(max_cycles=100, n_slaves=3, multipath_rate=0.0, burst_rate=0.0, **white)
    samples = {"ekf": [], "mhe": []}
    for _, _, infos in rollout(env, 3, 100)[1:]:
        for agent in env.slaves:
            heard = [m for m, ping in zip(env.masters, infos[agent]["measurements"]["ranges"]) if ping is not None]
            for name, values in samples.items():
                assert sorted(infos[agent]["nis"][name]) == heard
                values += infos[agent]["nis"][name].values()
    for name, values in samples.items():
        lo, hi = chi2_band(len(values), 1)
        assert len(values) > 150 and lo < np.mean(values) < hi, name


def test_consider_variance_combines_the_masters_broadcasts_by_inverse_variance():
    variance = np.array([[4.0, np.nan], [4.0, 12.0], [np.nan, np.nan], [0.0, 9.0]])
    np.testing.assert_allclose(consider_variance(variance), [4.0, 1 / (1 / 4 + 1 / 12), 0.0, 9.0])


@pytest.mark.parametrize("estimate", [True, False])
def test_the_masters_drift_estimated_or_considered_keeps_the_mhe_consistent(estimate):
    """Master navigation drift alone (2 episodes, second half of 160 steps, one physics sub-step per
    step; with six a random master's is about 3): the MHE's mean NEES lies in [1, 3] with the
    drift estimated (``estimate_master_drift``) and with it in the range variance and the consider
    term instead; with neither it is about 10 (the drift is common to every ping and does not
    average out as the white range variance assumes)."""
    off = dict(heading_bias_sigma=0.0, dvl_scale_bias_sigma=0.0, sound_speed_error=0.0, max_cycles=160)
    config = make_config(**off, estimate_master_drift=estimate, physics_dt=make_config().decision_interval)
    core = EnvCore(config, 2)
    core.reset([np.random.default_rng(e) for e in range(2)])
    actions, nees = np.random.default_rng(0), []
    for k in range(config.max_cycles):
        step = core.step(actions.uniform(-1, 1, (2, 1, 2)), np.zeros((2, config.n_slaves, 2)))
        nees += list(step.nees["mhe"].ravel()) if k >= config.max_cycles // 2 else []
    log = step.result.ping_log
    assert log.navigation_sigma[log.heard].min() > 1.0 and (log.navigation_sigma[~log.heard] == 0).all()
    assert 1.0 < np.mean(nees) < 3.0, np.mean(nees)


def test_noise_free_dead_reckoning_equals_truth():
    quiet = dict(
        dvl_sigma_fraction=0.0,
        dvl_sigma_floor=0.0,
        dvl_scale_bias_sigma=0.0,
        heading_sigma=0.0,
        heading_bias_sigma=0.0,
        initial_sigma=1e-9,
        max_cycles=40,
    )
    env = coop_auv_v0.parallel_env(**quiet)
    for _, _, infos in rollout(env, 0, 40)[1:]:
        for agent in env.slaves:
            assert infos[agent]["errors"]["dr"] < 1e-6


def test_no_range_is_heard_beyond_the_modem_range():
    """Against the true distance each heard ping flew, the true sound speed times its travel time
    (the measured range carries multipath, noise and the sound-speed error, so it cannot tell)."""
    env = coop_auv_v0.parallel_env(max_range=400.0, max_cycles=120, loss_near=0.0, loss_far=0.0)
    sound_speed, heard = env.config.acoustic.sound_speed, 0

    def away(observations):  # fast, circling wide
        return {"master_0": np.array([1.0, 0.3], np.float32)}

    for _, _, infos in rollout(env, 3, 120, policy=away)[1:]:
        for agent in env.slaves:
            ping = infos[agent]["measurements"]["ranges"][0]
            distance = np.linalg.norm(infos["master_0"]["true_position"] - infos[agent]["true_position"])
            if ping is not None:
                heard += 1
                assert sound_speed * (ping["reception_time"] - ping["send_time"]) <= 400.0 * (1 + 1e-12)
            elif distance < 250.0:
                pytest.fail("a ping within range was lost with loss switched off")
    assert heard > 0


def test_solver_failure_falls_back_and_shows_in_infos():
    env = coop_auv_v0.parallel_env(max_cycles=10)
    env.core.pipeline.backend = FailingBackend(env.core.pipeline.backend)
    for _, _, infos in rollout(env, 1, 10)[1:]:
        assert infos["slave_1"]["solver_status"] == SolveStatus.FAILED.name
        assert infos["slave_0"]["solver_status"] == SolveStatus.OK.name
        assert np.isfinite(infos["slave_1"]["estimates"]["mhe"]).all()
        assert infos["master_0"]["solver_fallbacks"] == 1


def same(a, b) -> bool:
    """Whether two infos (nested dicts, lists, arrays, numbers, ``None``) are equal, bit for bit."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple) or a is None:
        return type(a) is type(b) and (a is None or len(a) == len(b) and all(map(same, a, b)))
    if isinstance(a, str):
        return a == b
    return np.array_equal(a, b, equal_nan=True)


def poison_arrival(env, slave):
    """NaN in ``slave``'s arrival mean: an input of every window problem the batched MHE solves
    (the lagging filter then stays NaN, so the fault persists)."""
    mhe = env.core.pipeline.filters["mhe"]
    mean, cov = mhe._arrival
    mean = mean.copy()
    mean[slave] = np.nan
    mhe._arrival = mean, cov


def test_a_slave_whose_window_fails_inside_the_solver_falls_back_alone_and_infos_say_so():
    """Fault injection from step 8 on: slave 1's windows fail inside the compiled solver (NaN
    in). Its MHE falls back to the newest node's filter, infos say so, and the other slaves'
    infos and observations are bit-identical to a clean run's."""
    clean, faulty = coop_auv_v0.parallel_env(max_cycles=14), coop_auv_v0.parallel_env(max_cycles=14)
    clean.reset(seed=3), faulty.reset(seed=3)
    rng = np.random.default_rng(3)
    for k in range(14):
        if k == 8:
            poison_arrival(faulty, 1)
        actions = {a: rng.uniform(-1, 1, 2) for a in clean.agents}
        (obs, _, _, _, infos), (obs_f, _, _, _, infos_f) = clean.step(actions), faulty.step(actions)
        for agent in ("slave_0", "slave_2"):
            assert same(infos_f[agent], infos[agent]) and same(obs_f[agent], obs[agent]), (k, agent)
        fault = infos_f["slave_1"]
        assert fault["solver_status"] == (SolveStatus.FAILED.name if k >= 8 else infos["slave_1"]["solver_status"])
        assert infos_f["master_0"]["solver_fallbacks"] == infos["master_0"]["solver_fallbacks"] + (k >= 8)
        assert np.isfinite(fault["estimates"]["mhe"]).all() and np.isfinite(fault["covariances"]["mhe"]).all()
        assert np.isfinite(obs_f["slave_1"]).all() and np.isfinite(obs_f["master_0"]).all()
        for name in ("dr", "ekf"):  # the slave's other estimators never see the fault
            np.testing.assert_array_equal(fault["estimates"][name], infos["slave_1"]["estimates"][name])
    assert fault["errors"]["mhe"] < 50.0  # the fallback still localizes the slave


def test_an_acoustic_blackout_leaves_the_estimators_dead_reckoning_and_infos_say_so():
    env = coop_auv_v0.parallel_env(max_cycles=8, loss_near=1.0, loss_far=1.0)
    for obs, _, infos in rollout(env, 4, 8)[1:]:
        for agent in env.slaves:
            info = infos[agent]
            assert info["measurements"]["ranges"] == [None] and not info["ranges_used"].any()
            assert info["solver_status"] == SolveStatus.OK.name and np.isfinite(obs[agent]).all()
            assert info["nis"] == {"ekf": {}, "mhe": {}}
            for name in ("ekf", "mhe"):  # nothing heard: nothing but the motion to go on
                np.testing.assert_allclose(info["estimates"][name], info["estimates"]["dr"], atol=1e-9)


def refuse_to_load(path, *args, **kwargs):
    raise OSError(f"{path}: invalid ELF header")


@pytest.mark.parametrize("fault", ["compile", "load"])
def test_a_kernel_that_will_not_compile_or_load_leaves_the_episode_on_the_vm(monkeypatch, tmp_path, fault):
    reference = rollout(coop_auv_v0.parallel_env(max_cycles=6), 2, 6)
    monkeypatch.setenv("COOP_AUV_CACHE", str(tmp_path))
    if fault == "compile":
        monkeypatch.setenv("CC", "false")
    else:
        monkeypatch.setattr(ctypes, "CDLL", refuse_to_load)
    env = coop_auv_v0.parallel_env(max_cycles=6)
    with pytest.warns(UserWarning, match="the compiled kernel failed.*using CasADi's VM"):
        log = rollout(env, 2, 6)
    assert all(not k.compiled for k in env.core.pipeline.backend._kernels.values())
    for (_, _, infos), (_, _, expected) in zip(log[1:], reference[1:]):
        for agent in env.slaves:
            assert infos[agent]["solver_status"] == expected[agent]["solver_status"]
            np.testing.assert_allclose(infos[agent]["estimates"]["mhe"], expected[agent]["estimates"]["mhe"], atol=1e-6)


@pytest.mark.parametrize(
    ("action", "message"),
    [
        ({"master_0": np.array([np.nan, 0.0])}, "must be finite"),
        ({"master_0": np.zeros(3)}, r"expected shape \(2,\)"),
        ({"master_7": np.zeros(2)}, "unknown or finished agent 'master_7'"),
    ],
)
def test_bad_actions_raise_and_leave_the_episode_intact(action, message):
    env = coop_auv_v0.parallel_env(max_cycles=5)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=message):
        env.step(action)
    reference = coop_auv_v0.parallel_env(max_cycles=5)
    reference.reset(seed=0)
    np.testing.assert_array_equal(env.step({})[0]["slave_0"], reference.step({})[0]["slave_0"])


def test_out_of_bounds_actions_are_clipped():
    a, b = coop_auv_v0.parallel_env(max_cycles=5), coop_auv_v0.parallel_env(max_cycles=5)
    a.reset(seed=0), b.reset(seed=0)
    big = a.step({"master_0": np.array([5.0, -9.0]), "slave_0": np.array([3.0, 3.0])})
    clipped = b.step({"master_0": np.array([1.0, -1.0]), "slave_0": np.array([1.0, 1.0])})
    for agent in ("master_0", "slave_0"):
        np.testing.assert_array_equal(big[0][agent], clipped[0][agent])
        assert big[1][agent] == clipped[1][agent]


def test_stepping_after_the_end_raises():
    env = coop_auv_v0.parallel_env(max_cycles=2)
    rollout(env, 0, 2)
    with pytest.raises(RuntimeError, match="episode has ended"):
        env.step({})


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"preset": "ocean"}, "preset: must be one of"),
        ({"n_slavs": 2}, "n_slavs: unknown configuration key"),
        ({"n_slaves": 0}, "n_slaves"),
        ({"window": 0}, "window"),
        ({"backend": "gpu"}, "backend"),
        ({"render_mode": "ascii"}, "render_mode: must be one of"),
    ],
)
def test_configuration_errors_name_the_key(kwargs, message):
    with pytest.raises(ValueError, match=message):
        coop_auv_v0.parallel_env(**kwargs)


def test_an_env_without_render_mode_never_imports_matplotlib():
    code = (
        "import sys; from coop_auv_env import coop_auv_v0; e = coop_auv_v0.parallel_env(max_cycles=3); "
        "e.reset(seed=0); [e.step({}) for _ in range(3)]; e.render(); "
        "assert 'matplotlib' not in sys.modules, 'matplotlib imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_pettingzoo_render():
    render_test(lambda render_mode=None: coop_auv_v0.env(render_mode=render_mode, max_cycles=5))


def test_rgb_array_frames_of_an_episode():
    env = coop_auv_v0.parallel_env(render_mode="rgb_array", max_cycles=8)
    rollout(env, 0, 8)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 8
    env.close()


def test_true_parameters_in_infos_are_what_the_slaves_estimate():
    """The infos' true bias parameters have the estimators' sign conventions: over a long episode
    the bias-aware EKF's and MHE's heading estimates go to them, from a prior of zero."""
    env = coop_auv_v0.parallel_env(n_slaves=1, max_cycles=300)
    policy = make_policy("circle")
    observations, infos = env.reset(seed=3)
    policy.reset(env.config, 3)
    truth = infos["slave_0"]["true_parameters"]["heading"]
    sigma = env.config.sensors.heading_bias_sigma
    assert abs(truth) > 0.5 * sigma  # a bias large enough that a wrong sign would show
    while env.agents:
        observations, _, _, _, infos = env.step({"master_0": policy.act(observations["master_0"])})
    for name in ("ekf", "mhe"):
        assert abs(infos["slave_0"]["parameters"][name]["heading"] - truth) < 0.2 * sigma


def test_true_drift_in_infos_is_what_the_slaves_estimate():
    """The infos' true master drift has the estimators' convention (m of navigation error per m
    travelled, as :class:`estimators.BiasModel` estimates it): over a long episode circling, with a
    drift of 1.7 prior sigmas along x, the EKF's and MHE's estimates come within 3 of their
    reported sigmas of it, those well below the prior's (a wrong sign would be 10 sigmas off)."""
    env = coop_auv_v0.parallel_env(n_slaves=1, max_cycles=300)
    policy = make_policy("circle")
    observations, infos = env.reset(seed=4)
    policy.reset(env.config, 4)
    truth, prior = infos["slave_0"]["true_parameters"]["drift_x_0"], env.core.pipeline.biases.master_drift
    assert abs(truth) > 1.5 * prior
    while env.agents:
        observations, _, _, _, infos = env.step({"master_0": policy.act(observations["master_0"])})
    column = env.core.pipeline.biases.names.index("drift_x_0")
    for name in ("ekf", "mhe"):
        sigma = env.core.estimates.parameter_sigma[name][0, column]
        assert sigma < 0.3 * prior
        assert abs(infos["slave_0"]["parameters"][name]["drift_x_0"] - truth) < 3 * sigma


def test_the_estimator_section_reaches_both_gated_filters():
    """``gate`` and ``readmit_after`` of the configuration are the EKF's and the MHE's."""
    pipeline = SlavePipeline(make_config(gate=4.0, readmit_after=7))
    pipeline.reset(np.zeros((3, 2)), np.tile(np.eye(2), (3, 1, 1)))
    for name in ("ekf", "mhe"):
        assert (pipeline.filters[name].gate, pipeline.filters[name].runs.after) == (4.0, 7)
