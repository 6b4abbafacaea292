"""Property-based tests of the env's inputs (Hypothesis): configuration overrides and actions.

Any override set either builds a configuration that holds what was asked, or raises a
``ValueError`` naming a key; a built configuration runs. Any actions either step the env (as
their values clipped to [-1, 1] would) or raise a ``ValueError`` naming ``actions``, after which
the env goes on exactly as one that never saw them.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from properties import anything, arrays, fast, junk

from agents.vec_env import MasterVecEnv
from coop_auv_env import coop_auv_v0, make_config
from coop_auv_env.config import OVERRIDE_KEYS, PRESETS, SECTIONS, EnvConfig

#: keys an error may name although only another key was given: the checks between fields
#: (speed limits and cruise speed, the TDMA cycle and modem range, one path per slave)
COUPLED = {"master_min_speed", "slave_min_speed", "cruise_speed", "decision_interval", "max_range", "waypoints"}

CHOICES = ["fast", "casadi", "range", "squared", "lawnmower", "curved"]
values = st.one_of(
    st.floats(),  # NaN and inf included
    st.integers(-3, 300),
    st.integers(),
    st.booleans(),
    st.none(),
    st.sampled_from(CHOICES),
    st.text(max_size=4),
    st.lists(st.floats(-1e4, 1e4), max_size=5).map(tuple),
    st.just((((100.0, 100.0), (900.0, 900.0)),) * 3),  # waypoints for three slaves
    junk,
)
overrides = st.dictionaries(st.sampled_from([*sorted(OVERRIDE_KEYS), "depth"]), values, max_size=4)


def field_of(config: EnvConfig, key: str):
    section, name = OVERRIDE_KEYS[key]
    return getattr(config if section is None else getattr(config, section), name)


def within_bounds(config: EnvConfig) -> bool:
    """Every numeric field of every section within its declared ``[lo, hi]`` (or ``(lo, hi]``)."""
    for owner in (config, *(getattr(config, name) for name in SECTIONS)):
        for f in dataclasses.fields(owner):
            value, lo, hi = getattr(owner, f.name), f.metadata.get("lo"), f.metadata.get("hi")
            if not isinstance(value, int | float) or isinstance(value, bool) or lo is None:
                continue
            if math.isnan(value) or value < lo or (f.metadata["open_lo"] and value == lo) or value > hi:
                return False
    return True


@fast()
@given(preset=st.sampled_from(PRESETS), asked=overrides)
def test_any_overrides_build_what_was_asked_or_name_a_key(preset, asked):
    try:
        config = make_config(preset, **asked)
    except ValueError as error:
        key = str(error).split(":")[0]
        assert key in asked or key in COUPLED, str(error)
        return
    assert "depth" not in asked and within_bounds(config)
    for key, value in asked.items():
        assert field_of(config, key) == value, key


#: valid overrides that keep an episode cheap and leave the window problems' structure (window,
#: slots, constraints, estimated biases, loss) as the presets have it: each new structure compiles a kernel
moderate = st.fixed_dictionaries(
    {},
    optional={
        "n_slaves": st.integers(1, 3),
        "range_sigma": st.floats(0.0, 50.0),
        "range_resolution": st.floats(0.0, 1.0),
        "max_range": st.floats(50.0, 5000.0),
        "loss_near": st.floats(0.0, 1.0),
        "multipath_rate": st.floats(0.0, 1.0),
        "burst_rate": st.floats(0.0, 0.1),
        "current": st.tuples(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5)),
        "dvl_sigma_floor": st.floats(0.0, 0.5),
        "initial_sigma": st.floats(0.1, 200.0),
        "gate": st.one_of(st.none(), st.floats(0.5, 100.0)),
        "pattern": st.sampled_from(["lawnmower", "curved"]),
        "master_start": st.tuples(st.floats(0.0, 2000.0), st.floats(0.0, 2000.0)),
    },
)


@fast(10)
@given(preset=st.sampled_from(PRESETS), asked=moderate, seed=st.integers(0, 2**16))
def test_a_valid_configuration_runs_to_finite_observations_rewards_and_errors(preset, asked, seed):
    try:
        env = coop_auv_v0.parallel_env(preset=preset, max_cycles=3, **asked)
    except ValueError as error:  # e.g. a modem range beyond one TDMA slot's flight
        assert str(error).split(":")[0] in set(asked) | COUPLED, str(error)
        return
    observations, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    while env.agents:
        actions = {agent: rng.uniform(-1, 1, 2) for agent in env.agents}
        observations, rewards, _, _, infos = env.step(actions)
        for agent, observation in observations.items():
            assert env.observation_space(agent).contains(observation) and np.isfinite(observation).all(), agent
        assert np.isfinite(list(rewards.values())).all()
        assert all(np.isfinite(list(infos[a]["errors"].values())).all() for a in env.slaves)


#: one agent's action: mostly valid floats, else other dtypes, huge values, NaN/inf, other shapes, junk
action = st.one_of(
    arrays((2,), st.floats(-1.0, 1.0)),
    arrays((2,), st.floats(-1e300, 1e300)),
    st.sampled_from([np.float32, np.float16, np.int8, np.uint64, np.bool_]).flatmap(
        lambda dtype: st.just(np.array([1, 0], dtype=dtype))
    ),
    arrays((2,), anything),
    st.sampled_from([(), (1,), (3,), (2, 1), (1, 2)]).flatmap(lambda shape: arrays(shape)),
    st.lists(st.floats(-2, 2), min_size=2, max_size=2),
    junk,
)
AGENTS = ["master_0", "slave_0"]


@pytest.fixture(scope="module")
def envs():
    """Two small envs: one probed with the generated actions, one stepped only with valid ones."""
    return [coop_auv_v0.parallel_env(n_slaves=1, max_cycles=50) for _ in range(2)]


def same_step(a: tuple, b: tuple) -> None:
    """Two steps' observations, rewards and errors, bit for bit."""
    for agent in a[0]:
        np.testing.assert_array_equal(a[0][agent], b[0][agent])
    assert a[1] == b[1] and a[4]["slave_0"]["errors"] == b[4]["slave_0"]["errors"]


