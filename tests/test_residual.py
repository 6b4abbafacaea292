"""Residual masters (``coop-auv train --residual NAME``, by default on circle): zero corrections fly
the scripted master, in training's batched envs and in evaluation (serial and batched), against
the scripted policy run on its own through the PettingZoo env; corrections add to its actions,
clipped; the defaults and ``--residual none``."""

import json

import numpy as np
import pytest
import torch
from stable_baselines3 import PPO

from agents.batched_eval import batched_episodes
from agents.config_args import UsageError
from agents.episodes import run_episode
from agents.policies import make_policy
from agents.residual import BasePilots, residual_action
from agents.sb3_policy import SB3Policy
from agents.train import train
from agents.vec_env import MasterVecEnv
from coop_auv_env import coop_auv_v0, make_config
from coop_auv_env.dataset import own_copies
from coop_auv_env.env import CoopAUVEnv

CYCLES = 12
TINY = ["--set", f"max_cycles={CYCLES}", "--no-progress", "--n-envs", "2", "--batch-size", "64"]
TINY += ["--eval-freq", "1000", "--eval-episodes", "1"]


def scripted_master_paths(config, name, seed):
    """``(T + 1, M, 2)`` true master positions of the episode of ``seed`` with every master flying
    its own copy of the scripted policy ``name``, on the PettingZoo env."""
    env = coop_auv_v0.parallel_env(config=config)
    observations, infos = env.reset(seed=seed)
    pilots = own_copies(make_policy(name), env.masters)
    for pilot in pilots.values():
        pilot.reset(config, seed)
    paths = [[infos[a]["true_position"] for a in env.masters]]
    while env.agents:
        actions = {a: pilot.act(observations[a]) for a, pilot in pilots.items()}
        observations, _, _, _, infos = env.step(actions)
        paths.append([infos[a]["true_position"] for a in env.masters])
    return np.array(paths)


@pytest.mark.parametrize(("name", "n_masters"), [("circle", 1), ("greedy", 2)])
def test_zero_corrections_in_training_fly_the_scripted_master(name, n_masters):
    config = make_config(n_masters=n_masters, max_cycles=CYCLES)
    vec = MasterVecEnv(config, n_envs=2, residual=name)
    vec.seed(40)
    vec.reset()
    core, paths = vec.batch.core, [vec.batch.core.sim.state.masters.position.copy()]
    for _ in range(CYCLES - 1):  # the last step resets the envs
        vec.step(np.zeros((vec.num_envs, 2), np.float32))
        paths.append(core.sim.state.masters.position.copy())
    paths = np.stack(paths, 1)  # (E, T, M, 2)
    for e in range(2):
        expected = scripted_master_paths(config, name, 40 + e * n_masters)[:CYCLES]
        np.testing.assert_array_equal(paths[e], expected)


def test_corrections_add_to_the_scripted_action_clipped():
    np.testing.assert_array_equal(
        residual_action(np.array([[0.8, -0.5]]), np.array([[0.5, 0.25]])), np.array([[1.0, -0.25]], np.float32)
    )
    config = make_config(max_cycles=CYCLES)
    env = CoopAUVEnv(config=config)
    observations, _ = env.reset(seed=3)
    obs = observations["master_0"]
    circle = make_policy("circle")
    circle.reset(config)
    pilots = BasePilots("circle", config, rows=1, per_env=1)
    np.testing.assert_array_equal(pilots.act(obs[None])[0], circle.act(obs))


BASE = "circle:radius=150"  #: a base with a parameter: it must reach evaluation through run.json


@pytest.fixture(scope="module")
def zero_correction_model(tmp_path_factory):
    """A ``--residual circle:radius=150`` run's model with its action head zeroed: its corrections are 0."""
    path = train(["--residual", BASE, "--timesteps", "128", "--out", str(tmp_path_factory.mktemp("res")), *TINY])
    policy = SB3Policy(path)
    with torch.no_grad():
        for parameter in policy.model.policy.action_net.parameters():
            parameter.zero_()
    return policy


def test_a_zero_correction_model_evaluates_as_the_scripted_master(zero_correction_model):
    config = make_config(max_cycles=CYCLES)
    assert zero_correction_model.residual == BASE
    env = CoopAUVEnv(config=config)
    for seed in (1000, 1001):
        learned, circle = run_episode(env, zero_correction_model, seed), run_episode(env, make_policy(BASE), seed)
        np.testing.assert_array_equal(learned.masters, circle.masters)
        np.testing.assert_array_equal(learned.errors["mhe"], circle.errors["mhe"])
    assert not np.allclose(learned.masters, run_episode(env, make_policy("circle"), 1001).masters)  # 150 m, not 300
    batched = batched_episodes(config, zero_correction_model, [1000, 1001])
    np.testing.assert_array_equal(batched[1].masters, circle.masters)


def test_a_residual_run_records_its_base_and_refuses_an_unknown_one(zero_correction_model):
    assert zero_correction_model.run["residual"] == BASE
    with pytest.raises(ValueError, match="residual: 'spiral': unknown policy name 'spiral'"):
        MasterVecEnv(make_config(max_cycles=CYCLES), residual="spiral")
    with pytest.raises(ValueError, match="residual: 'circle:radius=0': radius: must be a finite number > 0"):
        MasterVecEnv(make_config(max_cycles=CYCLES), residual="circle:radius=0")
    with pytest.raises(UsageError, match="--residual: 'spiral': unknown policy name"):
        train(["--residual", "spiral", *TINY])


def test_the_default_is_a_residual_on_circle_and_none_is_a_plain_policy(tmp_path):
    """The default run learns corrections to circle from a log-std of -1; ``--residual none`` is
    the plain policy at SB3's log-std (0); resuming a checkpoint with the other base is refused."""
    default = train(["--timesteps", "64", "--out", str(tmp_path / "default"), *TINY])
    plain = train(["--residual", "none", "--timesteps", "64", "--out", str(tmp_path / "plain"), *TINY])
    for path, base, log_std in ((default, "circle", -1.0), (plain, None, None)):
        run = json.loads((path.parent / "run.json").read_text())
        assert run["residual"] == base and run["hyperparameters"]["log_std_init"] == log_std
        assert SB3Policy(path).residual == base
    np.testing.assert_allclose(PPO.load(default).policy.log_std.detach().numpy(), -1.0, atol=0.05)
    np.testing.assert_allclose(PPO.load(plain).policy.log_std.detach().numpy(), 0.0, atol=0.05)
    with pytest.raises(UsageError, match="was trained with --residual none; give --residual none"):
        train(["--resume", str(plain), "--timesteps", "64", "--out", str(tmp_path / "more"), *TINY])


def test_a_base_that_cannot_fly_the_configuration_fails_on_reset(zero_correction_model):
    """Checked when the model is loaded, before any episode, naming the model."""
    policy = SB3Policy(zero_correction_model.path)
    policy.residual = "circle:speed=2.4"  # as trained for a faster master
    with pytest.raises(ValueError, match=r"policy .*: residual: 'circle:speed=2.4': speed: must be in \[0.5, 2\]"):
        policy.reset(make_config(master_max_speed=2.0, max_cycles=CYCLES))
