"""Ray RLlib (the ``rllib`` extra): the multi-agent env and its batched version, training the
master policy alone (two env runners, seeded sampling) or with the slave policy, a run joining an
existing cluster, evaluating trained checkpoints (masters, and slaves with ``--slaves``), and
evaluation episodes on Ray workers equal to the serial run. One local Ray instance (2 CPUs, no
dashboard) serves the module; the cluster test starts its own head node in a subprocess."""

import json
import os
import shutil
import socket
import subprocess
import sys
import time
from dataclasses import asdict
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

ray = pytest.importorskip("ray", reason="the rllib extra is not installed: pip install -e '.[rllib]'")
pytest.importorskip("ray.rllib", reason="the rllib extra is not installed: pip install -e '.[rllib]'")

from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv  # noqa: E402

from agents.evaluate import main as evaluate_main  # noqa: E402
from agents.policy_spec import parse_slaves, parse_spec  # noqa: E402
from agents.rllib.env import CoopAUVMultiAgentEnv, role  # noqa: E402
from agents.rllib.sb3_like import SB3InitPPOModule  # noqa: E402
from agents.rllib.train import MODEL, build_config, build_parser, check_arguments, train  # noqa: E402
from agents.rllib.vector_env import BatchedMultiAgentEnv, MasterEnvRunner, SharedMasterVectorEnv  # noqa: E402
from agents.train import build_parser as sb3_parser  # noqa: E402
from agents.vec_env import MasterVecEnv, MasterVectorEnv  # noqa: E402
from coop_auv_env import make_config  # noqa: E402
from coop_auv_env.env import CoopAUVEnv  # noqa: E402
from coop_auv_env.observations import MASTER, SLAVE  # noqa: E402

ENV = ["--set", "max_cycles=10", "--set", "n_masters=2"]  # two masters on the TDMA schedule
TINY = ["--train-batch-size", "40", "--minibatch-size", "20", "--num-epochs", "1", "--num-env-runners", "0", *ENV]
ALL = ["--learn", "all", *TINY]  # master and slave modules, multi-agent
SOLO = [*TINY, "--num-envs-per-env-runner", "4"]  # the master alone: 4 master slots, 2 envs of 2 masters
RAY = Path(sys.executable).with_name("ray")  # the ray command of this environment


@pytest.fixture(scope="module")
def local_ray():
    ray.init(address="local", num_cpus=2, include_dashboard=False)
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def checkpoint(local_ray, tmp_path_factory):
    return train(["--iterations", "1", "--out", str(tmp_path_factory.mktemp("rllib")), *ALL])


@pytest.fixture(scope="module")
def master_checkpoint(local_ray, tmp_path_factory):
    """``--learn master`` on two env runners."""
    out = tmp_path_factory.mktemp("rllib_master")
    return train(["--iterations", "1", "--out", str(out), *SOLO, "--num-env-runners", "2"])


def test_env_skips_the_constructor_reset_renders_and_scales_per_role():
    config = {"max_cycles": 3, "n_masters": 2, "render_mode": "rgb_array"}
    plain = ParallelPettingZooEnv(CoopAUVEnv(**config))  # the two behaviours the subclass changes
    assert plain.par_env.agents  # reset in its constructor
    with pytest.raises(TypeError):
        plain.render()  # passes render_mode to a render() that takes no argument
    env = CoopAUVMultiAgentEnv(config)
    assert env.par_env.agents == [] and env.agents == ["master_0", "master_1", "slave_0", "slave_1", "slave_2"]
    assert [role(a) for a in env.agents] == ["master", "master", "slave", "slave", "slave"]
    assert env.observation_spaces["master_0"].shape == (MASTER.size(n_slaves=3),)
    assert env.observation_spaces["slave_0"].shape == (SLAVE.size(n_masters=2),)
    first, _ = env.reset(seed=4)
    again, _ = env.reset(seed=4)
    for agent in env.agents:
        np.testing.assert_array_equal(first[agent], again[agent])
    for _ in range(3):
        observations, rewards, _, truncated, _ = env.step({a: np.full(2, 0.5, np.float32) for a in env.agents})
        for agent, obs in observations.items():
            assert env.observation_spaces[agent].contains(obs) and np.abs(obs).mean() < 1.5
    assert truncated["__all__"] and env.agents == []
    assert env.render().shape == (640, 640, 3)


