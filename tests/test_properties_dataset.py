"""Property-based tests of dataset files (Hypothesis): a truncated file, a field removed, re-shaped
or of another dtype raises a ``ValueError`` naming the file and the field; a file that loads
replays to finite estimates."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st
from properties import fast

from agents.policies import make_policy
from coop_auv_env import dataset, make_config

FIELDS = sorted(dataset.SCHEMA)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> tuple[dict[str, np.ndarray], bytes]:
    """The arrays of a two-episode, three-step, two-slave realistic recording, and its ``.npz`` bytes."""
    data = dataset.record(make_config(n_slaves=2, max_cycles=3), make_policy("circle"), episodes=2, seed=4)
    arrays = {"format_version": dataset.FORMAT_VERSION, "config": dataset.config_to_json(data.config)}
    arrays |= {name: getattr(data, name) for name in dataset.SCHEMA}
    path = tmp_path_factory.mktemp("recorded") / "good.npz"
    np.savez(path, **arrays)
    return arrays, path.read_bytes()


def load_fails_naming(path, *names: str) -> None:
    with pytest.raises(ValueError) as error:
        dataset.load(path)
    message = str(error.value)
    assert message.startswith(f"{path}: ") and all(name in message for name in names), message


@fast(20)
@given(fraction=st.floats(0.0, 0.999))
def test_a_truncated_file_raises_naming_it(recorded, tmp_path_factory, fraction):
    good = recorded[1]
    path = tmp_path_factory.mktemp("cut") / "cut.npz"
    path.write_bytes(good[: int(fraction * len(good))])
    load_fails_naming(path)


@fast(20)
@given(name=st.sampled_from(["format_version", "config", *FIELDS]))
def test_a_file_without_a_field_raises_naming_it(recorded, tmp_path_factory, name):
    arrays = dict(recorded[0])
    del arrays[name]
    path = tmp_path_factory.mktemp("missing") / "missing.npz"
    np.savez(path, **arrays)
    load_fails_naming(path, name)


def reshaped(array: np.ndarray, how: str, axis: int) -> np.ndarray:
    """``array`` with one more axis, one fewer, or one axis cut short or doubled."""
    axis = axis % max(array.ndim, 1)
    if how == "add":
        return array[None]
    if how == "drop":
        return array.reshape(-1)[: array.size // 2] if array.ndim == 1 else np.take(array, 0, axis)
    if how == "cut":
        return np.take(array, range(array.shape[axis] - 1), axis)
    return np.concatenate([array, array], axis)


@fast(40)
@given(name=st.sampled_from(FIELDS), how=st.sampled_from(["add", "drop", "cut", "double"]), axis=st.integers(0, 4))
def test_a_re_shaped_field_raises_naming_it(recorded, tmp_path_factory, name, how, axis):
    arrays = dict(recorded[0])
    arrays[name] = reshaped(arrays[name], how, axis)
    assume(arrays[name].shape != recorded[0][name].shape)
    path = tmp_path_factory.mktemp("shape") / "shape.npz"
    np.savez(path, **arrays)
    load_fails_naming(path, name, "expected shape")


@fast(25)
@given(name=st.sampled_from(FIELDS), dtype=st.sampled_from([np.int64, np.float64, np.float32, np.bool_, np.str_]))
def test_a_field_of_another_dtype_raises_naming_it_or_replays_to_finite_estimates(
    recorded, tmp_path_factory, name, dtype
):
    arrays = dict(recorded[0])
    arrays[name] = arrays[name].astype(dtype)
    path = tmp_path_factory.mktemp("dtype") / "dtype.npz"
    np.savez(path, **arrays)
    kind = dataset.SCHEMA[name][1]
    if not np.issubdtype(dtype, kind):
        load_fails_naming(path, name, "expected dtype")
        return
    replay = dataset.run_estimators(path)
    assert all(np.isfinite(r.estimates).all() for r in replay.values())


@fast(10)
@given(heard=st.lists(st.booleans(), min_size=2 * 3 * 2, max_size=2 * 3 * 2))
def test_any_subset_of_the_heard_ranges_replays_to_finite_estimates(recorded, heard):
    """Ranges dropped from the log (their mask cleared) give finite estimates, and a slave that
    then hears nothing in an episode is dead-reckoned: its EKF equals its DR."""
    arrays = dict(recorded[0])
    mask = arrays["mask"] & np.reshape(heard, (2, 3, 2))[..., None]
    data = dataset.Dataset(
        config=dataset.config_from_json(str(arrays["config"])), **{n: arrays[n] for n in FIELDS} | {"mask": mask}
    )
    replay = dataset.run_estimators(data)
    assert all(np.isfinite(r.estimates).all() for r in replay.values())
    deaf = ~mask.any(axis=(1, 3))  # (E, S)
    np.testing.assert_allclose(replay["ekf"].estimates[:, -1][deaf], replay["dr"].estimates[:, -1][deaf], atol=1e-9)
