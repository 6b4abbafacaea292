"""The master view for SB3, training and evaluation: Gymnasium's and SB3's env checkers,
parameter sharing, seeded training, resume, and the evaluation outputs."""

import csv
import json

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3 import PPO
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from stable_baselines3.common.vec_env import VecFrameStack

import agents
from agents.config_args import UsageError, parse_overrides
from agents.evaluate import main as evaluate_main
from agents.master_env import MasterEnv
from agents.sb3_policy import SB3Policy
from agents.train import train
from agents.vec_env import MasterVecEnv
from coop_auv_env import make_config
from coop_auv_env.env import CoopAUVEnv

TINY = ["--set", "max_cycles=20", "--no-progress", "--n-envs", "2", "--eval-freq", "40", "--checkpoint-freq", "40"]


def test_master_env_passes_gymnasium_and_sb3_checkers():
    gym_check_env(MasterEnv(max_cycles=30), skip_render_check=True)
    sb3_check_env(MasterEnv(max_cycles=30))


def test_registered_with_gymnasium():
    env = gymnasium.make(agents.ENV_ID, max_cycles=5, n_slaves=2)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (8 + 8 * 2,)


def test_master_env_seeded_resets_repeat_episodes():
    a, b = MasterEnv(max_cycles=30), MasterEnv(max_cycles=30)
    for env in (a, b):
        env.reset(seed=3)
    for _ in range(20):
        step_a, step_b = a.step(np.array([0.5, 0.2])), b.step(np.array([0.5, 0.2]))
        np.testing.assert_array_equal(step_a[0], step_b[0])
    np.testing.assert_array_equal(a.reset()[0], b.reset()[0])  # the next episode is seeded too


def test_normalized_observation_is_of_order_one():
    env = MasterEnv(max_cycles=60)
    env.reset(seed=0)
    values = [env.step(env.action_space.sample())[0] for _ in range(60)]
    assert np.abs(values).max() < 5.0 and np.abs(values).mean() < 1.0


def test_parameter_sharing_gives_one_slot_per_master_and_follows_sb3_reset_semantics():
    config = make_config(n_masters=2, max_cycles=3)
    vec = MasterVecEnv(config, n_envs=2)
    assert vec.num_envs == 4
    vec.seed(0)
    obs = vec.reset()
    assert obs.shape == (4, 8 + 8 * 3)
    for _ in range(3):
        obs, rewards, dones, infos = vec.step(np.zeros((4, 2)))
    assert rewards.shape == (4,) and dones.all()
    for info in infos:
        assert vec.observation_space.contains(info["terminal_observation"])
    # the two masters of an env see different things; the auto-reset starts the next episode
    assert not np.array_equal(obs[0], obs[1])
    assert vec.core.sim.state.steps == 0


def test_training_is_seeded_saves_its_config_and_resumes(tmp_path):
    paths = [train(["--timesteps", "64", "--out", str(tmp_path / name), *TINY]) for name in ("a", "b")]
    params = [PPO.load(p).policy.state_dict() for p in paths]
    for key in params[0]:
        np.testing.assert_array_equal(params[0][key].numpy(), params[1][key].numpy())
    run = json.loads((tmp_path / "a" / "run.json").read_text())
    assert run["algo"] == "ppo" and run["overrides"] == {"max_cycles": 20} and run["timesteps"] >= 64
    checkpoint = sorted((tmp_path / "a" / "checkpoints").glob("*.zip"))[-1]
    resumed = train(["--timesteps", "64", "--out", str(tmp_path / "c"), "--resume", str(checkpoint), *TINY])
    assert PPO.load(resumed).num_timesteps > PPO.load(checkpoint).num_timesteps


