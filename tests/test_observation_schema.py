"""The one observation schema (:mod:`coop_auv_env.observations` ``SLAVE``, ``MASTER``, ``STATE``).

The layouts must give the observations bit for bit: the spaces and scales written out as the code
had them before the schema (commit 5d8e740; with the master's navigation sigma and clock added
since), and the observation vectors rebuilt field by field from the env's infos and simulator
state, independently of the schema.
"""

from __future__ import annotations

import inspect

import numpy as np
import pytest

from agents.master_env import MasterEnv, normalize_observation, normalized_space
from agents.policies import read_observation
from coop_auv_env import coop_auv_v0
from coop_auv_env.config import make_config
from coop_auv_env.env import CoopAUVEnv
from coop_auv_env.observations import MASTER, SLAVE, STATE, bounds

CONFIGS = {
    "realistic": make_config("realistic"),
    "paper": make_config("paper"),
    "odd": make_config(
        "realistic",
        n_masters=2,
        n_slaves=3,
        area=(-130.0, 1170.3, 40.0, 2330.7),
        master_depth=3.0,
        slave_depth=7.5,
        max_cycles=37,
    ),
}


# ------------------------------------------------------------- the code before the schema, literally
def previous_box(config, kinds):
    b = bounds(config)
    return np.array([b[k][0] for k in kinds], np.float32), np.array([b[k][1] for k in kinds], np.float32)


def previous_spaces(config):
    m, s = config.n_masters, config.n_slaves
    slave = ["x", "y", "sigma", "sigma", "unit", "speed", "unit", "unit", "depth"]
    slave += ["range", "x", "y", "time", "flag"] * m + ["time"]
    master = ["x", "y", "unit", "unit", "speed", "depth", "sigma", "time"]
    master += ["relative", "relative", "sigma", "sigma", "unit", "time", "speed", "speed"] * s
    state = ["x", "y", "unit", "unit", "speed", "depth"] * (m + s) + ["x", "y"] * (3 * s) + ["time"]
    return {"slave": slave, "master": master, "state": state}


def previous_master_scale(config):
    x0, x1, y0, y1 = config.mission.area
    span = max(x1 - x0, y1 - y0)
    duration = config.max_cycles * config.decision_interval
    # the largest navigation sigma: the INS's drift per metre per axis over the longest path
    largest = config.sensors.master_nav_drift / np.sqrt(2.0) * config.master.max_speed * duration
    own_c = [(x0 + x1) / 2, (y0 + y1) / 2, 0.0, 0.0, 0.0, config.mission.master_depth, 0.0, duration / 2]
    own_w = [span / 2, span / 2, 1.0, 1.0, config.master.max_speed, max(config.mission.master_depth, 10.0)]
    own_w += [max(largest, 1.0), duration / 2]
    slave_c = [0.0] * 8
    slave_w = [span / 2, span / 2, span / 10, span / 10, 1.0, 10 * config.decision_interval]
    slave_w += [config.slave.max_speed] * 2
    return np.array(own_c + slave_c * config.n_slaves, np.float32), np.array(
        own_w + slave_w * config.n_slaves, np.float32
    )


def previous_slave_scale(config):
    x0, x1, y0, y1 = config.mission.area
    cx, cy, half = (x0 + x1) / 2, (y0 + y1) / 2, max(x1 - x0, y1 - y0) / 2
    depth, age = config.mission.slave_depth, 10 * config.decision_interval
    own_c = [cx, cy, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, depth]
    own_w = [half, half, half / 5, half / 5, 1.0, config.slave.max_speed, 1.0, 1.0, max(depth, 10.0)]
    master_c, master_w = [0.0, cx, cy, 0.0, 0.0], [half, half, half, age, 1.0]
    centre = np.array(own_c + master_c * config.n_masters + [0.0], np.float32)
    width = np.array(own_w + master_w * config.n_masters + [age], np.float32)
    return centre, width


def assert_bitwise(actual, expected):
    actual, expected = np.asarray(actual), np.asarray(expected)
    assert actual.dtype == expected.dtype and actual.shape == expected.shape
    assert actual.tobytes() == expected.tobytes(), np.flatnonzero(actual != expected)


@pytest.mark.parametrize("name", CONFIGS)
def test_spaces_are_the_previous_ones(name):
    config = CONFIGS[name]
    previous = previous_spaces(config)
    for layout, role in ((SLAVE, "slave"), (MASTER, "master"), (STATE, "state")):
        low, high = previous_box(config, previous[role])
        space = layout.space(config)
        assert_bitwise(space.low, low)
        assert_bitwise(space.high, high)
    assert MASTER.size(n_slaves=config.n_slaves) == 8 + 8 * config.n_slaves
    assert SLAVE.size(n_masters=config.n_masters) == 9 + 5 * config.n_masters + 1
    assert (
        STATE.size(n_masters=config.n_masters, n_slaves=config.n_slaves)
        == 6 * (config.n_masters + config.n_slaves) + 6 * config.n_slaves + 1
    )


