"""Ray RLlib (the ``rllib`` extra): the multi-agent env, training the master and slave policies,
evaluating a trained checkpoint, and evaluation episodes on Ray workers equal to the serial run.
One local Ray instance (2 CPUs, no dashboard) serves the module."""

import json

import numpy as np
import pytest

ray = pytest.importorskip("ray", reason="the rllib extra is not installed: pip install -e '.[rllib]'")
pytest.importorskip("ray.rllib", reason="the rllib extra is not installed: pip install -e '.[rllib]'")

from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv  # noqa: E402

from agents.evaluate import main as evaluate_main  # noqa: E402
from agents.policy_spec import parse_spec  # noqa: E402
from agents.rllib.env import CoopAUVMultiAgentEnv, role  # noqa: E402
from agents.rllib.train import build_config, build_parser, train  # noqa: E402
from coop_auv_env import make_config  # noqa: E402
from coop_auv_env.env import CoopAUVEnv  # noqa: E402
from coop_auv_env.observations import MASTER, SLAVE  # noqa: E402

ENV = ["--set", "max_cycles=10", "--set", "n_masters=2"]  # two masters on the TDMA schedule
TINY = ["--train-batch-size", "40", "--minibatch-size", "20", "--num-epochs", "1", "--num-env-runners", "0", *ENV]


@pytest.fixture(scope="module")
def local_ray():
    ray.init(address="local", num_cpus=2, include_dashboard=False)
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def checkpoint(local_ray, tmp_path_factory):
    return train(["--iterations", "1", "--out", str(tmp_path_factory.mktemp("rllib")), *TINY])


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
    args = build_parser().parse_args(TINY)
    algo = build_config(args, {"max_cycles": 10, "n_masters": 2}).build_algo()
    weights = {r: {k: v.clone() for k, v in algo.get_module(r).state_dict().items()} for r in ("master", "slave")}
    algo.train()
    for module, before in weights.items():
        after = algo.get_module(module).state_dict()
        assert any(not np.array_equal(before[k].numpy(), after[k].numpy()) for k in before), module
    algo.stop()


def test_checkpoint_evaluates_and_ray_gives_the_serial_results(checkpoint, tmp_path):
    run = json.loads((checkpoint.parent / "run.json").read_text())
    assert run["engine"] == "rllib" and run["modules"] == ["master", "slave"]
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
    with pytest.raises(ValueError, match="not an RLlib checkpoint with a 'master' module"):
        parse_spec(str(tmp_path)).load()
    policy = parse_spec(f"rllib:{checkpoint}").load()
    trained, given = MASTER.size(n_slaves=3), MASTER.size(n_slaves=2)
    mismatch = rf"shape \({trained},\), this env's master observation has shape \({given},\)"
    with pytest.raises(ValueError, match=mismatch):
        policy.reset(make_config(n_slaves=2))
    with pytest.raises(ValueError, match="teleport"):
        evaluate_main(["--policies", "teleport", "--episodes", "1", "--engine", "ray", "--workers", "1"])
