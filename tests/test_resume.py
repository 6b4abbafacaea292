"""Nothing lost: every command keeps each finished episode as it ends, Ctrl-C keeps them, and
``--resume`` skips them and ends with the numbers of an uninterrupted run, bit for bit."""

import json

import numpy as np
import pytest
from conftest import StopAt
from stable_baselines3 import PPO

from agents import episodes, journal, train
from agents.cli import INTERRUPTED, main
from coop_auv_env import dataset

TINY_EVAL = ["--policies", "stationary,transit", "--episodes", "3", "--set", "max_cycles=4"]
TINY_TRAIN = ["--set", "max_cycles=10", "--no-progress", "--n-envs", "2", "--n-steps", "16", "--batch-size", "16"]


def interrupt_after(monkeypatch, module, name: str, calls: int) -> list:
    """Make ``module.name`` raise KeyboardInterrupt on its call ``calls + 1``; returns the list of its calls."""
    original, made = getattr(module, name), []

    def wrapped(*args, **kwargs):
        if len(made) == calls:
            raise KeyboardInterrupt
        made.append(args)
        return original(*args, **kwargs)

    monkeypatch.setattr(module, name, wrapped)
    return made


def interrupted(argv, capsys) -> str:
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == INTERRUPTED
    return capsys.readouterr().err


def test_a_journal_drops_a_line_cut_short_and_refuses_another_run(tmp_path):
    path = tmp_path / "episodes.jsonl"
    with journal.Journal(path, {"command": "x"}) as kept:
        kept.write(("a", 0), {"v": np.array([1.5, np.nan]), "n": np.array(3)})
        kept.write(("a", 1), {"v": np.array([2.5, 0.0]), "n": np.array(4)})
    text = path.read_text()
    path.write_text(text[: len(text) - 20])  # the last episode cut short, as by a kill mid-write
    resumed = journal.Journal(path, {"command": "x"}, resume=True)
    assert list(resumed.done) == [("a", 0)] and resumed.done[("a", 0)]["n"] == 3
    np.testing.assert_array_equal(resumed.done[("a", 0)]["v"], [1.5, np.nan])
    resumed.write(("a", 1), {"v": np.zeros(2), "n": np.array(5)})
    resumed.close()
    assert list(journal.Journal(path, {"command": "x"}, resume=True).done) == [("a", 0), ("a", 1)]
    with pytest.raises(ValueError, match="episodes.jsonl: written by another run \\(its command differ"):
        journal.Journal(path, {"command": "y"}, resume=True)
    with pytest.raises(ValueError, match="episodes.jsonl: exists, with the episodes of an earlier run; --resume"):
        journal.Journal(path, {"command": "x"})


def test_evaluate_resumed_after_ctrl_c_gives_the_uninterrupted_results(tmp_path, monkeypatch, capsys):
    main(["evaluate", *TINY_EVAL, "--out", str(tmp_path / "whole")])
    argv = ["evaluate", *TINY_EVAL, "--out", str(tmp_path / "cut")]
    with monkeypatch.context() as patch:
        interrupt_after(patch, episodes, "run_episode", 4)
        assert "kept 4 finished episodes" in interrupted(argv, capsys)
    assert len((tmp_path / "cut" / journal.FILENAME).read_text().splitlines()) == 1 + 4
    assert not (tmp_path / "cut" / "results.json").exists()
    ran = interrupt_after(monkeypatch, episodes, "run_episode", 100)
    main([*argv, "--resume"])
    assert len(ran) == 2  # only the two episodes not kept
    for name in ("results.json", "episodes.csv"):
        assert (tmp_path / "cut" / name).read_text() == (tmp_path / "whole" / name).read_text()


def test_evaluate_refuses_to_overwrite_kept_episodes_or_resume_another_run(tmp_path, cli_error):
    out = str(tmp_path / "eval")
    main(["evaluate", *TINY_EVAL, "--out", out])
    line = cli_error(["evaluate", *TINY_EVAL, "--out", out])
    assert "--out: " in line and "exists, with the episodes of an earlier run; --resume continues it" in line
    line = cli_error(["evaluate", *TINY_EVAL, "--out", out, "--resume", "--set", "n_slaves=2"])
    assert "written by another run (its config differ)" in line