@pytest.mark.parametrize("name", CONFIGS)
def test_scales_are_the_previous_ones(name):
    config = CONFIGS[name]
    for layout, previous in ((MASTER, previous_master_scale), (SLAVE, previous_slave_scale)):
        for got, expected in zip(layout.scale(config), previous(config)):
            assert_bitwise(got, expected)
    assert normalized_space(config).shape == (8 + 8 * config.n_slaves,)
    assert SLAVE.normalized_space(config).shape == (9 + 5 * config.n_masters + 1,)


def test_state_is_not_scaled():
    with pytest.raises(ValueError):
        STATE.scale(CONFIGS["realistic"])


# ------------------------------------------------------------- observations rebuilt from the env
def spread(cov):
    """Standard deviations and correlation of a 2x2 covariance, written out."""
    sx, sy = np.sqrt(cov[0, 0]), np.sqrt(cov[1, 1])
    return [sx, sy, min(max(cov[0, 1] / (sx * sy), -1.0), 1.0)]


def expected_slave(info, sensors, heard, time):
    """``heard``: per master ``(range, anchor, reception_time, now)``."""
    since = [min(time - t, time) for _, _, t, _ in heard]
    speed, heading, depth = sensors
    vector = [*info["estimates"]["mhe"], *spread(info["covariances"]["mhe"]), speed]
    vector += [np.cos(heading), np.sin(heading), depth]
    for (r, anchor, _, now), s in zip(heard, since):
        vector += [r, *anchor, s, float(now)]
    return vector + [min(since)]


def expected_master(nav, heading, speed, depth, odometer, drift, reports, time):
    """``reports``: per slave ``(mean, cov, velocity, time)``; the INS's sigma per axis: ``drift``
    per metre of ``odometer`` (a 2-D error of RMS ``drift`` per metre)."""
    vector = [*nav, np.cos(heading), np.sin(heading), speed, depth, drift / np.sqrt(2.0) * odometer, time]
    for mean, cov, velocity, t in reports:
        vector += [*(mean - nav), *spread(cov), time - t, *velocity]
    return vector


def clip(vector, space):
    return np.clip(np.array(vector).astype(np.float32), space.low, space.high)


def recorded_steps(env, seed, steps):
    """Yield ``(observations, infos, sim state, master measured depths)`` of a seeded episode."""
    depths, sim_step = [], env.core.sim.step

    def recording(*args, **kwargs):
        result = sim_step(*args, **kwargs)
        depths.append(result.master_measured_depth[0].copy())
        return result

    env.core.sim.step = recording
    rng = np.random.default_rng(seed)
    observations, infos = env.reset(seed=seed)
    state = env.core.sim.state
    yield observations, infos, state, state.masters.depth[0]
    for _ in range(steps):
        actions = {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents}
        observations, _, _, _, infos = env.step(actions)
        yield observations, infos, env.core.sim.state, depths[-1]


