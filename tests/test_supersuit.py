"""SuperSuit's parameter-sharing path (``pettingzoo_env_to_vec_env_v1`` + ``concat_vec_envs_v1``)
with SB3: refused as is (masters and slaves observe different sizes), trains once padded with an
agent-type indicator (one policy for every agent; :class:`agents.vec_env.MasterVecEnv` is the
master-only way)."""

import pytest

ss = pytest.importorskip("supersuit", reason="SuperSuit is in the dev extra: pip install -e '.[dev]'")

import torch  # noqa: E402
from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.vec_env import VecMonitor  # noqa: E402

from coop_auv_env import coop_auv_v0  # noqa: E402


def small_env():
    return coop_auv_v0.parallel_env(max_cycles=8, n_slaves=2)


def test_heterogeneous_agents_are_refused_as_they_are():
    with pytest.raises(AssertionError, match="observation spaces not consistent"):
        ss.pettingzoo_env_to_vec_env_v1(small_env())


def test_padded_with_an_agent_type_indicator_it_trains_with_sb3():
    env = ss.agent_indicator_v0(ss.pad_observations_v0(small_env()), type_only=True)  # + one-hot master/slave
    vec = ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(env), 2, num_cpus=0, base_class="stable_baselines3")
    master, slave = (small_env().observation_space(a).shape[0] for a in ("master_0", "slave_0"))
    assert vec.num_envs == 2 * 3 and vec.observation_space.shape == (max(master, slave) + 2,)
    torch.manual_seed(0)  # not PPO(seed=): SB3 seeds through VecEnv.seed, which SuperSuit's ConcatVecEnv lacks
    model = PPO("MlpPolicy", VecMonitor(vec), n_steps=16, batch_size=32, n_epochs=1)
    model.learn(64)
    assert model.num_timesteps >= 64