@fast(25)
@given(
    steps=st.lists(
        st.one_of(
            st.dictionaries(st.sampled_from([*AGENTS, "master_1", 0]), action, max_size=3),
            st.sampled_from([None, [0.1, 0.2], "master_0"]),  # not a dict
        ),
        min_size=1,
        max_size=2,
    )
)
def test_actions_step_as_their_clipped_values_or_raise_naming_them_and_the_env_goes_on(envs, steps):
    probed, reference = envs
    for env in envs:
        env.reset(seed=1)
    for actions in steps:
        try:
            step = probed.step(actions)
        except ValueError as error:
            assert str(error).startswith("actions"), str(error)
        else:
            clipped = {a: np.clip(np.asarray(v, dtype=float), -1.0, 1.0) for a, v in actions.items()}
            same_step(step, reference.step(clipped))
            assert all(np.isfinite(o).all() for o in step[0].values())
        valid = {"master_0": np.array([0.3, -0.2])}
        same_step(probed.step(valid), reference.step(valid))


@pytest.fixture(scope="module")
def vec_envs():
    config = make_config(n_slaves=1, max_cycles=50)
    return [MasterVecEnv(config, 2) for _ in range(2)]


@fast()
@given(
    actions=st.one_of(
        arrays((2, 2), st.floats(-1e300, 1e300)),
        arrays((2, 2), anything),
        st.sampled_from([(2,), (1, 2), (2, 3), (4, 2), (2, 2, 1)]).flatmap(lambda shape: arrays(shape)),
        st.just(np.ones((2, 2), np.int8)),
        junk,
    )
)
def test_vectorized_actions_step_as_their_clipped_values_or_raise_naming_them(vec_envs, actions):
    probed, reference = vec_envs
    for vec in vec_envs:
        vec.seed(3)
        vec.reset()
    try:
        step = probed.step(actions)
    except ValueError as error:
        assert str(error).startswith("actions"), str(error)
    else:
        expected = reference.step(np.clip(np.asarray(actions, dtype=float), -1.0, 1.0))
        for got, want in zip(step[:3], expected[:3]):
            np.testing.assert_array_equal(got, want)
        assert np.isfinite(step[0]).all() and np.isfinite(step[1]).all()
    valid = np.full((2, 2), 0.5)
    for got, want in zip(probed.step(valid)[:3], reference.step(valid)[:3]):
        np.testing.assert_array_equal(got, want)