@pytest.mark.parametrize(
    "kw", [{}, {"n_masters": 2, "n_slaves": 3, "preset": "paper"}], ids=["realistic", "two_masters"]
)
def test_observations_rebuilt_from_infos_field_by_field(kw):
    env = coop_auv_v0.parallel_env(max_cycles=12, **kw)
    m, s = env.config.n_masters, env.config.n_slaves
    heard = reports = sensors = previous = previous_time = None
    for k, (obs, infos, state, master_depth) in enumerate(recorded_steps(env, 5, 12)):
        time = state.time
        if k == 0:  # before the dive: the plan, nothing heard, every master told the priors
            sensors = [
                (state.slaves.speed[0, i], state.slaves.heading[0, i], state.slaves.depth[0, i]) for i in range(s)
            ]
            heard = [[(0.0, np.zeros(2), -np.inf, False)] * m for _ in range(s)]
            velocity = [sp * np.array([np.cos(h), np.sin(h)]) for sp, h, _ in sensors]
            reports = [
                [
                    (
                        infos[f"slave_{i}"]["estimates"]["mhe"],
                        infos[f"slave_{i}"]["covariances"]["mhe"],
                        velocity[i],
                        0.0,
                    )
                    for i in range(s)
                ]
                for _ in range(m)
            ]
        else:
            velocity = [sp * np.array([np.cos(h), np.sin(h)]) for sp, h, _ in sensors]  # measured last step
            for i in range(s):
                pings = infos[f"slave_{i}"]["measurements"]["ranges"]
                for j, ping in enumerate(pings):
                    if ping is None:
                        heard[i][j] = heard[i][j][:3] + (False,)
                        continue
                    heard[i][j] = (ping["range"], ping["master_position"], ping["reception_time"], True)
                    before = previous[f"slave_{i}"]
                    reports[j][i] = (
                        before["estimates"]["mhe"],
                        before["covariances"]["mhe"],
                        velocity[i],
                        previous_time,
                    )
            sensors = [
                tuple(infos[f"slave_{i}"]["measurements"][q] for q in ("speed", "heading", "depth")) for i in range(s)
            ]
        for i in range(s):
            agent = f"slave_{i}"
            expected = clip(expected_slave(infos[agent], sensors[i], heard[i], time), env.observation_space(agent))
            assert_bitwise(obs[agent], expected)
        for j in range(m):
            agent, masters = f"master_{j}", state.masters
            vector = expected_master(
                infos[agent]["navigation"],
                masters.heading[0, j],
                masters.speed[0, j],
                master_depth[j],
                state.odometer[0, j],
                env.config.sensors.master_nav_drift,
                reports[j],
                time,
            )
            assert_bitwise(obs[agent], clip(vector, env.observation_space(agent)))
        assert any(h[3] for row in heard for h in row) or k == 0  # some pings are heard and checked
        previous, previous_time = infos, time


# ------------------------------------------------------------- parsing and the manual
def test_read_observation_round_trips_a_schema_built_vector():
    rng = np.random.default_rng(0)
    n = 3
    fields = {
        "navigation": np.array([120.0, -40.0]),
        "heading": np.array([np.cos(0.7), np.sin(0.7)]),
        "speed": np.array([1.5]),
        "depth": np.array([20.0]),
        "navigation_sigma": np.array([1.7]),
        "clock": np.array([600.0]),
        "relative": rng.normal(0, 100, (n, 2)),
        "uncertainty": np.column_stack([rng.uniform(1, 9, (n, 2)), rng.uniform(-0.9, 0.9, n)]),
        "age": rng.uniform(0, 30, (n, 1)),
        "velocity": rng.normal(0, 1, (n, 2)),
    }
    vector = MASTER.pack(fields)
    assert vector.shape == (8 + 8 * n,)
    for name, values in MASTER.unpack(vector, n_slaves=n).items():
        np.testing.assert_array_equal(values, fields[name])
    view = read_observation(vector, n)
    np.testing.assert_array_equal(view.position, fields["navigation"])
    assert view.heading == pytest.approx(0.7) and view.speed == 1.5
    np.testing.assert_allclose(view.reported, fields["navigation"] + fields["relative"])
    (sx, sy, rho) = fields["uncertainty"].T
    np.testing.assert_allclose(view.covariance[:, 0, 1], rho * sx * sy)
    np.testing.assert_allclose(view.covariance[:, 1, 1], sy**2)
    np.testing.assert_array_equal(view.age, fields["age"][:, 0])
    np.testing.assert_array_equal(view.velocity, fields["velocity"])


def test_unpack_and_pack_refuse_a_wrong_layout():
    with pytest.raises(ValueError, match="expected 32 entries"):
        MASTER.unpack(np.zeros(22), n_slaves=3)
    fields = SLAVE.unpack(np.arange(15.0), n_masters=1)
    np.testing.assert_array_equal(SLAVE.pack(fields), np.arange(15.0))
    with pytest.raises(ValueError, match="speed: expected 1"):
        SLAVE.pack(fields | {"speed": np.zeros(2)})


def test_master_env_observation_is_the_normalized_master_observation():
    env = MasterEnv(max_cycles=5)
    obs, _ = env.reset(seed=2)
    observations, _ = coop_auv_v0.parallel_env(max_cycles=5).reset(seed=2)  # the same episode
    centre, width = previous_master_scale(env.config)
    expected = np.clip((observations["master_0"] - centre) / width, -5.0, 5.0).astype(np.float32)
    assert_bitwise(obs, expected)
    assert_bitwise(normalize_observation(observations["master_0"], env.config), expected)


def test_manual_tables_are_the_layouts():
    doc = inspect.cleandoc(CoopAUVEnv.__doc__)
    for layout in (SLAVE, MASTER, STATE):
        assert layout.table() in doc
    assert "| 9+5j | master j: last range | m |" in SLAVE.table()
    assert "| 8+8i .. 9+8i |" in MASTER.table() and "| 6(M+S)+6S | time | s |" in STATE.table()