def test_one_iteration_trains_both_the_master_and_the_slave_policy(local_ray):
    args = build_parser().parse_args(ALL)
    check_arguments(args)
    algo = build_config(args, {"max_cycles": 10, "n_masters": 2}).build_algo()
    weights = {r: {k: v.clone() for k, v in algo.get_module(r).state_dict().items()} for r in ("master", "slave")}
    algo.train()
    for module, before in weights.items():
        after = algo.get_module(module).state_dict()
        assert any(not np.array_equal(before[k].numpy(), after[k].numpy()) for k in before), module
    algo.stop()


def test_checkpoint_evaluates_and_ray_gives_the_serial_results(checkpoint, tmp_path):
    run = json.loads((checkpoint.parent / "run.json").read_text())
    assert run["engine"] == "rllib" and run["learn"] == "all" and run["modules"] == ["master", "slave"]
    assert run["overrides"] == {"max_cycles": 10, "n_masters": 2} and run["env_steps"] >= 40
    argv = ["--policies", f"stationary,greedy,{checkpoint}", "--episodes", "3", *ENV]
    serial = evaluate_main([*argv, "--out", str(tmp_path / "serial")])
    on_ray = evaluate_main([*argv, "--engine", "ray", "--workers", "2", "--out", str(tmp_path / "ray")])
    assert on_ray == serial
    for name in ("results.json", "episodes.csv"):
        assert (tmp_path / "ray" / name).read_text() == (tmp_path / "serial" / name).read_text()
    assert all(np.isfinite(v) for v in serial[str(checkpoint)].values())


def test_clear_errors_for_a_missing_checkpoint_mismatched_spaces_and_a_bad_policy_on_ray(checkpoint, tmp_path):
    with pytest.raises(ValueError, match="no RLlib checkpoint folder at .*missing"):
        parse_spec(str(tmp_path / "missing"))
    with pytest.raises(ValueError, match="not an RLlib checkpoint with a 'default_policy' or 'master' module"):
        parse_spec(str(tmp_path)).load()
    policy = parse_spec(f"rllib:{checkpoint}").load()
    trained, given = MASTER.size(n_slaves=3), MASTER.size(n_slaves=2)
    mismatch = rf"shape \({trained},\), this env's master observation has shape \({given},\)"
    with pytest.raises(ValueError, match=mismatch):
        policy.reset(make_config(n_slaves=2))
    with pytest.raises(ValueError, match="teleport"):
        evaluate_main(["--policies", "teleport", "--episodes", "1", "--engine", "ray", "--workers", "1"])


def test_batched_env_runs_the_multi_agent_env_episodes_bit_for_bit_across_the_autoreset():
    config, n = {"max_cycles": 6, "n_masters": 2}, 3
    batched, singles = BatchedMultiAgentEnv(config, n), [CoopAUVMultiAgentEnv(config) for _ in range(n)]
    observations, _ = batched.reset(seed=5)
    for i, env in enumerate(singles):  # env i of the batch seeded 5 is the env seeded 5 + i
        single, _ = env.reset(seed=5 + i)
        assert single.keys() == observations[i].keys()
        for agent, obs in single.items():
            np.testing.assert_array_equal(observations[i][agent], obs)
    rng, restarts = np.random.default_rng(0), 0
    for _ in range(14):  # two episodes, their autoresets and most of a third
        actions = [{a: rng.uniform(-1, 1, 2).astype(np.float32) for a in singles[0].possible_agents} for _ in range(n)]
        observations, rewards, terminateds, truncateds, infos = batched.step(actions)
        for i, env in enumerate(singles):
            if not env.agents:  # the step after the end: the next episode of the env's generator
                single, _ = env.reset()
                restarts += 1
                assert all(r == 0.0 for r in rewards[i].values()) and not truncateds[i]["__all__"]
            else:
                single, single_rewards, single_terminateds, single_truncateds, _ = env.step(actions[i])
                assert rewards[i] == single_rewards
                assert terminateds[i] == single_terminateds and truncateds[i] == single_truncateds
                assert set(infos[i]["master_0"]) >= {"rms_error_mhe", "contact_fraction"}
            for agent, obs in single.items():
                np.testing.assert_array_equal(observations[i][agent], obs)
    assert restarts == 2 * n


