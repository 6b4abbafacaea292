"""Watching an episode: ``coop-auv render`` (GIF by Pillow, MP4 by imageio's ffmpeg), ``evaluate
--videos`` and the long commands' progress bars."""

import sys

import numpy as np
import pytest
from PIL import Image
from stable_baselines3 import PPO

from agents.cli import main
from agents.evaluate import main as evaluate_main
from agents.render import episode_frames, file_label
from agents.vec_env import MasterVecEnv
from coop_auv_env import make_config
from coop_auv_env.env import CoopAUVEnv
from coop_auv_env.rendering import DPI, FIGURE_INCHES

CYCLES = 6
SIDE = round(FIGURE_INCHES * DPI)  # 640 pixels


def gif_frames(path) -> list[np.ndarray]:
    with Image.open(path) as image:
        frames = []
        for k in range(image.n_frames):
            image.seek(k)
            frames.append(np.asarray(image.convert("RGB")))
        return frames


def test_a_scripted_episode_becomes_a_gif_of_every_step(tmp_path, capsys):
    out = tmp_path / "episode.gif"
    main(["render", "--policy", "circle", "--seed", "3", "--set", f"max_cycles={CYCLES}", "--out", str(out)])
    frames = gif_frames(out)
    assert len(frames) == CYCLES + 1  # the initial state, then one a step
    assert frames[0].shape == (SIDE, SIDE, 3)
    assert not np.array_equal(frames[0], frames[-1])  # the clock, the tracks and the estimates move
    assert f"{CYCLES + 1} frames of {SIDE} x {SIDE}" in capsys.readouterr().out


def test_every_k_steps_keeps_the_last_and_the_frames_are_the_envs_own(tmp_path):
    config = make_config(max_cycles=CYCLES)
    from agents.policies import make_policy

    frames = episode_frames(config, make_policy("circle"), 3, every=4)
    assert len(frames) == 3  # steps 0, 4 and the last, 6
    env = CoopAUVEnv(config=config, render_mode="rgb_array")  # the same episode, rendered by hand
    observations, _ = env.reset(seed=3)
    pilot = make_policy("circle")
    pilot.reset(config, 3)
    np.testing.assert_array_equal(frames[0], env.render())
    for _ in range(CYCLES):
        observations = env.step({"master_0": pilot.act(observations["master_0"])})[0]
    np.testing.assert_array_equal(frames[-1], env.render())


def test_a_trained_model_flies_the_episode_as_an_mp4(tmp_path):
    pytest.importorskip("imageio_ffmpeg", reason="the video extra is not installed: pip install -e '.[video]'")
    import imageio.v3 as iio

    config = make_config(max_cycles=CYCLES)
    model = tmp_path / "model.zip"
    PPO("MlpPolicy", MasterVecEnv(config, 1), n_steps=8, batch_size=8).save(model)
    out = tmp_path / "episode.mp4"
    main(["render", "--policy", str(model), "--set", f"max_cycles={CYCLES}", "--out", str(out), "--fps", "5"])
    video = iio.imread(out)
    assert video.shape == (CYCLES + 1, SIDE, SIDE, 3)


def test_evaluate_writes_the_first_episodes_of_each_policy(tmp_path):
    argv = ["--policies", "stationary,circle", "--episodes", "2", "--seed", "5", "--set", f"max_cycles={CYCLES}"]
    evaluate_main([*argv, "--out", str(tmp_path), "--videos", "1"])
    videos = sorted(p.name for p in (tmp_path / "videos").iterdir())
    assert videos == ["circle_seed5.gif", "stationary_seed5.gif"]
    assert len(gif_frames(tmp_path / "videos" / "circle_seed5.gif")) == CYCLES + 1
    assert file_label("sb3:runs/ppo/model.zip") == "sb3_runs_ppo_model"


def test_evaluate_shows_its_progress_on_a_terminal_unless_quiet(tmp_path, capsys, monkeypatch):
    argv = ["--policies", "stationary", "--episodes", "2", "--set", "max_cycles=3"]
    evaluate_main(argv)  # stderr is no terminal under pytest: no bar
    assert "episode" not in capsys.readouterr().err
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)
    evaluate_main(argv)
    assert "evaluate: 100%" in capsys.readouterr().err
    evaluate_main([*argv, "--quiet"])
    assert "evaluate" not in capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["render", "--out", "episode.avi"], "--out: must end in .gif or .mp4, got 'episode.avi'"),
        (["render", "--fps", "0"], "--fps: must be a finite number > 0, got 0.0"),
        (["render", "--every", "0"], "--every: must be >= 1, got 0"),
        (["render", "--policy", "nosuch"], "--policy: "),
        (["evaluate", "--videos", "1"], "--videos: needs --out"),
        (["evaluate", "--videos", "-1", "--out", "x"], "--videos: must be >= 0, got -1"),
    ],
)
def test_bad_render_options_are_one_line_errors(argv, message, cli_error, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert message in cli_error(argv)
    assert not list(tmp_path.iterdir())  # nothing written
