"""Recorded datasets: the replay equals the env's online estimates bit for bit, the file round
trips, your own estimator runs on it, and bad files and arguments give errors naming them."""

import dataclasses
import json
import re
import warnings
import zipfile

import numpy as np
import pytest

from agents.cli import main as cli
from agents.policies import make_policy
from coop_auv_env import coop_auv_v0, dataset, make_config, pipeline
from estimators import ExtendedKalmanFilter, Motion, Ranges, paired_ranges, pcrlb_covariances
from estimators.biases import PARAMETERS
from estimators.pcrlb import BiasParameters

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


@pytest.mark.parametrize("recorded", ["realistic"], indirect=True)  # two slaves: one drops out
def test_a_slave_whose_ranges_drop_out_goes_on_alone(recorded):
    """Fault injection into a sensor stream: slave 0 hears nothing in steps 5 to 14. Its estimates
    stay finite and come back near the truth, and slave 1's replay is bit-identical to the clean one."""
    data = dataset.load(recorded[0])
    mask = data.mask.copy()
    mask[:, 5:15, 0] = False
    assert data.mask[:, 5:15, 0].any()  # something was heard there
    clean, dropped = dataset.run_estimators(data), dataset.run_estimators(dataclasses.replace(data, mask=mask))
    for name in ("dr", "ekf", "mhe"):
        np.testing.assert_array_equal(dropped[name].estimates[:, :, 1], clean[name].estimates[:, :, 1])
        assert np.isfinite(dropped[name].estimates).all()
    np.testing.assert_array_equal(dropped["dr"].estimates, clean["dr"].estimates)
    assert not np.array_equal(dropped["mhe"].estimates[:, :, 0], clean["mhe"].estimates[:, :, 0])
    errors = dropped["mhe"].errors[:, :, 0]
    assert (errors[:, -1] < errors[:, 6:16].max(axis=1)).all()  # nodes 6-15 end the deaf steps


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


def _bound_with(data: dataset.Dataset, sigmas: tuple[float, ...], drift: float = 0.0) -> np.ndarray:
    """``(E * S, K + 1)`` the bound of ``data`` with the three bias parameters' prior ``sigmas``
    (0: known at their recorded true values) and the masters' drift sigma ``drift`` (0: none),
    straight from :mod:`estimators.pcrlb`."""
    e, n, s = data.truth.shape[:3]
    rows = lambda a, k: a[:, k].reshape(e * s, *a.shape[3:])  # noqa: E731
    motions = [Motion(rows(data.displacement, k), rows(data.process_cov, k)) for k in range(n - 1)]
    ranges = [Ranges(**{f: rows(getattr(data, f), k) for f in dataset.RANGE_FIELDS}) for k in range(n - 1)]
    truth = np.swapaxes(data.truth, 1, 2).reshape(e * s, n, 2)
    theta = BiasParameters(
        PARAMETERS, sigmas, data.true_parameters.reshape(e * s, 3), drift_sigma=drift, masters=data.config.n_masters
    )
    cov = pcrlb_covariances(data.prior_cov.reshape(e * s, 2, 2), motions, truth, ranges, theta)
    return np.sqrt(np.trace(cov[..., :2, :2], axis1=2, axis2=3))