def test_shared_master_vector_env_is_sb3s_master_vec_env_and_with_one_master_master_vector_env():
    config, rng = make_config(max_cycles=4, n_masters=2), np.random.default_rng(0)
    shared, sb3 = SharedMasterVectorEnv(6, config=config), MasterVecEnv(config, 3)  # 6 slots: 3 envs, 2 masters
    sb3.seed(7)
    np.testing.assert_array_equal(shared.reset(seed=7)[0], sb3.reset())
    for _ in range(4):  # to the end of the episode
        actions = rng.uniform(-1, 1, (6, 2)).astype(np.float32)
        observations, rewards, _, truncated, info = shared.step(actions)
        sb3_observations, sb3_rewards, sb3_done, sb3_infos = sb3.step(actions)
        np.testing.assert_allclose(rewards, sb3_rewards, rtol=1e-6)  # SB3's are float32
        np.testing.assert_array_equal(truncated, sb3_done)
        assert info["contact_fraction"].tolist() == [i["contact_fraction"] for i in sb3_infos]
        assert info["rms_errors_mhe"].tolist() == [i["rms_errors"]["mhe"] for i in sb3_infos]
    np.testing.assert_array_equal(observations, [i["terminal_observation"] for i in sb3_infos])
    one, alone = SharedMasterVectorEnv(3, max_cycles=4), MasterVectorEnv(3, max_cycles=4)
    np.testing.assert_array_equal(one.reset(seed=2)[0], alone.reset(seed=2)[0])
    for _ in range(6):  # across the next-step autoreset
        actions = rng.uniform(-1, 1, (3, 2)).astype(np.float32)
        for got, expected in zip(one.step(actions), alone.step(actions), strict=True):
            if isinstance(expected, dict):
                assert got.keys() == expected.keys()
                for key in expected:
                    np.testing.assert_array_equal(got[key], expected[key])
            else:
                np.testing.assert_array_equal(got, expected)
    with pytest.raises(ValueError, match="multiple of n_masters"):
        SharedMasterVectorEnv(3, config=config)


def test_learn_master_on_two_env_runners_records_its_module_and_flies_in_evaluate(master_checkpoint, tmp_path):
    run = json.loads((master_checkpoint.parent / "run.json").read_text())
    assert run["learn"] == "master" and run["master_module"] == "default_policy" and run["num_env_runners"] == 2
    assert run["env_steps"] >= 40 and run["overrides"] == {"max_cycles": 10, "n_masters": 2}
    policy = parse_spec(f"rllib:{master_checkpoint}").load()
    assert policy.module_id == "default_policy"
    spec = f"rllib:{master_checkpoint}"
    results = evaluate_main(["--policies", f"greedy,{spec}", "--episodes", "2", *ENV, "--out", str(tmp_path)])
    assert all(np.isfinite(v) for v in results[spec].values())


def test_run_json_holds_the_ppo_settings_rllib_ran_with_sb3s(master_checkpoint):
    ppo = json.loads((master_checkpoint.parent / "run.json").read_text())["ppo"]
    assert ppo["use_kl_loss"] is False and ppo["vf_clip_param"] == "inf" and ppo["vf_loss_coeff"] == 0.5
    assert ppo["clip_param"] == 0.2 and ppo["grad_clip"] == 0.5 and ppo["grad_clip_by"] == "global_norm"
    assert (ppo["gamma"], ppo["lambda_"], ppo["entropy_coeff"]) == (0.995, 0.95, 0.0)
    assert ppo["lr"] == [[0, 3e-4], [40, 0.0]]  # linear to 0 over 1 iteration of 40 env steps
    assert (ppo["train_batch_size_per_learner"], ppo["minibatch_size"], ppo["num_epochs"]) == (40, 20, 1)
    assert ppo["model_config"] == {
        "fcnet_hiddens": [64, 64],
        "fcnet_activation": "tanh",
        "vf_share_layers": False,
        "free_log_std": True,
    }
    assert ppo["module_classes"] == {"default_policy": "SB3InitPPOModule"}
    assert ppo["learner_class"] == "SB3AdamPPOLearner"


