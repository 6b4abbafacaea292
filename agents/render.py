"""Watch an episode: ``coop-auv render`` / ``python -m agents.render``.

    coop-auv render --policy greedy --seed 0 --out episode.gif
    coop-auv render --policy runs/ppo/model.zip --seed 3 --out episode.mp4 --fps 20

Flies one seeded episode (the one ``coop-auv evaluate --seed SEED`` flies first) with
``render_mode="rgb_array"`` and writes its frames, the initial state and then one per step: the
true, DR, EKF and MHE tracks, the EKF and MHE 2-sigma ellipses, the master's path and navigation
fix, pings in flight and the ranges heard (outliers apart), a clock and each slave's MHE error
(:mod:`coop_auv_env.rendering`). ``.gif`` is written by Pillow (no encoder needed); ``.mp4`` by
imageio with its bundled ffmpeg (the ``video`` extra: ``pip install -e ".[video]"``; no system
ffmpeg). ``coop-auv evaluate --videos K --out DIR`` writes the first ``K`` episodes of each policy
this way into ``DIR/videos``.
"""

from __future__ import annotations

import argparse
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from agents.config_args import CommandParser, UsageError, add_config_arguments, blame, config_from_args
from agents.episodes import pilots
from agents.policies import MasterPolicy
from agents.policy_spec import FORMS, load_policies, parse_specs
from coop_auv_env.config import EnvConfig
from coop_auv_env.env import CoopAUVEnv

FORMATS = (".gif", ".mp4")  #: the video files written


def episode_frames(
    config: EnvConfig, policy: MasterPolicy, seed: int, every: int = 1, slave_policy: MasterPolicy | None = None
) -> list[np.ndarray]:
    """The ``(H, W, 3)`` uint8 frames of the episode of ``seed`` flown by ``policy`` (every master
    its own copy, and every slave its own of ``slave_policy`` if given, as ``coop-auv evaluate``:
    :func:`agents.episodes.pilots`): the initial state, then every ``every``-th step and the last."""
    if every < 1:
        raise ValueError(f"every: must be >= 1, got {every}")
    env = CoopAUVEnv(config=config, render_mode="rgb_array")
    observations, _ = env.reset(seed=seed)
    controllers = pilots(env, policy, seed, slave_policy)
    frames, step = [env.render()], 0
    while env.agents:
        observations = env.step({a: pilot.act(observations[a]) for a, pilot in controllers.items()})[0]
        step += 1
        if step % every == 0 or not env.agents:
            frames.append(env.render())
    env.close()
    return frames


def check_video_path(path: Path) -> None:
    """:class:`ValueError` unless ``path`` is a ``.gif``, or an ``.mp4`` with an encoder installed."""
    if path.suffix.lower() not in FORMATS:
        raise ValueError(f"must end in {' or '.join(FORMATS)}, got {path.name!r}")
    if path.suffix.lower() == ".mp4":
        try:
            import imageio.v3  # noqa: F401
            import imageio_ffmpeg  # noqa: F401
        except ImportError:
            raise ValueError(
                "an .mp4 needs imageio and imageio-ffmpeg (pip install -e '.[video]'); a .gif needs neither"
            ) from None


def write_video(path: Path, frames: Sequence[np.ndarray], fps: float) -> None:
    """``frames`` as a ``.gif`` (Pillow, looping) or ``.mp4`` (imageio's ffmpeg, H.264) at ``fps``."""
    check_video_path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".gif":
        from PIL import Image

        images = [Image.fromarray(frame) for frame in frames]
        images[0].save(path, save_all=True, append_images=images[1:], duration=round(1000 / fps), loop=0)
    else:
        import imageio.v3 as iio

        iio.imwrite(path, np.stack(frames), fps=fps, codec="libx264", macro_block_size=16)


def file_label(label: str) -> str:
    """A policy label as a file name part: ``sb3:runs/ppo/model.zip`` -> ``sb3_runs_ppo_model``."""
    return re.sub(r"[^A-Za-z0-9]+", "_", label.removesuffix(".zip")).strip("_")


def build_parser() -> argparse.ArgumentParser:
    parser = CommandParser(prog="coop-auv render", description=__doc__.splitlines()[0])
    parser.add_argument("--policy", default="greedy", help=FORMS)
    parser.add_argument("--seed", type=int, default=0, help="the episode's seed")
    parser.add_argument("--out", type=Path, default=Path("episode.gif"), help="the video: .gif, or .mp4")
    parser.add_argument("--fps", type=float, default=10.0, help="frames per second of the video")
    parser.add_argument("--every", type=int, default=1, help="a frame every K steps (and the last)")
    add_config_arguments(parser)
    return parser


def main(argv: list[str] | None = None) -> Path:
    args = build_parser().parse_args(argv)
    if not (np.isfinite(args.fps) and args.fps > 0):
        raise UsageError(f"--fps: must be a finite number > 0, got {args.fps}")
    if args.every < 1:
        raise UsageError(f"--every: must be >= 1, got {args.every}")
    with blame("--out"):
        check_video_path(args.out)
    config, _ = config_from_args(args)
    with blame("--policy"):
        (spec,) = parse_specs([args.policy])
        policy = load_policies([spec], config)[spec.label]
    frames = episode_frames(config, policy, args.seed, args.every)
    write_video(args.out, frames, args.fps)
    print(f"wrote {args.out}: {len(frames)} frames of {frames[0].shape[1]} x {frames[0].shape[0]} at {args.fps:g} fps")
    return args.out


if __name__ == "__main__":
    from agents.cli import run

    run("render")