@pytest.mark.parametrize(
    ("command", "argv", "result"),
    [
        ("reproduce-paper", ["--runs", "3", "--steps", "8"], "results.json"),
        ("sweep", ["--runs", "1", "--steps", "8"], "sweep.json"),
    ],
)
def test_paper_commands_resumed_after_ctrl_c_give_the_uninterrupted_results(
    command, argv, result, tmp_path, monkeypatch, capsys
):
    main([command, *argv, "--out", str(tmp_path / "whole")])
    cut = [command, *argv, "--out", str(tmp_path / "cut")]
    with monkeypatch.context() as patch:
        interrupt_after(patch, journal, "episode_arrays", 2)
        assert "kept 2 finished episodes" in interrupted(cut, capsys)
    ran = interrupt_after(monkeypatch, journal, "episode_arrays", 100)
    main([*cut, "--resume"])
    runs = 3 if command == "reproduce-paper" else 16
    assert len(ran) == runs - 2
    assert (tmp_path / "cut" / result).read_text() == (tmp_path / "whole" / result).read_text()


def test_record_resumed_after_ctrl_c_writes_the_uninterrupted_file(tmp_path, monkeypatch, capsys):
    argv = ["record", "--episodes", "3", "--set", "max_cycles=4", "--preset", "paper"]
    main([*argv, "--out", str(tmp_path / "whole.npz")])
    cut = [*argv, "--out", str(tmp_path / "cut.npz")]
    with monkeypatch.context() as patch:
        interrupt_after(patch, journal, "episode_arrays", 1)
        interrupted(cut, capsys)
    assert not (tmp_path / "cut.npz").exists() and (tmp_path / "cut.episodes.jsonl").exists()
    main([*cut, "--resume"])
    whole, resumed = dataset.load(tmp_path / "whole.npz"), dataset.load(tmp_path / "cut.npz")
    for name in ("seeds", "truth", "range", "mask", "online_mhe", "online_mhe_cov", "mhe_status"):
        np.testing.assert_array_equal(getattr(resumed, name), getattr(whole, name), err_msg=name)
    assert resumed.truth.shape[0] == 3


def test_train_interrupted_saves_a_checkpoint_and_run_json_and_resume_finishes_it(tmp_path, monkeypatch, capsys):
    out = tmp_path / "run"
    argv = ["train", "--timesteps", "128", "--out", str(out), *TINY_TRAIN]
    with monkeypatch.context() as patch:
        made = train.make_callbacks
        patch.setattr(train, "make_callbacks", lambda *a: [*made(*a), StopAt(40)])
        assert "interrupted at 40 steps" in interrupted(argv, capsys)
    run = json.loads((out / "run.json").read_text())
    assert run["finished"] is False and run["timesteps"] == 40 and run["target_timesteps"] == 128
    assert PPO.load(out / "checkpoints" / "model_40_steps.zip").num_timesteps == 40
    assert not (out / "model.zip").exists()
    main([*argv, "--resume"])
    run = json.loads((out / "run.json").read_text())
    assert run["finished"] is True and run["timesteps"] >= 128 and run["target_timesteps"] == 128
    model = PPO.load(out / "model.zip")
    assert 128 <= model.num_timesteps < 128 + 32  # one rollout (16 steps x 2 envs) past the total at most
    assert model._total_timesteps == 128  # the learning-rate schedule ends where the uninterrupted run's does


def test_train_resume_refuses_a_finished_run_and_other_options(tmp_path, cli_error):
    out = str(tmp_path / "run")
    main(["train", "--timesteps", "32", "--out", out, *TINY_TRAIN])
    assert "finished; --resume CHECKPOINT.zip trains on" in cli_error(["train", "--resume", "--out", out, *TINY_TRAIN])
    run = tmp_path / "run" / "run.json"
    run.write_text(json.dumps(json.loads(run.read_text()) | {"finished": False}))
    line = cli_error(["train", "--resume", "--out", out, *TINY_TRAIN, "--n-envs", "4"])
    assert "was trained with other n_envs; give the run's options" in line