def test_defaults_are_sb3s_batch_minibatch_epochs_and_lr_schedule():
    rllib, sb3 = build_parser().parse_args([]), sb3_parser().parse_args([])
    assert rllib.train_batch_size == sb3.n_envs * sb3.n_steps and rllib.minibatch_size == sb3.batch_size
    assert (rllib.num_epochs, rllib.lr, rllib.lr_schedule) == (10, sb3.lr, sb3.lr_schedule)
    args = build_parser().parse_args(["--lr-schedule", "constant", "--num-envs-per-env-runner", "4"])
    assert build_config(args, {}).lr == 3e-4


def test_module_has_sb3s_orthogonal_init_and_a_state_independent_log_std_at_zero():
    space = gym.spaces.Box(-1, 1, (5,))
    module = SB3InitPPOModule(
        observation_space=space, action_space=gym.spaces.Box(-1, 1, (2,)), model_config=asdict(MODEL)
    )
    for layers, gain in ((module.encoder, 2.0), (module.pi.net, 1e-4), (module.vf.net, 1.0)):  # squared gains
        for layer in (m for m in layers.modules() if isinstance(m, torch.nn.Linear)):
            w, n = layer.weight.detach(), min(layer.weight.shape)
            product = w @ w.T if w.shape[0] == n else w.T @ w
            np.testing.assert_allclose(product.numpy(), gain * np.eye(n), atol=1e-5 * gain)
            assert not layer.bias.detach().any()
    assert module.pi.log_std.tolist() == [0.0, 0.0]


def master_episodes(seed: int) -> list:
    """The observations and actions of the episodes one env runner (in this process) samples."""
    args = build_parser().parse_args([*SOLO, "--seed", str(seed)])
    check_arguments(args, n_masters=2)
    algo = build_config(args, {"max_cycles": 10, "n_masters": 2}).build_algo()
    episodes = algo.env_runner_group.local_env_runner.sample(num_timesteps=24, random_actions=False)
    algo.stop()
    return [(np.asarray(e.get_observations()), np.asarray(e.get_actions())) for e in episodes]


def test_the_same_seed_samples_the_same_episodes_and_runners_draw_disjoint_seeds(local_ray):
    first, again, other = master_episodes(3), master_episodes(3), master_episodes(4)
    assert len(first) == len(again) >= 4
    for (obs, actions), (obs_again, actions_again) in zip(first, again, strict=True):
        np.testing.assert_array_equal(obs, obs_again)
        np.testing.assert_array_equal(actions, actions_again)
    assert not np.array_equal(first[0][0], other[0][0])
    args = build_parser().parse_args([*SOLO, "--seed", "3"])
    check_arguments(args, n_masters=2)
    config = build_config(args, {"max_cycles": 10, "n_masters": 2})
    seeds = [MasterEnvRunner(config=config, worker_index=w)._seed for w in (1, 2)]
    assert seeds == [3 + 4, 3 + 8]  # runner w's 4 slots: 3 + 4 w ... 3 + 4 w + 3, no overlap


def no_address() -> dict[str, str]:
    """This process's environment without ``RAY_ADDRESS`` (which would choose the cluster)."""
    return {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def ray_cluster(tmp_path):
    """A head node of 2 CPUs started by ``ray start --head --block`` (stopped by ending that
    process, which ends the node's processes: not ``ray stop``, which ends every Ray on the
    machine); skipped when it does not come up."""
    if not RAY.exists() and shutil.which("ray") is None:
        pytest.skip("no ray command next to this Python to start a cluster with")
    ray_command = str(RAY) if RAY.exists() else shutil.which("ray")
    command = [ray_command, "start", "--head", "--block", "--num-cpus", "2", "--disable-usage-stats"]
    command += ["--port", str(free_port()), "--include-dashboard", "false"]
    log = (tmp_path / "head.log").open("w")
    head = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, env=no_address())
    try:
        deadline = time.monotonic() + 60
        while "Ray runtime started" not in (tmp_path / "head.log").read_text():
            if head.poll() is not None or time.monotonic() > deadline:
                pytest.skip(f"ray start --head did not start a cluster: {(tmp_path / 'head.log').read_text()[-300:]}")
            time.sleep(0.5)
        yield
    finally:
        head.terminate()
        try:
            head.wait(30)
        except subprocess.TimeoutExpired:
            head.kill()
        log.close()