def test_evaluate_writes_results_and_is_reproducible(tmp_path, capsys):
    model = train(["--timesteps", "64", "--out", str(tmp_path / "run"), *TINY])
    argv = ["--policies", f"stationary,transit,{model}", "--episodes", "2", "--set", "max_cycles=15"]
    with pytest.warns(UserWarning, match="another configuration than trained on"):  # trained on 20 steps
        first = evaluate_main([*argv, "--out", str(tmp_path / "eval")])
        again = evaluate_main(argv)
    assert first == again
    results = json.loads((tmp_path / "eval" / "results.json").read_text())
    for name in ("stationary", "transit", str(model)):
        for key in ("mhe_rmse", "ekf_rmse", "dr_rmse", "mhe_rmse_ci", "ekf_rmse_ci", "dr_rmse_ci", "contact_fraction"):
            assert np.isfinite(results[name][key])
    # paired over 2 episodes: the 95 % half-width 1.96 s / sqrt(2), with s = |d_0 - d_1| / sqrt(2), is 0.98 |d_0 - d_1|
    episode_rmse = {
        (r["policy"], r["episode"]): float(r["mhe_rmse"])
        for r in csv.DictReader(open(tmp_path / "eval" / "episodes.csv"))
    }
    d = [episode_rmse["transit", e] - episode_rmse["stationary", e] for e in ("0", "1")]
    assert results["transit"]["mhe_rmse_minus_first_ci"] == pytest.approx(0.98 * abs(d[0] - d[1]), rel=1e-12)
    expected = (
        np.mean(
            [
                float(r["mhe_rmse"])
                for r in csv.DictReader(open(tmp_path / "eval" / "episodes.csv"))
                if r["policy"] == "transit"
            ]
        )
        - results["stationary"]["mhe_rmse"]
    )
    assert results["transit"]["mhe_rmse_minus_first"] == pytest.approx(expected)
    rows = [r for r in csv.DictReader(open(tmp_path / "eval" / "episodes.csv")) if r["policy"] == "transit"]
    slaves = make_config("realistic").n_slaves
    for k in ("dr", "ekf", "mhe"):
        s = results["transit"]
        assert np.isfinite(s[f"{k}_nees"]) and s[f"{k}_nees"] > 0
        assert s[f"{k}_nees_lo"] < 2.0 < s[f"{k}_nees_hi"]
        assert s[f"{k}_nees_samples"] == 2 * 15 * slaves  # episodes x steps x slaves
        assert s[f"{k}_nees"] == pytest.approx(np.mean([float(r[f"{k}_nees"]) for r in rows]))
        episode_band = (float(rows[0][f"{k}_nees_lo"]), float(rows[0][f"{k}_nees_hi"]))
        assert episode_band[0] < s[f"{k}_nees_lo"] < s[f"{k}_nees_hi"] < episode_band[1]  # half the samples: wider
    for png in ("trajectories.png", "error_vs_time.png", "nees_vs_time.png", "comparison.png"):
        assert (tmp_path / "eval" / png).read_bytes()[:4] == b"\x89PNG"
    lines = (tmp_path / "eval" / "episodes.csv").read_text().strip().splitlines()
    assert len(lines) == 1 + 3 * 2
    out = capsys.readouterr().out
    assert "MHE RMSE" in out and "NEES band" in out and "correlated in time" in out


def test_slaves_mission_is_the_default_and_survey_progress_is_the_mission_slaves_path_length(tmp_path):
    argv = ["--policies", "stationary,greedy", "--episodes", "2", "--seed", "4", "--set", "max_cycles=10"]
    default = evaluate_main([*argv, "--out", str(tmp_path / "default")])
    mission = evaluate_main([*argv, "--slaves", "mission", "--out", str(tmp_path / "mission")])
    assert mission == default
    for name in ("results.json", "episodes.csv"):
        assert (tmp_path / "mission" / name).read_text() == (tmp_path / "default" / name).read_text()
    env = CoopAUVEnv(max_cycles=10)
    m, s = env.config.n_masters, env.config.n_slaves
    lengths = []
    for seed in (4, 5):  # each slave's true track from state() (vehicle v at 6 v, masters first)
        env.reset(seed=seed)
        track = [env.state()]
        while env.agents:
            env.step({})
            track.append(env.state())
        positions = np.array([[state[6 * v : 6 * v + 2] for v in range(m, m + s)] for state in track])
        lengths.append(np.linalg.norm(np.diff(positions, axis=0), axis=-1).sum(0).mean())
    rows = list(csv.DictReader(open(tmp_path / "default" / "episodes.csv")))
    for policy in ("stationary", "greedy"):  # the masters do not move the slaves on their missions
        progress = [float(r["survey_progress"]) for r in rows if r["policy"] == policy]
        np.testing.assert_allclose(progress, lengths, rtol=1e-3)
    cruise = env.config.mission.cruise_speed * env.config.decision_interval * 10
    assert default["greedy"]["survey_progress"] == pytest.approx(cruise, rel=0.02)


