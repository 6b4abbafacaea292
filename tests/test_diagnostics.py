"""Ping geometry and information diagnostics (:mod:`estimators.geometry`, :mod:`agents.diagnostics`):
the metrics on constructed cases with known answers, the information added against a Kalman
update written out here, the same arrays from an episode and from its recorded dataset, and
``coop-auv analyze`` redrawing exactly what ``coop-auv evaluate`` plotted."""

import warnings

import numpy as np
import pytest

from agents import diagnostics, evaluate
from agents.episodes import Episode, run_episode
from agents.policies import make_policy
from coop_auv_env import dataset, make_config
from coop_auv_env.env import CoopAUVEnv
from estimators import ExtendedKalmanFilter, Motion, Ranges, geometry

SIGMA = 2.0
CYCLES = 8


def metrics(anchors, sigma=SIGMA, window=None):
    """``lambda_min``, the whole ``G`` and the circular spread of pings, one a step, from
    ``anchors`` ``(T, 2)`` seen from a slave at the origin, over a window of every step."""
    anchors = np.asarray(anchors, float)[:, None, None, :]  # (T, S=1, M=1, 2)
    t = len(anchors)
    heard, sigmas = np.ones((t, 1, 1), bool), np.full((t, 1, 1), sigma)
    theta = geometry.bearings(np.zeros((t, 1, 2)), anchors, heard)
    g = geometry.window_information(theta, sigmas, heard, window or t)
    return geometry.smallest_eigenvalue(g)[-1, 0], g[-1, 0], geometry.circular_spread(theta, heard, window or t)[-1, 0]


def test_two_orthogonal_bearings_give_one_over_sigma_squared_each_way():
    low, g, spread = metrics([[300.0, 0.0], [0.0, 50.0]])
    np.testing.assert_allclose(g, np.eye(2) / SIGMA**2, atol=1e-15)
    assert low == pytest.approx(1 / SIGMA**2)
    assert spread == pytest.approx(1 - np.sqrt(2) / 2)  # |e^0 + e^{i pi/2}| / 2


def test_one_bearing_gives_no_information_across_it():
    low, g, spread = metrics([[100.0, 100.0], [200.0, 200.0], [1000.0, 1000.0]])
    assert low == pytest.approx(0.0, abs=1e-12)
    assert np.trace(g) == pytest.approx(3 / SIGMA**2)
    assert spread == pytest.approx(0.0, abs=1e-12)


def test_a_full_circle_of_pings_gives_n_over_two_sigma_squared_both_ways():
    n = 8
    angles = 2 * np.pi * np.arange(n) / n
    low, g, spread = metrics(700.0 * np.stack([np.cos(angles), np.sin(angles)], 1))
    np.testing.assert_allclose(g, n / (2 * SIGMA**2) * np.eye(2), atol=1e-12)
    assert low == pytest.approx(n / (2 * SIGMA**2))
    assert spread == pytest.approx(1.0)


def test_the_window_keeps_only_its_last_steps_and_unheard_slots_count_for_nothing():
    # bearings 0, 90, 180 deg: a window of 2 sees 90 and 180 only
    low, g, _ = metrics([[100.0, 0.0], [0.0, 100.0], [-100.0, 0.0]], window=2)
    np.testing.assert_allclose(g, np.eye(2) / SIGMA**2, atol=1e-15)
    heard = np.array([[[True, False]]])
    theta = geometry.bearings(np.zeros((1, 1, 2)), np.array([[[[5.0, 0.0], [0.0, 0.0]]]]), heard)
    assert np.isnan(theta[0, 0, 1])
    g = geometry.window_information(theta, np.full((1, 1, 2), SIGMA), heard, 3)
    np.testing.assert_allclose(g[0, 0], [[1 / SIGMA**2, 0], [0, 0]], atol=1e-15)
    assert np.isnan(geometry.circular_spread(theta, np.zeros_like(heard), 3)).all()  # nothing heard


def test_information_added_is_the_kalman_update_of_the_covariance_written_out():
    mean, cov = np.array([[10.0, -20.0]]), np.array([[[25.0, 4.0], [4.0, 9.0]]])
    motion = Motion(np.array([[3.0, 1.0]]), np.array([[[2.0, 0.5], [0.5, 1.0]]]))
    anchor, depth, sigma, z = np.array([400.0, 300.0]), 30.0, 1.5, 500.0
    ranges = Ranges(
        range=np.array([[z]]),
        sigma=np.array([[sigma]]),
        anchor=anchor[None, None],
        depth_difference=np.array([[depth]]),
        offset=np.zeros((1, 1, 2)),
        mask=np.array([[True]]),
        fraction=np.array([[1.0]]),
    )
    ekf = ExtendedKalmanFilter(mean, cov)
    ekf.step(motion, ranges)
    # by hand: predict (eq. 10), H = d(slant range)/dx at the prediction, P+ = (I - K H) P-
    prior_mean, prior = mean[0] + motion.displacement[0], cov[0] + motion.covariance[0]
    d = prior_mean - anchor
    h = (d / np.sqrt(d @ d + depth**2))[None]
    gain = prior @ h.T / (h @ prior @ h.T + sigma**2)
    posterior = (np.eye(2) - gain @ h) @ prior
    expected = np.log(np.linalg.det(prior)) - np.log(np.linalg.det(posterior))
    np.testing.assert_allclose(ekf.predicted_cov[0], prior, rtol=1e-12)
    np.testing.assert_allclose(ekf.cov[0], posterior, rtol=1e-9)
    assert geometry.information_added(ekf.predicted_cov, ekf.cov)[0] == pytest.approx(expected, rel=1e-9)
    assert expected > 0.1  # a range that tells something


