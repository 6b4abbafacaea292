"""The natively vectorized master env: the same episodes as single envs, and SB3's VecEnv contract."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecMonitor

from agents.master_env import normalize_observation
from agents.vec_env import MasterVecEnv
from coop_auv_env import make_config
from coop_auv_env.env import CoopAUVEnv
from coop_auv_env.pipeline import ESTIMATORS


@pytest.mark.parametrize(("preset", "n_masters"), [("realistic", 1), ("paper", 1), ("realistic", 2)])
def test_vectorized_envs_run_exactly_the_single_envs_episodes(preset, n_masters):
    """Env ``e`` of a batch seeded ``s`` is the single env seeded ``s + e M``, bit for bit, across
    the auto-reset into the next episode; slot ``e M + j`` is its master ``j``."""
    config, n, seed, m = make_config(preset, max_cycles=12, n_masters=n_masters), 3, 40, n_masters
    vec = MasterVecEnv(config, n)
    vec.seed(seed)
    vec_obs = vec.reset()
    singles = [CoopAUVEnv(config=config) for _ in range(n)]
    masters = singles[0].masters

    def slots(e: int, observations: dict) -> np.ndarray:
        np.testing.assert_array_equal(
            vec_obs[e * m : (e + 1) * m], [normalize_observation(observations[a], config) for a in masters]
        )

    for e, env in enumerate(singles):
        slots(e, env.reset(seed=seed + e * m)[0])
    rng = np.random.default_rng(0)
    for k in range(20):
        actions = rng.uniform(-1.2, 1.2, (n * m, 2))
        vec_obs, vec_rewards, dones, infos = vec.step(actions)
        for e, env in enumerate(singles):
            o, r, _, trunc, info = env.step(dict(zip(masters, actions[e * m : (e + 1) * m])))
            for j, agent in enumerate(masters):
                slot = e * m + j
                assert vec_rewards[slot] == np.float32(r[agent])
                assert dones[slot] == trunc[agent]
                assert infos[slot]["mean_errors"] == info[agent]["mean_errors"]
                assert infos[slot]["mean_nees"] == info[agent]["mean_nees"]
                assert infos[slot]["contact_fraction"] == info[agent]["contact_fraction"]
                if trunc[agent]:
                    terminal = normalize_observation(o[agent], config)
                    np.testing.assert_array_equal(infos[slot]["terminal_observation"], terminal)
            if trunc[masters[0]]:
                o = env.reset()[0]  # the next episode from the env's own generator
            slots(e, o)
            truth, single_truth = vec.core.sim.state.vehicles.position[e], env.core.sim.state.vehicles.position[0]
            np.testing.assert_array_equal(truth, single_truth)
            for name in ESTIMATORS:
                np.testing.assert_array_equal(vec.core.estimate("mean", name)[e], env.core.estimate("mean", name)[0])
        assert dones.all() == (k == config.max_cycles - 1)
    assert not np.array_equal(vec_obs[0], vec_obs[m])


def test_bad_actions_raise_before_anything_moves():
    vec = MasterVecEnv(make_config(max_cycles=5), 2)
    vec.seed(0)
    vec.reset()
    before = vec.core.sim.state
    for actions, message in ((np.zeros((1, 2, 2)), "expected shape"), (np.full((2, 2), np.nan), "finite")):
        with pytest.raises(ValueError, match=message):
            vec.step(actions)
    assert vec.core.sim.state is before
    with pytest.raises(RuntimeError, match="before reset"):
        MasterVecEnv(make_config(), 1).step(np.zeros((1, 2)))


def test_sb3_vecenv_contract_monitor_seeded_ppo_and_attributes():
    config = make_config(max_cycles=8)
    vec = VecMonitor(MasterVecEnv(config, 4))
    model = PPO("MlpPolicy", vec, n_steps=16, batch_size=32, n_epochs=1, seed=0)
    model.learn(64)
    assert vec.get_attr("config") == [config] * 4
    vec.set_attr("render_mode", None)
    states = vec.env_method("state", indices=[1, 2])
    assert len(states) == 2 and states[0].shape == CoopAUVEnv(config=config).state_space.shape
    assert not np.array_equal(states[0], states[1])
    assert vec.env_is_wrapped(VecMonitor) == [False] * 4
    with pytest.raises(ValueError, match="n_envs"):
        MasterVecEnv(config, 0)


def test_gymnasium_vector_env_matches_gymnasiums_own_sync_vector_env():
    """``make_vec(vector_entry_point)`` and Gymnasium's SyncVectorEnv over MasterEnvs give the same
    observations, rewards and episode ends, through the next-step autoreset."""
    import agents

    kwargs = {"max_cycles": 6, "n_slaves": 2}
    native = gymnasium.make_vec(agents.ENV_ID, num_envs=3, vectorization_mode="vector_entry_point", **kwargs)
    reference = gymnasium.make_vec(agents.ENV_ID, num_envs=3, vectorization_mode="sync", **kwargs)
    assert native.metadata["autoreset_mode"] == reference.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert native.observation_space == reference.observation_space
    obs, _ = native.reset(seed=5)
    ref_obs, _ = reference.reset(seed=5)
    np.testing.assert_array_equal(obs, ref_obs)
    rng = np.random.default_rng(1)
    for k in range(2 * kwargs["max_cycles"] + 2):
        actions = rng.uniform(-1, 1, (3, 2)).astype(np.float32)
        obs, rewards, terminated, truncated, infos = native.step(actions)
        ref_obs, ref_rewards, ref_terminated, ref_truncated, ref_infos = reference.step(actions)
        np.testing.assert_array_equal(obs, ref_obs)
        np.testing.assert_array_equal(rewards, ref_rewards)
        np.testing.assert_array_equal(terminated, ref_terminated)
        np.testing.assert_array_equal(truncated, ref_truncated)
        if k % (kwargs["max_cycles"] + 1) != kwargs["max_cycles"]:  # not an autoreset step
            np.testing.assert_array_equal(infos["mean_errors_mhe"], ref_infos["mean_errors"]["mhe"])
            np.testing.assert_array_equal(infos["mean_nees_ekf"], ref_infos["mean_nees"]["ekf"])
            np.testing.assert_array_equal(infos["contact_fraction"], ref_infos["contact_fraction"])
    with pytest.raises(ValueError, match="seed"):
        native.reset(seed=[1, 2])


def test_shaped_rewards_add_the_discounted_change_of_the_slaves_mhe_information():
    """Potential-based shaping (Ng et al. 1999): reward + W (gamma phi(s') - phi(s)), phi the
    slaves' mean -1/2 log det of their MHE position covariance, from the single env's own infos;
    across the auto-reset, the new episode starts from its own potential."""
    config, n, seed, w, gamma = make_config(max_cycles=4), 2, 11, 0.3, 0.9
    plain, shaped = MasterVecEnv(config, n), MasterVecEnv(config, n, shaping=w, gamma=gamma)
    singles = [CoopAUVEnv(config=config) for _ in range(n)]
    for vec in (plain, shaped):
        vec.seed(seed)
        vec.reset()

    def potential(infos: dict, env: CoopAUVEnv) -> float:
        dets = [np.linalg.det(infos[a]["covariances"]["mhe"][:2, :2]) for a in env.slaves]
        return -0.5 * float(np.mean(np.log(dets)))

    phi = [potential(env.reset(seed=seed + e)[1], env) for e, env in enumerate(singles)]
    rng = np.random.default_rng(3)
    for _ in range(7):
        actions = rng.uniform(-1, 1, (n, 2))
        base, got = plain.step(actions)[1], shaped.step(actions)[1]
        for e, env in enumerate(singles):
            infos = env.step({"master_0": actions[e]})[4]
            after = potential(infos, env)
            np.testing.assert_allclose(got[e] - base[e], w * (gamma * after - phi[e]), rtol=1e-5, atol=1e-6)
            phi[e] = potential(env.reset()[1], env) if not env.agents else after  # its generator's next
    with pytest.raises(ValueError, match=r"shaping: must be a finite number >= 0, got -1"):
        MasterVecEnv(config, 1, shaping=-1.0)