def test_bad_policy_and_override_arguments():
    with pytest.raises(ValueError, match="policy"):
        evaluate_main(["--policies", "teleport", "--episodes", "1"])
    with pytest.raises(ValueError, match="--set: expected KEY=VALUE"):
        parse_overrides(["n_slaves"])
    assert parse_overrides(["n_slaves=4", "backend=casadi", "area=(0, 1e3, 0, 1e3)"]) == {
        "n_slaves": 4,
        "backend": "casadi",
        "area": (0, 1e3, 0, 1e3),
    }


@pytest.mark.parametrize("command", ["train", "evaluate"])
def test_console_script_dispatches_subcommands(command, capsys):
    from agents.cli import main

    with pytest.raises(SystemExit) as exit_info:
        main([command, "--help"])
    assert exit_info.value.code == 0 and f"coop-auv {command}" in capsys.readouterr().out
    with pytest.raises(SystemExit) as exit_info:
        main(["fly"])
    assert exit_info.value.code == 2


def test_sac_option_trains_and_its_model_is_loaded_as_sac(tmp_path):
    from stable_baselines3 import SAC

    from agents.policy_spec import parse_spec

    path = train(["--algo", "sac", "--timesteps", "120", "--out", str(tmp_path / "sac"), *TINY])
    policy = parse_spec(str(path)).load()
    assert isinstance(policy.model, SAC)
    policy.reset(make_config(max_cycles=20))
    assert policy.act(np.zeros(8 + 8 * 3, np.float32)).shape == (2,)


def test_log_std_init_sets_the_initial_exploration_and_refuses_a_bad_value(tmp_path):
    model = PPO.load(train(["--timesteps", "64", "--out", str(tmp_path / "run"), "--log-std-init", "-1.5", *TINY]))
    # one update of 64 steps moves the log-std by a few learning rates (3e-4) at most, from -1.5 (SB3: 0)
    np.testing.assert_allclose(model.policy.log_std.detach().numpy(), -1.5, atol=0.05)
    assert json.loads((tmp_path / "run" / "run.json").read_text())["hyperparameters"]["log_std_init"] == -1.5
    with pytest.raises(UsageError, match=r"--log-std-init: must be in \[-10, 2\], got nan"):
        train(["--log-std-init", "nan", "--out", str(tmp_path / "bad"), *TINY])


def test_gamma_lambda_and_epochs_reach_ppo_and_run_json_and_bad_values_are_refused(tmp_path):
    options = ["--gamma", "0.95", "--gae-lambda", "0.9", "--n-epochs", "3", "--shaping", "0.5"]
    model = PPO.load(train(["--timesteps", "64", "--out", str(tmp_path / "run"), *options, *TINY]))
    assert (model.gamma, model.gae_lambda, model.n_epochs) == (0.95, 0.9, 3)
    run = json.loads((tmp_path / "run" / "run.json").read_text())["hyperparameters"]
    assert (run["gamma"], run["gae_lambda"], run["n_epochs"]) == (0.95, 0.9, 3)
    for bad in ("1", "0", "nan"):
        with pytest.raises(UsageError, match=rf"--gamma: must be in \(0, 1\), got {bad}"):
            train(["--gamma", bad, "--out", str(tmp_path / "bad"), *TINY])
    for bad in ("1.01", "-0.1", "nan"):
        with pytest.raises(UsageError, match=rf"--gae-lambda: must be in \[0, 1\], got {bad}"):
            train(["--gae-lambda", bad, "--out", str(tmp_path / "bad"), *TINY])
    assert not (tmp_path / "bad").exists()


def test_frame_stacked_model_sees_in_evaluation_what_vec_frame_stack_gave_it_in_training(tmp_path):
    model = train(["--timesteps", "64", "--out", str(tmp_path / "run"), "--frame-stack", "3", *TINY])
    assert json.loads((tmp_path / "run" / "run.json").read_text())["frame_stack"] == 3
    config = make_config(max_cycles=20)
    policy = SB3Policy(model)
    stacked = VecFrameStack(MasterVecEnv(config, 1), 3)
    stacked.seed(5)
    training_view = stacked.reset()
    env = CoopAUVEnv(config=config)
    observations, _ = env.reset(seed=5)
    policy.reset(config, 5)
    for _ in range(6):
        action = policy.act(observations["master_0"])
        np.testing.assert_allclose(policy.frames.ravel(), training_view[0], atol=1e-6)
        training_view, *_ = stacked.step(action[None])
        observations = env.step({"master_0": action})[0]