def test_a_run_joins_an_existing_cluster_with_address_auto(ray_cluster, tmp_path):
    out = tmp_path / "run"
    argv = ["train", "--engine", "rllib", "--address", "auto", "--iterations", "1", "--out", str(out), *SOLO]
    argv += ["--num-env-runners", "2"]
    done = subprocess.run([sys.executable, "-m", "agents.cli", *argv], capture_output=True, text=True, env=no_address())
    assert done.returncode == 0, done.stderr[-2000:]
    assert "Connecting to existing Ray cluster" in done.stderr and "Started a local Ray instance" not in done.stderr
    assert json.loads((out / "run.json").read_text())["finished"]


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--learn", "foo"], "--learn: invalid choice: 'foo'"),
        (["--num-envs-per-env-runner", "0"], "--num-envs-per-env-runner: must be >= 1, got 0"),
        (["--num-env-runners", "-1"], "--num-env-runners: must be >= 0, got -1"),
        (["--num-envs-per-env-runner", "3", "--set", "n_masters=2"], "a multiple of n_masters (2), got 3"),
    ],
)
def test_bad_options_are_one_line_and_status_2(cli_error, argv, message):
    assert message in cli_error(["train", "--engine", "rllib", *argv])


def test_slave_module_flies_in_evaluate_on_its_training_view_serial_and_on_ray(checkpoint, tmp_path):
    policy = parse_slaves(f"rllib:{checkpoint}").load()
    config = make_config(max_cycles=10, n_masters=2)
    policy.reset(config)
    raw, _ = CoopAUVEnv(config=config).reset(seed=3)
    scaled, _ = CoopAUVMultiAgentEnv({"max_cycles": 10, "n_masters": 2}).reset(seed=3)  # what it trained on
    module = policy.module
    inputs = module.forward_inference({"obs": torch.from_numpy(scaled["slave_1"][None])})["action_dist_inputs"]
    expected = module.get_inference_action_dist_cls().from_logits(inputs).to_deterministic().sample()[0].numpy()
    np.testing.assert_array_equal(policy.act(raw["slave_1"]), np.clip(expected, -1, 1))
    argv = ["--policies", "stationary", "--episodes", "2", *ENV]
    mission = evaluate_main(argv)["stationary"]
    flown = [*argv, "--slaves", f"rllib:{checkpoint}"]
    serial = evaluate_main([*flown, "--out", str(tmp_path / "serial"), "--videos", "1"])
    on_ray = evaluate_main([*flown, "--engine", "ray", "--workers", "2", "--out", str(tmp_path / "ray")])
    assert on_ray == serial
    for name in ("results.json", "episodes.csv"):
        assert (tmp_path / "ray" / name).read_text() == (tmp_path / "serial" / name).read_text()
    trained = serial["stationary"]
    assert np.isfinite(trained["mhe_rmse"]) and np.isfinite(trained["survey_progress"])
    assert trained["survey_progress"] != mission["survey_progress"]  # the slaves left their missions' pace
    assert "survey_progress" in (tmp_path / "serial" / "episodes.csv").read_text().splitlines()[0]
    assert (tmp_path / "serial" / "videos" / "stationary_seed0.gif").read_bytes()[:3] == b"GIF"


def test_slaves_without_a_slave_module_or_for_another_observation_are_one_line(
    master_checkpoint, checkpoint, cli_error
):
    line = cli_error(["evaluate", "--episodes", "1", *ENV, "--slaves", f"rllib:{master_checkpoint}"])
    assert "--slaves: policy" in line and "not an RLlib checkpoint with a 'slave' module" in line
    line = cli_error(["evaluate", "--episodes", "1", "--set", "n_masters=1", "--slaves", f"rllib:{checkpoint}"])
    trained, given = SLAVE.size(n_masters=2), SLAVE.size(n_masters=1)
    assert f"--slaves: policy {checkpoint}: its 'slave' module takes observations of shape ({trained},)" in line
    assert f"this env's slave observation has shape ({given},)" in line
