"""Recorded datasets: the replay equals the env's online estimates bit for bit, the file round
trips, your own estimator runs on it, and bad files and arguments give errors naming them."""

import warnings

import numpy as np
import pytest

from agents.cli import main as cli
from agents.policies import make_policy
from coop_auv_env import dataset, make_config, pipeline
from estimators import ExtendedKalmanFilter, Ranges, paired_ranges

CASES = {
    "realistic": {"n_slaves": 2, "n_masters": 2, "max_cycles": 25},  # losses, outliers, gating
    "paper": {"n_slaves": 1, "max_cycles": 25},  # paired squared ranges
}


@pytest.fixture(scope="module", params=sorted(CASES))
def recorded(request, tmp_path_factory):
    config = make_config(request.param, **CASES[request.param])
    path = tmp_path_factory.mktemp("data") / f"{request.param}.npz"
    dataset.record(config, make_policy("circle"), episodes=2, seed=5).save(path)
    return path, config


def test_replay_of_a_recorded_file_equals_the_online_pipeline_bit_for_bit(recorded):
    path, config = recorded
    data = dataset.load(path)
    assert data.config == config and data.mask.any() and data.truth.shape == (2, 26, config.n_slaves, 2)
    replay = dataset.run_estimators(path)
    for name in ("dr", "ekf", "mhe"):
        np.testing.assert_array_equal(replay[name].estimates, data.online(name))
        np.testing.assert_array_equal(replay[name].errors, np.linalg.norm(data.online(name) - data.truth, axis=-1))
        cov = data.online_cov(name)
        assert cov.shape == (*data.truth.shape, 2) and (np.linalg.eigvalsh(cov) > 0).all()
        np.testing.assert_array_equal(cov[:, 0], data.prior_cov)  # every estimator starts from the prior


class MyEKF:
    """A researcher's estimator: an EKF that pairs the ranges itself when the paper's model is on,
    estimates the configured biases and treats the others as white noise."""

    def __init__(self, mean, cov, config):
        est = config.estimator
        self.biases, self.every = pipeline.estimated_biases(config), pipeline.sensor_biases(config)
        self.filter = ExtendedKalmanFilter(mean, cov, range_model=est.range_model, gate=est.gate, biases=self.biases)
        self.paired, self.previous = est.paired, Ranges.empty(len(mean), config.n_masters)

    def step(self, motion, ranges):
        if self.paired:
            ranges, self.previous = paired_ranges(ranges, self.previous, motion), ranges
        return self.filter.step(*pipeline.unmodelled_inputs(motion, ranges, self.every, self.biases))


def test_your_own_estimator_runs_on_the_recorded_ranges(recorded):
    path, _ = recorded
    replay = dataset.run_estimators(path, estimators=("ekf",), factories={"mine": MyEKF})
    np.testing.assert_array_equal(replay["mine"].estimates, replay["ekf"].estimates)
    np.testing.assert_array_equal(replay["mine"].errors, replay["ekf"].errors)


def test_pcrlb_of_a_dataset_is_per_episode_node_and_slave(recorded):
    path, config = recorded
    data = dataset.load(path)
    strict = not dataset.bound_assumptions_broken(config)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        bound = dataset.pcrlb(data)
    assert bool(caught) != strict  # warns exactly when the bound is approximate
    assert bound.shape == (2, 26, config.n_slaves)
    np.testing.assert_allclose(bound[:, 0], config.estimator.initial_sigma * np.sqrt(2.0))
    assert np.all(bound[:, -1] < bound[:, 0])


def test_bad_files_and_arguments_name_them(tmp_path, recorded):
    missing = tmp_path / "missing.npz"
    with pytest.raises(FileNotFoundError, match="missing.npz: no such dataset file"):
        dataset.load(missing)
    future = tmp_path / "future.npz"
    np.savez(future, format_version=99)
    with pytest.raises(ValueError, match="future.npz: format_version 99 is not supported"):
        dataset.load(future)
    text = tmp_path / "notes.npz"
    text.write_text("not numpy")
    with pytest.raises(ValueError, match="notes.npz: not a coop-auv dataset"):
        dataset.run_estimators(text)
    with pytest.raises(ValueError, match="estimators: unknown name 'ukf'"):
        dataset.run_estimators(recorded[0], estimators=("ukf",))


def test_record_command_writes_a_loadable_file(tmp_path, capsys):
    out = tmp_path / "runs" / "two.npz"
    cli(["record", "--episodes", "2", "--out", str(out), "--preset", "paper", "--set", "max_cycles=4"])
    assert f"format_version {dataset.FORMAT_VERSION}" in capsys.readouterr().out
    assert dataset.load(out).truth.shape == (2, 5, 3, 2)
    with pytest.raises(SystemExit, match="--episodes: must be >= 1, got 0"):
        cli(["record", "--episodes", "0", "--out", str(out)])
    with pytest.raises(SystemExit, match="--out: must be a .npz file"):
        cli(["record", "--out", str(tmp_path / "x.csv")])
