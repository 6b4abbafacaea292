"""Train a master path policy with Stable-Baselines3: ``coop-auv train`` / ``python -m agents.train``.

    coop-auv train --algo ppo --timesteps 1000000 --n-envs 64 --seed 0 --out runs/ppo

Writes to ``--out``: ``model.zip`` and ``run.json`` (algorithm, seed, budget and the environment
configuration, so evaluation rebuilds the same env), ``checkpoints/`` every ``--checkpoint-freq``
steps, ``eval/`` (the evaluation callback's log and ``best_model.zip``), and TensorBoard logs in
``tb/``, the training episodes' returns (``train_episodes.csv``), the evaluations' mean MHE RMSE
(``eval/mhe_error.csv``) and their plot, ``learning_curves.png`` (:mod:`agents.curves`).
``--algo recurrentppo``: sb3-contrib's PPO with an LSTM policy (``--lstm-hidden`` units).
``--residual NAME``: the policy learns corrections to a scripted master's actions (:mod:`agents.residual`);
by default to ``circle``'s (the best recipe measured), ``--residual none`` for a plain policy.
``--resume CHECKPOINT.zip`` trains ``--timesteps`` more from a checkpoint.

Ctrl-C saves a checkpoint (``checkpoints/model_<steps>_steps.zip``) and ``run.json``
(``"finished": false``); the same command with a bare ``--resume`` continues it from its latest
checkpoint up to the ``--timesteps`` it set out to train (its learning-rate schedule too).

``--engine rllib`` trains the master policy (or master and slave policies) on Ray RLlib instead
(the ``rllib`` extra; options: ``coop-auv train --engine rllib --help``, code:
:mod:`agents.rllib.train`).
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
import time
from pathlib import Path
from typing import Any

import torch
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback
from stable_baselines3.common.vec_env import VecEnv, VecFrameStack, VecMonitor

from agents.config_args import CommandParser, UsageError, add_config_arguments, blame, config_from_args
from agents.curves import EpisodeLog, MheEvalCallback, plot_learning_curves
from agents.extractors import sets_policy_kwargs
from agents.journal import plain
from agents.policies import SCRIPTED
from agents.residual import base_policy
from agents.sb3_policy import ALGORITHMS, run_record
from agents.slots import MAX_SLAVES
from agents.vec_env import GAMMA, MasterVecEnv, MixedMasterVecEnv, count_configs
from coop_auv_env.config import PATTERNS, EnvConfig

RESIDUAL = "circle"  #: the default ``--residual``: the recipe measured best (docs: Results)
PLAIN = "none"  #: ``--residual none``: the policy's actions are flown as they are
RESIDUAL_LOG_STD = -1.0  #: the default ``--log-std-init`` of an on-policy residual policy
CONTINUE = "continue"  #: ``--resume`` without a path (or this word): continue the interrupted run in ``--out``
CHECKPOINT = re.compile(r"model_(\d+)_steps\.zip")  #: CheckpointCallback's file names
POSITIVE = (
    "timesteps",
    "n_envs",
    "n_steps",
    "batch_size",
    "frame_stack",
    "torch_threads",
    "eval_episodes",
    "max_slaves",
    "lstm_hidden",
    "n_epochs",
)
EVAL_SEED = 10_000  #: the evaluation callback's episodes: seeds EVAL_SEED + --seed + e (one master)
GAE_LAMBDA = 0.95  #: the default ``--gae-lambda`` (SB3's)
HYPERPARAMETERS = (  #: the training options ``run.json`` records
    "n_steps",
    "n_epochs",
    "batch_size",
    "lr",
    "lr_schedule",
    "gamma",
    "gae_lambda",
    "shaping",
    "log_std_init",
)
ON_POLICY = ("ppo", "recurrentppo")  #: the algorithms with rollouts of --n-steps


def add_engine_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--engine",
        default="sb3",
        choices=["sb3", "rllib"],
        help="rllib: train on Ray RLlib (see coop-auv train --engine rllib --help)",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = CommandParser(prog="coop-auv train", description=__doc__.splitlines()[0])
    add_engine_argument(parser)
    parser.add_argument("--algo", default="ppo", choices=sorted(ALGORITHMS))
    parser.add_argument("--timesteps", type=int, default=1_000_000, help="environment steps (all envs together)")
    parser.add_argument("--n-envs", type=int, default=64, help="envs stepped together (per master)")
    parser.add_argument("--n-steps", type=int, default=64, help="PPO: steps per env in each rollout")
    parser.add_argument("--batch-size", type=int, default=1024, help="minibatch size")
    parser.add_argument("--n-epochs", type=int, default=10, help="PPO: passes over each rollout")
    parser.add_argument(
        "--gamma",
        type=float,
        default=GAMMA,
        help="the discount of the algorithm and of --shaping's potential, in (0, 1) (an episode is 200 steps)",
    )
    parser.add_argument(
        "--gae-lambda",
        type=float,
        default=GAE_LAMBDA,
        help="PPO: the generalized advantage estimation's lambda, in [0, 1] (1: Monte Carlo returns)",
    )
    parser.add_argument(
        "--frame-stack", type=int, default=1, help="the policy sees its last K observations (SB3's VecFrameStack)"
    )
    parser.add_argument(
        "--policy",
        default="mlp",
        choices=("mlp", "sets"),
        help="sets: deep sets over the slaves' observations padded to --max-slaves slots (flies any number up to it)",
    )
    parser.add_argument("--max-slaves", type=int, default=MAX_SLAVES, help="--policy sets: slave slots")
    parser.add_argument(
        "--slave-counts",
        metavar="S,S,...",
        help="train on envs of these numbers of slaves (--policy sets; default: the config's n_slaves)",
    )
    parser.add_argument(
        "--master-counts",
        metavar="M,M,...",
        help="and of masters (default: the config's n_masters); --n-envs is split evenly over the combinations",
    )
    parser.add_argument(
        "--patterns",
        metavar="P,P,...",
        help=f"and of slave mission patterns, of {', '.join(PATTERNS)} (default: the config's pattern)",
    )
    parser.add_argument(
        "--shaping",
        type=float,
        default=0.0,
        metavar="W",
        help="reward per nat of position information the slaves' MHE gained in a step, potential-based "
        "(the optimal policies stay those of the unshaped reward); the evaluations stay unshaped",
    )
    parser.add_argument(
        "--residual",
        type=str.strip,
        default=RESIDUAL,
        metavar="NAME",
        help="learn corrections to the scripted master NAME's actions (residual policy learning; "
        f"NAME one of {', '.join(sorted(SCRIPTED))}, with parameters as NAME:KEY=VALUE..., e.g. circle:radius=200): "
        f"a policy of zero corrections flies NAME; evaluation applies them the same way (default: {RESIDUAL}; "
        f"{PLAIN}: a plain policy, its actions flown as they are)",
    )
    parser.add_argument(
        "--log-std-init",
        type=float,
        metavar="L",
        help=f"the policy's initial log standard deviation of its actions (default: {RESIDUAL_LOG_STD:g} for "
        "ppo and recurrentppo with a --residual base, exploring near its path; else SB3's 0, a standard "
        "deviation of 1, the whole action range)",
    )
    parser.add_argument("--lstm-hidden", type=int, default=64, help="recurrentppo: the LSTM's hidden units")
    parser.add_argument("--lr", type=float, default=3e-4, help="learning rate (initial, with --lr-schedule linear)")
    parser.add_argument(
        "--lr-schedule", choices=("constant", "linear"), default="linear", help="linear: decays to 0 at the end"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("runs/ppo"))
    parser.add_argument(
        "--resume",
        nargs="?",
        const=CONTINUE,
        default=None,
        metavar="CHECKPOINT.zip",
        help="train --timesteps more from a checkpoint; alone: continue the interrupted run in --out",
    )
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


def master_envs(
    parts: list[tuple[EnvConfig, int]],
    frame_stack: int,
    max_slaves: int | None = None,
    shaping: float = 0.0,
    residual: str | None = None,
    gamma: float = GAMMA,
) -> VecEnv:
    """Batched master envs of ``parts`` (``(config, n_envs)`` pairs; observations padded to
    ``max_slaves`` slots unless ``None``; rewards shaped by ``shaping`` for the discount ``gamma``,
    actions corrections to the scripted ``residual``'s: :class:`agents.vec_env.MasterBatch`), their
    last ``frame_stack`` observations stacked, monitored."""
    if len(parts) == 1:
        env = MasterVecEnv(*parts[0], max_slaves, shaping, gamma, residual)
    else:
        env = MixedMasterVecEnv(parts, max_slaves, shaping, gamma, residual)
    return VecMonitor(VecFrameStack(env, frame_stack) if frame_stack > 1 else env)


def parse_counts(args: argparse.Namespace, name: str, own: int) -> list[int]:
    """The vehicle counts of ``--<name>`` (``"1,3,6"``, repeats dropped), ``[own]`` if not given."""
    text = getattr(args, name)
    if text is None:
        return [own]
    flag = f"--{name.replace('_', '-')}"
    try:
        counts = list(dict.fromkeys(int(t) for t in text.split(",")))
    except ValueError:
        raise UsageError(f"{flag}: expected integers >= 1 separated by commas (e.g. 1,3,6), got {text!r}") from None
    if min(counts) < 1:
        raise UsageError(f"{flag}: counts must be >= 1, got {min(counts)}")
    return counts


def parse_patterns(args: argparse.Namespace, own: str) -> list[str]:
    if args.patterns is None:
        return [own]
    patterns = list(dict.fromkeys(args.patterns.split(",")))
    if unknown := [p for p in patterns if p not in PATTERNS]:
        raise UsageError(f"--patterns: must be among {', '.join(PATTERNS)} separated by commas, got {unknown[0]!r}")
    return patterns


def check_counts(args: argparse.Namespace, config: EnvConfig) -> None:
    """:class:`UsageError` unless the policy can fly every slave count trained and evaluated on."""
    if args.policy == "mlp" and args.slave_counts != [config.n_slaves]:
        raise UsageError(
            f"--slave-counts: an mlp policy flies only the config's n_slaves = {config.n_slaves} "
            f"(its input size depends on it), got {args.slave_counts}; use --policy sets"
        )
    if args.policy == "sets" and config.n_slaves > args.max_slaves:
        raise UsageError(f"--max-slaves: must be >= the config's n_slaves {config.n_slaves}, got {args.max_slaves}")
    if args.policy == "sets" and max(args.slave_counts) > args.max_slaves:
        raise UsageError(f"--slave-counts: must be in 1..{args.max_slaves} (--max-slaves), got {args.slave_counts}")


def training_parts(args: argparse.Namespace, overrides: dict[str, Any]) -> list[tuple[EnvConfig, int]]:
    """``(config, n_envs)`` per combination of the vehicle counts and mission patterns, ``--n-envs``
    split evenly."""
    with blame("--slave-counts/--master-counts"):
        configs = count_configs(args.preset, overrides, args.slave_counts, args.master_counts, args.patterns)
    share, extra = divmod(args.n_envs, len(configs))
    if share == 0:
        raise UsageError(
            f"--n-envs: must be >= the {len(configs)} combinations of vehicle counts and patterns, got {args.n_envs}"
        )
    return [(config, share + (k < extra)) for k, config in enumerate(configs)]


def make_model(args: argparse.Namespace, env: VecEnv, checkpoint: Path | None) -> BaseAlgorithm:
    algo = ALGORITHMS[args.algo]
    if checkpoint is not None:
        model = algo.load(checkpoint, env=env, tensorboard_log=str(args.out / "tb"))
        model.set_random_seed(args.seed)  # seeds torch, numpy and the envs' next episodes
        return model
    # SB3 calls a schedule with the fraction of training left, 1 -> 0
    rate = args.lr if args.lr_schedule == "constant" else (lambda remaining: args.lr * remaining)
    options = {"learning_rate": rate, "batch_size": args.batch_size}
    if args.algo in ON_POLICY:  # shorter rollouts than the default 2048 so several updates fit a small budget
        options |= {
            "n_steps": args.n_steps,
            "n_epochs": args.n_epochs,
            "gae_lambda": args.gae_lambda,
            "gamma": args.gamma,
        }
    policy, kwargs = "MlpPolicy", {}
    if args.algo == "recurrentppo":
        policy, kwargs = "MlpLstmPolicy", {"lstm_hidden_size": args.lstm_hidden}
    if args.policy == "sets":
        kwargs |= sets_policy_kwargs(args.max_slaves)
    if args.log_std_init is not None:
        kwargs["log_std_init"] = args.log_std_init
    if kwargs:
        options["policy_kwargs"] = kwargs
    return algo(policy, env, seed=args.seed, tensorboard_log=str(args.out / "tb"), verbose=0, **options)


def make_callbacks(
    args: argparse.Namespace, env: VecEnv, eval_env: VecEnv, until: int | None = None, start: float | None = None
) -> list[BaseCallback]:
    """Checkpoints every ``--checkpoint-freq`` steps, evaluations every ``--eval-freq`` (their times
    from ``start``, ``time.perf_counter()`` when the command started), the training episodes' log;
    resumed from ``until`` steps, the logs keep their entries up to there."""
    per_env = max(env.num_envs, 1)
    return [
        CheckpointCallback(max(args.checkpoint_freq // per_env, 1), str(args.out / "checkpoints"), "model"),
        MheEvalCallback(
            eval_env,
            args.out,
            EVAL_SEED + args.seed,  # evaluation episodes apart from the training seeds
            until,
            start,
            n_eval_episodes=eval_env.num_envs,  # every master's episode of every env
            eval_freq=max(args.eval_freq // per_env, 1),
            best_model_save_path=str(args.out / "eval"),
            deterministic=True,
        ),
        EpisodeLog(args.out, until),
    ]


def settings(args: argparse.Namespace, overrides: dict[str, Any]) -> dict[str, Any]:
    """What ``run.json`` records of the options (a continued run must give the same)."""
    return {
        "algo": args.algo,
        "seed": args.seed,
        "n_envs": args.n_envs,
        "frame_stack": args.frame_stack,
        "residual": args.residual,
        **{k: getattr(args, k) for k in ("policy", "max_slaves", "slave_counts", "master_counts", "patterns")},
        "hyperparameters": {k: getattr(args, k) for k in HYPERPARAMETERS}
        | ({"lstm_hidden": args.lstm_hidden} if args.algo == "recurrentppo" else {}),
        "preset": args.preset,
        "overrides": overrides,
    }


def latest_checkpoint(folder: Path) -> Path:
    """The checkpoint of ``folder`` with the most steps; :class:`UsageError` if there is none."""
    found = {p: int(m.group(1)) for p in folder.glob("model_*_steps.zip") if (m := CHECKPOINT.fullmatch(p.name))}
    if not found:
        raise UsageError(f"--resume: no checkpoint (model_<steps>_steps.zip) in {folder}")
    return max(found, key=found.get)


def resume_point(args: argparse.Namespace, overrides: dict[str, Any]) -> tuple[Path | None, int | None]:
    """The checkpoint to start from (``None``: a new model) and the run's total steps (``None``:
    the checkpoint's plus ``--timesteps``)."""
    if args.resume is None:
        return None, args.timesteps
    if args.resume != CONTINUE:
        if not Path(args.resume).is_file():
            raise UsageError(f"--resume: no checkpoint file at {args.resume}")
        run = run_record(Path(args.resume))
        trained = run.get("algo", args.algo)
        if trained != args.algo:
            raise UsageError(f"--resume: {args.resume} was trained with --algo {trained}; give --algo {trained}")
        base = run.get("residual") if run else args.residual  # runs before --residual: plain
        if base != args.residual:
            shown = PLAIN if base is None else base
            raise UsageError(f"--resume: {args.resume} was trained with --residual {shown}; give --residual {shown}")
        return Path(args.resume), None
    record = args.out / "run.json"
    if not record.is_file():
        raise UsageError(f"--resume: no run to continue in {args.out} (no run.json); give a checkpoint .zip")
    run = json.loads(record.read_text())
    if run.get("finished", True):
        raise UsageError(f"--resume: the run in {args.out} finished; --resume CHECKPOINT.zip trains on from one")
    given = plain(settings(args, overrides))
    changed = sorted(k for k in given if run.get(k) != given[k])
    if changed:
        raise UsageError(f"--resume: {record} was trained with other {', '.join(changed)}; give the run's options")
    return latest_checkpoint(args.out / "checkpoints"), int(run["target_timesteps"])


def save_run(args: argparse.Namespace, overrides: dict[str, Any], model: BaseAlgorithm, target: int) -> None:
    """``run.json``: the settings, the steps trained and the total aimed at, and whether it is reached."""
    done = int(model.num_timesteps)
    run = settings(args, overrides) | {"timesteps": done, "target_timesteps": target, "finished": done >= target}
    (args.out / "run.json").write_text(json.dumps(run, indent=2, default=str))


def learn(
    args: argparse.Namespace,
    overrides: dict[str, Any],
    model: BaseAlgorithm,
    target: int,
    callbacks: list[BaseCallback],
) -> None:
    """Train up to ``target`` steps; on Ctrl-C save a checkpoint and ``run.json`` first, then re-raise.
    Either way, draw the learning curves."""
    try:
        model.learn(
            total_timesteps=target - model.num_timesteps,
            callback=callbacks,
            progress_bar=not args.no_progress,
            reset_num_timesteps=args.resume is None,
            tb_log_name=args.algo,
        )
    except KeyboardInterrupt:
        checkpoint = args.out / "checkpoints" / f"model_{model.num_timesteps}_steps.zip"
        model.save(checkpoint)
        save_run(args, overrides, model, target)
        print(f"interrupted at {model.num_timesteps} steps: saved {checkpoint} and run.json", file=sys.stderr)
        print("the same command with --resume continues the run", file=sys.stderr)
        raise
    finally:
        plot_learning_curves(args.out)


def train(argv: list[str] | None = None) -> Path:
    """Run the training the arguments describe; returns the saved model's path (with
    ``--engine rllib``: the checkpoint folder)."""
    start = time.perf_counter()
    engine = CommandParser(add_help=False)
    add_engine_argument(engine)
    chosen, rest = engine.parse_known_args(argv)
    if chosen.engine == "rllib":
        from agents.rllib.train import train as train_rllib  # Ray only for this engine

        return train_rllib(rest)
    args = build_parser().parse_args(argv)
    config, overrides = config_from_args(args)
    for name in POSITIVE:
        if getattr(args, name) < 1:
            raise UsageError(f"--{name.replace('_', '-')}: must be >= 1, got {getattr(args, name)}")
    if not 0 < args.gamma < 1:
        raise UsageError(f"--gamma: must be in (0, 1), got {args.gamma}")
    if not 0 <= args.gae_lambda <= 1:
        raise UsageError(f"--gae-lambda: must be in [0, 1], got {args.gae_lambda}")
    if not (math.isfinite(args.shaping) and args.shaping >= 0):
        raise UsageError(f"--shaping: must be a finite number >= 0, got {args.shaping}")
    if args.log_std_init is not None and not -10 <= args.log_std_init <= 2:
        raise UsageError(f"--log-std-init: must be in [-10, 2], got {args.log_std_init}")
    args.residual = None if args.residual == PLAIN else args.residual
    if args.residual is not None:
        with blame("--residual"):
            base_policy(args.residual, config)  # checked before any env is built
    if args.log_std_init is None and args.residual is not None and args.algo in ON_POLICY:
        args.log_std_init = RESIDUAL_LOG_STD
    args.slave_counts = parse_counts(args, "slave_counts", config.n_slaves)
    args.master_counts = parse_counts(args, "master_counts", config.n_masters)
    args.patterns = parse_patterns(args, config.mission.pattern)
    check_counts(args, config)
    parts = training_parts(args, overrides)
    checkpoint, target = resume_point(args, overrides)
    torch.set_num_threads(args.torch_threads)
    args.out.mkdir(parents=True, exist_ok=True)
    slots = args.max_slaves if args.policy == "sets" else None
    env = master_envs(parts, args.frame_stack, slots, args.shaping, args.residual, args.gamma)
    eval_env = master_envs(  # an episode per env and master
        [(config, args.eval_episodes)], args.frame_stack, slots, residual=args.residual
    )
    try:
        model = make_model(args, env, checkpoint)
        target = model.num_timesteps + args.timesteps if target is None else target
        if target <= model.num_timesteps:
            raise UsageError(f"--resume: {checkpoint} has {model.num_timesteps} >= the run's {target} steps")
        until = model.num_timesteps if checkpoint is not None else None
        learn(args, overrides, model, target, make_callbacks(args, env, eval_env, until, start))
    finally:
        env.close()
        eval_env.close()
    path = args.out / "model.zip"
    model.save(path)
    save_run(args, overrides, model, target)
    return path


def main(argv: list[str] | None = None) -> None:
    print(f"saved {train(argv)}")


if __name__ == "__main__":
    from agents.cli import run

    run("train")
