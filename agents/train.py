"""Train a master path policy with Stable-Baselines3: ``coop-auv train`` / ``python -m agents.train``.

    coop-auv train --algo ppo --timesteps 1000000 --n-envs 16 --seed 0 --out runs/ppo

Writes to ``--out``: ``model.zip`` and ``run.json`` (algorithm, seed, budget and the environment
configuration, so evaluation rebuilds the same env), ``checkpoints/`` every ``--checkpoint-freq``
steps, ``eval/`` (the evaluation callback's log and ``best_model.zip``), and TensorBoard logs in
``tb/``. ``--resume CHECKPOINT.zip`` continues a run from a checkpoint.

``--engine rllib`` trains master and slave policies on Ray RLlib instead (the ``rllib`` extra;
options: ``coop-auv train --engine rllib --help``, code: :mod:`agents.rllib.train`).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
from stable_baselines3.common.callbacks import CheckpointCallback, EvalCallback
from stable_baselines3.common.vec_env import VecEnv, VecFrameStack, VecMonitor

from agents.config_args import add_config_arguments, config_from_args
from agents.sb3_policy import ALGORITHMS
from agents.vec_env import MasterVecEnv


def add_engine_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--engine",
        default="sb3",
        choices=["sb3", "rllib"],
        help="rllib: master and slave policies on Ray RLlib (see coop-auv train --engine rllib --help)",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="coop-auv train", description=__doc__.splitlines()[0])
    add_engine_argument(parser)
    parser.add_argument("--algo", default="ppo", choices=sorted(ALGORITHMS))
    parser.add_argument("--timesteps", type=int, default=1_000_000, help="environment steps (all envs together)")
    parser.add_argument("--n-envs", type=int, default=16, help="envs stepped together (per master)")
    parser.add_argument("--n-steps", type=int, default=128, help="PPO: steps per env in each rollout")
    parser.add_argument("--batch-size", type=int, default=256, help="minibatch size")
    parser.add_argument(
        "--frame-stack", type=int, default=1, help="the policy sees its last K observations (SB3's VecFrameStack)"
    )
    parser.add_argument("--lr", type=float, default=3e-4, help="learning rate (initial, with --lr-schedule linear)")
    parser.add_argument(
        "--lr-schedule", choices=("constant", "linear"), default="linear", help="linear: decays to 0 at the end"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("runs/ppo"))
    parser.add_argument("--resume", type=Path, default=None, help="a checkpoint .zip to continue from")
    parser.add_argument("--checkpoint-freq", type=int, default=25_000, help="steps between checkpoints")
    parser.add_argument("--eval-freq", type=int, default=25_000, help="steps between evaluations")
    parser.add_argument("--eval-episodes", type=int, default=4)
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument(
        "--torch-threads",
        type=int,
        default=1,
        help="torch's intra-op threads (1: a small MLP gains nothing from more, and they wait on shared cores)",
    )
    add_config_arguments(parser)
    return parser


def master_envs(config, n_envs: int, frame_stack: int) -> VecEnv:
    """``n_envs`` batched master envs, their last ``frame_stack`` observations stacked, monitored."""
    env = MasterVecEnv(config, n_envs)
    return VecMonitor(VecFrameStack(env, frame_stack) if frame_stack > 1 else env)


def make_model(args: argparse.Namespace, env: VecEnv):
    algo = ALGORITHMS[args.algo]
    if args.resume is not None:
        model = algo.load(args.resume, env=env, tensorboard_log=str(args.out / "tb"))
        model.set_random_seed(args.seed)  # seeds torch, numpy and the envs' next episodes
        return model
    # SB3 calls a schedule with the fraction of training left, 1 -> 0
    rate = args.lr if args.lr_schedule == "constant" else (lambda remaining: args.lr * remaining)
    options = {"learning_rate": rate, "batch_size": args.batch_size}
    if args.algo == "ppo":  # shorter rollouts than the default 2048 so several updates fit a small budget
        options |= {"n_steps": args.n_steps, "gae_lambda": 0.95, "gamma": 0.99}
    return algo("MlpPolicy", env, seed=args.seed, tensorboard_log=str(args.out / "tb"), verbose=0, **options)


def train(argv: list[str] | None = None) -> Path:
    """Run the training the arguments describe; returns the saved model's path (with
    ``--engine rllib``: the checkpoint folder)."""
    engine = argparse.ArgumentParser(add_help=False)
    add_engine_argument(engine)
    chosen, rest = engine.parse_known_args(argv)
    if chosen.engine == "rllib":
        from agents.rllib.train import train as train_rllib  # Ray only for this engine

        return train_rllib(rest)
    args = build_parser().parse_args(argv)
    config, overrides = config_from_args(args)
    for name in ("timesteps", "n_envs", "n_steps", "batch_size", "frame_stack", "torch_threads", "eval_episodes"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')}: must be >= 1, got {getattr(args, name)}")
    torch.set_num_threads(args.torch_threads)
    args.out.mkdir(parents=True, exist_ok=True)
    env = master_envs(config, args.n_envs, args.frame_stack)
    eval_env = master_envs(config, args.eval_episodes, args.frame_stack)  # one evaluation episode per env and master
    eval_env.seed(10_000 + args.seed)  # evaluation episodes apart from the training seeds
    per_env = max(env.num_envs, 1)
    callbacks = [
        CheckpointCallback(max(args.checkpoint_freq // per_env, 1), str(args.out / "checkpoints"), "model"),
        EvalCallback(
            eval_env,
            n_eval_episodes=eval_env.num_envs,  # every master's episode of every env
            eval_freq=max(args.eval_freq // per_env, 1),
            best_model_save_path=str(args.out / "eval"),
            log_path=str(args.out / "eval"),
            deterministic=True,
        ),
    ]
    model = make_model(args, env)
    model.learn(
        total_timesteps=args.timesteps,
        callback=callbacks,
        progress_bar=not args.no_progress,
        reset_num_timesteps=args.resume is None,
        tb_log_name=args.algo,
    )
    path = args.out / "model.zip"
    model.save(path)
    run = {
        "algo": args.algo,
        "seed": args.seed,
        "timesteps": int(model.num_timesteps),
        "n_envs": args.n_envs,
        "frame_stack": args.frame_stack,
        "hyperparameters": {k: getattr(args, k) for k in ("n_steps", "batch_size", "lr", "lr_schedule")},
        "preset": args.preset,
        "overrides": overrides,
    }
    (args.out / "run.json").write_text(json.dumps(run, indent=2, default=str))
    env.close()
    eval_env.close()
    return path


def main(argv: list[str] | None = None) -> None:
    print(f"saved {train(argv)}")


if __name__ == "__main__":
    main()