def test_the_env_reports_the_drop_of_its_own_ekf_covariance_over_each_step():
    config = make_config("paper", max_cycles=CYCLES)  # no bias states: the prediction is P + Q
    env = CoopAUVEnv(config=config)
    env.reset(seed=2)
    ekf = env.core.pipeline.filters["ekf"]
    informed = 0
    for _ in range(CYCLES):
        before = ekf.state_cov.copy()
        infos = env.step({a: np.array([1.0, 0.3]) for a in env.agents})[-1]
        for i, slave in enumerate(env.slaves):
            q = infos[slave]["measurements"]["motion"]["covariance"]
            expected = np.linalg.slogdet(before[i] + q)[1] - np.linalg.slogdet(ekf.cov[i])[1]
            assert infos[slave]["information"] == pytest.approx(expected, rel=1e-9, abs=1e-12)
            informed += expected > 1e-6
    assert informed > 0


@pytest.fixture(scope="module")
def episode_and_dataset():
    config = make_config(max_cycles=CYCLES)
    episode = run_episode(CoopAUVEnv(config=config), make_policy("circle"), 4)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the realistic preset's bound is approximate, as it says
        recorded = dataset.diagnostics(dataset.record(config, make_policy("circle"), 1, seed=4))
    return episode, recorded


def test_a_recorded_dataset_gives_the_episode_s_diagnostics(episode_and_dataset):
    episode, recorded = episode_and_dataset
    assert set(episode.diagnostics) | {"error"} == set(recorded)
    for name, value in episode.diagnostics.items():
        np.testing.assert_allclose(recorded[name][0], value, rtol=1e-12, atol=1e-12, err_msg=name)
    np.testing.assert_allclose(recorded["error"][0], episode.errors["mhe"], rtol=1e-12)
    assert np.isfinite(episode.diagnostics["bearing"]).any() and (episode.diagnostics["pcrlb"] > 0).all()


def test_episode_metrics_are_the_means_of_the_per_step_arrays(episode_and_dataset):
    episode = episode_and_dataset[0]
    d, m = episode.diagnostics, episode.metrics()
    assert m["window_min_eigenvalue"] == pytest.approx(d["window_min_eigenvalue"].mean())
    assert m["mean_ping_range"] == pytest.approx(np.nanmean(d["range"]))
    assert m["information_per_slave"] == pytest.approx(d["information"].sum() / d["information"].shape[1])
    assert m["pcrlb_rmse"] == pytest.approx(np.sqrt(np.mean(d["pcrlb"] ** 2)))
    again = Episode.from_arrays(episode.arrays())  # the journal's round trip
    assert again.metrics() == m


def test_analyze_redraws_exactly_the_data_evaluate_plotted(tmp_path, monkeypatch, capsys):
    drawn = []
    draw = diagnostics.draw
    monkeypatch.setattr(diagnostics, "draw", lambda out, data: (drawn.append(data), draw(out, data)))
    argv = ["--policies", "stationary,circle", "--episodes", "2", "--set", f"max_cycles={CYCLES}"]
    summary = evaluate.main([*argv, "--out", str(tmp_path)])
    assert all(np.isfinite(summary[p]["pcrlb_rmse"]) for p in summary)
    for name in diagnostics.FIGURES:
        (tmp_path / name).unlink()
    from agents.cli import main

    main(["analyze", str(tmp_path)])
    assert "min eig" in capsys.readouterr().out
    assert all((tmp_path / name).stat().st_size > 1000 for name in diagnostics.FIGURES)
    plotted, redrawn = drawn
    assert plotted.keys() == redrawn.keys() == set(diagnostics.FIGURES)
    for figure, per_policy in plotted.items():
        assert per_policy.keys() == redrawn[figure].keys() == summary.keys()
        for policy, arrays in per_policy.items():
            assert arrays.keys() == redrawn[figure][policy].keys()
            for name, value in arrays.items():
                np.testing.assert_array_equal(redrawn[figure][policy][name], value, err_msg=f"{figure} {name}")
                assert redrawn[figure][policy][name].dtype == value.dtype
    spread = plotted["error_vs_spread.png"]
    assert spread["circle"]["min_eigenvalue"].shape == (2,)
    assert not np.array_equal(spread["circle"]["min_eigenvalue"], spread["stationary"]["min_eigenvalue"])


def test_analyze_bad_input_is_one_line_naming_run_dir(cli_error, tmp_path):
    assert "RUN_DIR" in cli_error(["analyze"])
    assert "RUN_DIR" in cli_error(["analyze", str(tmp_path / "nowhere")])
    empty = cli_error(["analyze", str(tmp_path)])
    assert "RUN_DIR" in empty and "episodes.csv" in empty