def test_the_bound_of_a_biased_world_has_the_biases_unknown(recorded):
    path, config = recorded
    data = dataset.load(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        bound = np.swapaxes(dataset.pcrlb(data), 1, 2).reshape(-1, data.truth.shape[1])
    known = _bound_with(data, (0.0, 0.0, 0.0))
    if not np.any(data.true_parameters):  # the paper preset: no biases, the white-noise bound
        np.testing.assert_allclose(bound, known, rtol=1e-12)
        return
    sigmas = pipeline.sensor_biases(config)
    unknown = _bound_with(data, (sigmas.heading, sigmas.dvl_scale, sigmas.range_scale), sigmas.master_drift)
    np.testing.assert_allclose(bound, unknown)
    assert np.all(bound >= known * (1 - 1e-9)) and np.any(bound > known * 1.01)  # never below theta known
    if sigmas.master_drift:  # nor below the masters' broadcast positions taken as exact
        exact = _bound_with(data, (sigmas.heading, sigmas.dvl_scale, sigmas.range_scale))
        assert np.all(bound >= exact * (1 - 1e-9)) and np.any(bound > exact * 1.01)


def test_the_recorded_true_parameters_are_the_episodes(recorded):
    path, config = recorded
    data = dataset.load(path)
    env = coop_auv_v0.parallel_env(config=config)
    for e, seed in enumerate(data.seeds):
        _, infos = env.reset(seed=int(seed))
        truth = [[infos[a]["true_parameters"][name] for name in PARAMETERS] for a in env.slaves]
        np.testing.assert_array_equal(data.true_parameters[e], truth)
    assert np.any(data.true_parameters) == (config.sensors.heading_bias_sigma > 0)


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


def test_record_command_writes_a_loadable_file(tmp_path, capsys, cli_error):
    out = tmp_path / "runs" / "two.npz"
    cli(["record", "--episodes", "2", "--out", str(out), "--preset", "paper", "--set", "max_cycles=4"])
    assert f"format_version {dataset.FORMAT_VERSION}" in capsys.readouterr().out
    assert dataset.load(out).truth.shape == (2, 5, 3, 2)
    assert "--episodes: must be >= 1, got 0" in cli_error(["record", "--episodes", "0", "--out", str(out)])
    assert "--out: must be a .npz file" in cli_error(["record", "--out", str(tmp_path / "x.csv")])


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """A one-episode paper dataset of 4 steps (5 nodes) and 3 slaves, saved uncompressed."""
    data = dataset.record(make_config("paper", max_cycles=4), make_policy("circle"), episodes=1, seed=2)
    path = tmp_path_factory.mktemp("small") / "small.npz"
    np.savez(path, **arrays_of(data))
    return path, data


def arrays_of(data):
    return {"format_version": dataset.FORMAT_VERSION, "config": dataset.config_to_json(data.config)} | {
        name: getattr(data, name) for name in dataset.SCHEMA
    }


def test_the_schema_covers_every_field_and_the_format_table_states_it():
    assert set(dataset.SCHEMA) == {f.name for f in dataclasses.fields(dataset.Dataset)} - {"config"}
    documented = {}
    for row in re.findall(r"^\| (``.*?) \| (\(.*?\)) \|", dataset.__doc__, re.MULTILINE):
        names, shapes = re.findall(r"``(\w+)``", row[0]), re.findall(r"\([^)]*\)", row[1])
        documented |= dict(zip(names, shapes * len(names) if len(shapes) == 1 else shapes))
    for name, (axes, _) in dataset.SCHEMA.items():
        assert documented[name].replace(",)", ")") == "(" + ", ".join(map(str, axes)) + ")", name


def _reconfigured(text, **changes):
    values = json.loads(text)
    for key, value in changes.items():
        section, _, name = key.rpartition(".")
        (values[section] if section else values)[name] = value
    return json.dumps(values)


CORRUPTIONS = {
    "missing field": (lambda a: a.pop("mask"), rf"format_version {dataset.FORMAT_VERSION} file lacks \['mask'\]"),
    "re-shaped field": (lambda a: a.update(truth=a["truth"][:, :3]), r"truth: expected shape \(E, K\+1, S, 2\)"),
    "integer mask": (lambda a: a.update(mask=a["mask"].astype(int)), "mask: expected dtype bool, got int64"),
    "float seeds": (lambda a: a.update(seeds=a["seeds"] + 0.5), "seeds: expected dtype integer"),
    "pickled field": (lambda a: a.update(time=a["time"].astype(object)), "time: unreadable"),
    "bad version": (lambda a: a.update(format_version="3"), "format_version: expected an integer"),
    "bad JSON": (lambda a: a.update(config="{not json"), "config: not JSON"),
    "config not a string": (lambda a: a.update(config=np.zeros(2)), "config: expected a JSON string"),
    "bad config value": (lambda a: a.update(config=_reconfigured(a["config"], n_slaves=0)), "config: n_slaves"),
    "unknown config key": (
        lambda a: a.update(config=_reconfigured(a["config"], **{"mission.depth": 3})),
        "config: mission.depth: unknown configuration key",
    ),
    "section not an object": (
        lambda a: a.update(config=_reconfigured(a["config"], mission=[1])),
        "config: mission: expected a JSON object",
    ),
}


@pytest.mark.parametrize("corruption", sorted(CORRUPTIONS))
def test_a_corrupt_file_raises_a_value_error_naming_the_file_and_the_field(small, tmp_path, corruption):
    corrupt, message = CORRUPTIONS[corruption]
    arrays = arrays_of(small[1])
    corrupt(arrays)
    path = tmp_path / "bad.npz"
    np.savez(path, **arrays)
    with pytest.raises(ValueError, match=f"bad.npz: {message}"):
        dataset.load(path)


def test_a_truncated_or_damaged_zip_raises_a_value_error_naming_the_file(small, tmp_path):
    good = small[0].read_bytes()
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good[: len(good) // 2])
    with pytest.raises(ValueError, match=r"truncated.npz: not a coop-auv dataset \(.npz\)"):
        dataset.load(truncated)
    with zipfile.ZipFile(small[0]) as archive:  # one byte of truth's data flipped: its CRC fails
        member = archive.getinfo("truth.npy")
        at = member.header_offset + 30 + len(member.filename) + len(member.extra) + member.file_size // 2
    damaged = tmp_path / "damaged.npz"
    damaged.write_bytes(good[:at] + bytes([good[at] ^ 0xFF]) + good[at + 1 :])
    with pytest.raises(ValueError, match="damaged.npz: truth: unreadable"):
        dataset.load(damaged)
    bare = tmp_path / "bare.npz"
    with bare.open("wb") as file:
        np.save(file, np.zeros(3))
    with pytest.raises(ValueError, match="bare.npz: not a coop-auv dataset"):
        dataset.load(bare)


def test_a_dataset_is_checked_when_built(small):
    data = small[1]
    assert dataset.load(small[0]).truth.shape == (1, 5, 3, 2)
    cut = r"truth: expected shape \(E, K\+1, S, 2\) = \(1, 5, 3, 2\), got \(1, 3, 3, 2\)"
    with pytest.raises(ValueError, match=cut):
        dataclasses.replace(data, truth=data.truth[:, :3])
    with pytest.raises(ValueError, match="mask: expected dtype bool"):
        dataclasses.replace(data, mask=data.mask.astype(np.int8))
    with pytest.raises(ValueError, match=r"truth: expected shape \(E, K\+1, S, 2\) = \(1, 5, 2, 2\)"):
        dataclasses.replace(data, config=make_config("paper", max_cycles=4, n_slaves=2))
    with pytest.raises(ValueError, match="config: expected an EnvConfig, got dict"):
        dataclasses.replace(data, config={})
