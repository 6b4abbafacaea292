"""``info_format="flat"``: fixed keys and shapes from ``reset`` on, the rich infos' values, and the
rich infos still on ``env.rich_infos``."""

import numpy as np
import pytest

from coop_auv_env import coop_auv_v0
from coop_auv_env.pipeline import ESTIMATORS
from coop_auv_env.rewards import REWARD_TERMS
from estimators import SolveStatus


def shapes(infos: dict) -> dict:
    return {agent: {k: (v.shape, v.dtype) for k, v in info.items()} for agent, info in infos.items()}


@pytest.fixture(scope="module")
def episode():
    """The flat infos of a reset and three steps, with the rich infos of each (fixed seed)."""
    env = coop_auv_v0.parallel_env(max_cycles=3, n_slaves=2, info_format="flat")
    rng = np.random.default_rng(0)
    _, infos = env.reset(seed=0)
    out = [(infos, env.rich_infos)]
    while env.agents:
        actions = {a: rng.uniform(-1, 1, 2) for a in env.agents}
        infos = env.step(actions)[-1]
        out.append((infos, env.rich_infos))
    return env, out


def test_keys_and_shapes_are_fixed_from_reset_on(episode):
    _, out = episode
    assert all(shapes(flat) == shapes(out[0][0]) for flat, _ in out)
    assert all(v.dtype == np.float32 for flat, _ in out for info in flat.values() for v in info.values())


def test_reset_leaves_what_it_does_not_know_nan(episode):
    reset = episode[1][0][0]
    assert np.isnan(reset["master_0"]["reward_terms"]).all() and np.isnan(reset["slave_0"]["errors"]).all()
    assert np.isnan(reset["slave_0"]["mission_progress"])
    assert np.isfinite(reset["slave_0"]["estimates"]).all()


def test_flat_values_are_the_rich_ones(episode):
    flat, rich = episode[1][-1]
    master, slave = rich["master_0"], rich["slave_1"]
    np.testing.assert_allclose(flat["master_0"]["reward_terms"], [master["reward_terms"][k] for k in REWARD_TERMS])
    np.testing.assert_allclose(flat["slave_1"]["covariances"][2], slave["covariances"]["mhe"], rtol=1e-6)
    np.testing.assert_allclose(flat["slave_1"]["errors"], [slave["errors"][k] for k in ESTIMATORS], rtol=1e-6)
    assert flat["slave_1"]["solver_status"] == SolveStatus[slave["solver_status"]].value
    assert flat["slave_1"]["mission_progress"] == np.float32(slave["mission_progress"]) > 0
    heard = slave["nis"]["mhe"]
    assert np.isnan(flat["slave_1"]["nis"][1, 0]) != ("master_0" in heard)


def test_every_reward_term_has_a_slot(episode):
    assert tuple(episode[1][-1][1]["master_0"]["reward_terms"]) == REWARD_TERMS


def test_rich_is_the_default_and_a_bad_format_is_refused():
    env = coop_auv_v0.parallel_env(max_cycles=2)
    assert env.reset(seed=0)[1] is env.rich_infos
    with pytest.raises(ValueError, match="info_format"):
        coop_auv_v0.parallel_env(info_format="nested")
