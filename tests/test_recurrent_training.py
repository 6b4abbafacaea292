"""``coop-auv train --algo recurrentppo``, the LSTM state an ``SB3Policy`` carries in evaluation,
and the learning curves every training writes (their logs checked against the envs' own steps)."""

import csv
import json

import numpy as np
import pytest
from conftest import StopAt
from matplotlib.image import imread
from sb3_contrib import RecurrentPPO

from agents import train
from agents.cli import INTERRUPTED, main
from agents.curves import plot_learning_curves
from agents.episodes import run_episode
from agents.master_env import normalize_observation
from agents.policies import make_policy
from agents.sb3_policy import SB3Policy
from coop_auv_env import make_config
from coop_auv_env.env import CoopAUVEnv

CYCLES = 16
TINY = ["--timesteps", "512", "--n-envs", "4", "--n-steps", "64", "--batch-size", "256", "--eval-freq", "256"]


def rows(path) -> list[list[float]]:
    with open(path) as file:
        return [[float(v) for v in row] for row in list(csv.reader(file))[1:]]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A tiny recurrentppo training; the step infos of its training env and its evaluation env."""
    out = tmp_path_factory.mktemp("recurrent")
    made, original = [], train.master_envs

    def recorded(*args, **kwargs):
        env, steps = original(*args, **kwargs), []
        step_wait = env.step_wait

        def wait():
            result = step_wait()
            steps.append(result[3])
            return result

        env.step_wait = wait
        made.append(steps)
        return env

    # a plain policy (no residual base): its actions are the LSTM's, as predict gives them
    argv = ["--algo", "recurrentppo", "--residual", "none", *TINY, "--checkpoint-freq", "100000", "--no-progress"]
    argv += ["--out", str(out)]
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(train, "master_envs", recorded)
        model = train.train([*argv, "--set", f"max_cycles={CYCLES}"])
    return model, made[0], made[1]


def test_recurrentppo_trains_an_lstm_of_lstm_hidden_units_and_records_it(run):
    model, _, _ = run
    loaded = RecurrentPPO.load(model)
    assert loaded.policy.lstm_actor.hidden_size == 64 and loaded.n_steps == 64 and loaded.batch_size == 256
    record = json.loads((model.parent / "run.json").read_text())
    assert record["algo"] == "recurrentppo" and record["hyperparameters"]["lstm_hidden"] == 64


def test_a_recurrent_checkpoint_resumes_with_its_algo(run, tmp_path, cli_error):
    model, _, _ = run
    argv = ["--resume", str(model), "--timesteps", "64", "--n-envs", "2", "--eval-freq", "100000", "--no-progress"]
    argv += ["--out", str(tmp_path / "more"), "--set", f"max_cycles={CYCLES}", "--residual", "none"]
    assert "was trained with --algo recurrentppo; give --algo recurrentppo" in cli_error(["train", *argv])
    resumed = train.train([*argv, "--algo", "recurrentppo"])
    assert RecurrentPPO.load(resumed).num_timesteps == 512 + 2 * 64  # one rollout of the checkpoint's n_steps


def test_learning_curves_and_their_logs_are_the_envs_steps(run):
    model, training, evaluation = run
    out = model.parent
    assert imread(out / "learning_curves.png").shape[:2] > (100, 100)
    with np.load(out / "eval" / "evaluations.npz") as log:
        np.testing.assert_array_equal(log["timesteps"], [256, 512])
    # the evaluations: 4 envs x 1 master, one episode each, of CYCLES steps
    assert len(evaluation) == 2 * CYCLES
    expected = [
        np.mean([np.sqrt(np.mean([step[i]["rms_errors"]["mhe"] ** 2 for step in episode])) for i in range(4)])
        for episode in (evaluation[:CYCLES], evaluation[CYCLES:])
    ]
    errors = np.array(rows(out / "eval" / "mhe_error.csv"))
    np.testing.assert_array_equal(errors[:, 0], [256, 512])
    assert (np.diff(errors[:, 1]) > 0).all() and (errors[:, 1] > 0).all()  # wall-clock seconds
    np.testing.assert_allclose(errors[:, 2], expected, rtol=0, atol=1e-9)
    ended = [
        [4 * (k + 1), info["episode"]["r"], info["episode"]["l"]]
        for k, step in enumerate(training)
        for info in step
        if "episode" in info
    ]
    assert len(ended) == 512 // CYCLES
    np.testing.assert_allclose(rows(out / "train_episodes.csv"), ended, rtol=0, atol=1e-9)
    (out / "learning_curves.png").unlink()
    assert plot_learning_curves(out) == out / "learning_curves.png" and (out / "learning_curves.png").stat().st_size


def test_every_evaluation_flies_the_episodes_of_coop_auv_evaluate_on_its_seeds(run):
    """Dead reckoning ignores the master, so the evaluation episodes' DR errors identify them: both
    evaluations flew the same ones, those ``coop-auv evaluate --seed EVAL_SEED`` runs (any policy),
    and the infos' RMS over slaves gives evaluate's RMSE over slaves and steps."""
    _, _, evaluation = run
    config = make_config(max_cycles=CYCLES)
    env = CoopAUVEnv(config=config)
    for e in range(4):
        first, second = (
            [step[e]["rms_errors"]["dr"] for step in half] for half in (evaluation[:CYCLES], evaluation[CYCLES:])
        )
        assert first == second
        reference = run_episode(env, make_policy("stationary"), train.EVAL_SEED + e).metrics()["dr_rmse"]
        assert np.sqrt(np.mean(np.square(first))) == pytest.approx(reference, rel=1e-12)


def test_sb3_policy_carries_the_lstm_state_as_predict_with_states_carried_by_hand(run):
    model, _, _ = run
    config = make_config(max_cycles=CYCLES)
    policy, env = SB3Policy(model), CoopAUVEnv(config=config)
    observations, _ = env.reset(seed=3)
    policy.reset(config, 3)
    seen, acted = [], []
    for _ in range(12):
        acted.append(policy.act(observations["master_0"]))
        seen.append(normalize_observation(observations["master_0"], config))
        observations = env.step({"master_0": acted[-1]})[0]
    lstm = RecurrentPPO.load(model, device="cpu")
    state, carried, fresh = None, [], []
    for t, obs in enumerate(seen):
        action, state = lstm.predict(obs, state=state, episode_start=np.array([t == 0]), deterministic=True)
        carried.append(action)
        fresh.append(lstm.predict(obs, episode_start=np.array([True]), deterministic=True)[0])
    np.testing.assert_array_equal(acted, carried)
    for mine, by_hand in zip(policy.state, state):
        np.testing.assert_array_equal(mine, by_hand)
    assert np.abs(np.subtract(acted, fresh)[1:]).min() > 1e-6  # the memory changes every later action
    policy.reset(config, 3)
    np.testing.assert_array_equal(policy.act(env.reset(seed=3)[0]["master_0"]), acted[0])  # the state cleared


def test_resumed_runs_keep_their_logs_up_to_the_checkpoint(tmp_path, monkeypatch, capsys):
    out = tmp_path / "run"
    argv = ["train", "--timesteps", "128", "--out", str(out), "--set", "max_cycles=10"]
    argv += ["--no-progress", "--n-envs", "2", "--n-steps", "16", "--batch-size", "16", "--eval-freq", "20"]
    argv += ["--checkpoint-freq", "40", "--eval-episodes", "1"]
    with monkeypatch.context() as patch:
        made = train.make_callbacks
        patch.setattr(train, "make_callbacks", lambda *a: [*made(*a), StopAt(60)])
        with pytest.raises(SystemExit) as exit_info:
            main(argv)
        assert exit_info.value.code == INTERRUPTED
    assert (out / "learning_curves.png").stat().st_size
    cut = {name: rows(out / name) for name in ("train_episodes.csv", "eval/mhe_error.csv")}
    assert [r[0] for r in cut["eval/mhe_error.csv"]] == [20, 40, 60]
    main([*argv, "--resume"])
    for name, before in cut.items():
        after = rows(out / name)
        assert after[: len(before)] == before and len(after) > len(before)
        assert after[len(before)][0] > 60
    with np.load(out / "eval" / "evaluations.npz") as log:
        np.testing.assert_array_equal(log["timesteps"], [r[0] for r in rows(out / "eval" / "mhe_error.csv")])
    # from an earlier checkpoint into the same folder: the logs past it are dropped
    main([*argv, "--resume", str(out / "checkpoints" / "model_40_steps.zip"), "--timesteps", "20"])
    assert [r[0] for r in rows(out / "eval" / "mhe_error.csv")][:2] == [20, 40]
    assert rows(out / "eval" / "mhe_error.csv")[:2] == cut["eval/mhe_error.csv"][:2]
    assert min(r[0] for r in rows(out / "train_episodes.csv")[len(cut["train_episodes.csv"]) - 1 :]) <= 60
    capsys.readouterr()
