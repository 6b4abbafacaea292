"""Train a master policy on Ray RLlib: ``coop-auv train --engine rllib``.

    coop-auv train --engine rllib --iterations 25 --out runs/rllib --num-env-runners 2

PPO on RLlib's new API stack, set up as ``coop-auv train``'s SB3 PPO (:data:`PPO`, :data:`MODEL`,
:mod:`agents.rllib.sb3_like`; docs/rllib.md), sampled from the batched core
(:class:`coop_auv_env.core.EnvCore`: every env of an env runner advances in one call).
``--learn`` chooses what is trained:

- ``master`` (default): the master policy alone, RLlib's single-agent default module
  (``default_policy``), flown by every master (parameter sharing, as SB3's training) of
  :class:`agents.rllib.vector_env.SharedMasterVectorEnv`; the slaves fly their missions, as
  ``coop-auv evaluate`` flies them. The fast path: RLlib's single-agent runner steps its
  ``--num-envs-per-env-runner`` master slots (envs times masters) as one array.
- ``all``: two RLModules, ``master`` and ``slave``, each with its own spaces; every agent acts
  with its role's module (:func:`agents.rllib.env.policy_mapping_fn`), so several masters share
  one policy and so do the slaves. A master is paid for the slaves' MHE error, a slave for its
  own error plus ``progress_weight`` times its mission progress. Sampled from
  :class:`agents.rllib.vector_env.BatchedMultiAgentEnv`; RLlib's per-agent bookkeeping bounds
  its speed (docs/rllib.md).

Sampling runs on ``--num-env-runners`` env-runner actors (0: in this process) with
``--num-envs-per-env-runner`` envs each (every env its own seed); updates on ``--num-learners``
learner actors (0: here). Ray starts locally, or joins the cluster at ``--address``.

Writes to ``--out``: ``checkpoint/`` (``Algorithm.save_to_path``; ``coop-auv evaluate
--policies rllib:OUT/checkpoint`` flies its master module) and ``run.json`` (engine, what was
learned and the master module's id, seed, budget, the PPO settings RLlib ran with (``ppo``), the
environment configuration and each iteration's mean returns per module). Ctrl-C saves both after
the last finished iteration (``"finished": false``).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import Any

import torch
from ray.rllib.algorithms.algorithm import Algorithm
from ray.rllib.algorithms.ppo import PPOConfig
from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
from ray.rllib.core.rl_module.rl_module import RLModuleSpec

from agents.config_args import CommandParser, add_config_arguments, config_from_args
from agents.rllib import init_ray
from agents.rllib.env import ROLES, CoopAUVMultiAgentEnv, policy_mapping_fn
from agents.rllib.sb3_like import SB3AdamPPOLearner, SB3InitPPOModule
from agents.rllib.vector_env import BatchedEnvRunner, MasterEnvRunner, MasterSlotsEnv
from agents.train import GAE_LAMBDA
from agents.vec_env import GAMMA

LEARN = ("master", "all")
MASTER_MODULE = {"master": "default_policy", "all": "master"}  #: the module id of the master policy
#: the sampled actions go to the env as they are: the core clips them to its [-1, 1] boxes, which
#: is what RLlib's unsquash-and-clip connector computes there, at a Python call per env or agent
#: and step (a fifth of a master runner's time)
RAW_ACTIONS = {"normalize_actions": False, "clip_actions": False}
ENVS_PER_RUNNER = {"master": 64, "all": 16}  #: default --num-envs-per-env-runner (master: slots)
#: SB3's PPO settings (``coop-auv train``'s): among them, where RLlib's defaults differ, no KL
#: penalty, SB3's clip range, the value loss unclipped (RLlib clips the squared error, at 10 by
#: default) at half weight, gradients clipped to norm 0.5
PPO = {
    "gamma": GAMMA,
    "lambda_": GAE_LAMBDA,
    "clip_param": 0.2,
    "use_kl_loss": False,
    "vf_clip_param": math.inf,
    "vf_loss_coeff": 0.5,
    "entropy_coeff": 0.0,
    "grad_clip": 0.5,
    "grad_clip_by": "global_norm",
}
#: SB3's MlpPolicy: separate 64x64 tanh actor and critic, a state-independent log-std
MODEL = DefaultModelConfig(fcnet_hiddens=[64, 64], fcnet_activation="tanh", vf_share_layers=False, free_log_std=True)
#: what run.json records of the built config (``ppo``) and of its model config
RECORDED = (*PPO, "lr", "train_batch_size_per_learner", "minibatch_size", "num_epochs", "shuffle_batch_per_epoch")
RECORDED_MODEL = ("fcnet_hiddens", "fcnet_activation", "vf_share_layers", "free_log_std")

POSITIVE = (
    "iterations",
    "train_batch_size",
    "minibatch_size",
    "num_epochs",
    "num_envs_per_env_runner",
    "torch_threads",
)


def build_parser() -> argparse.ArgumentParser:
    parser = CommandParser(prog="coop-auv train --engine rllib", description=__doc__.splitlines()[0])
    parser.add_argument(
        "--learn",
        default="master",
        choices=LEARN,
        help="master: the master policy alone (single-agent, fast); all: master and slave policies (multi-agent)",
    )
    parser.add_argument("--iterations", type=int, default=25, help="training iterations, one batch each (default 25)")
    parser.add_argument(
        "--train-batch-size",
        type=int,
        default=4096,
        help="env steps per iteration and learner (default 4096: SB3's 64 envs x 64 steps)",
    )
    parser.add_argument("--minibatch-size", type=int, default=1024, help="minibatch size (default 1024, as SB3's)")
    parser.add_argument("--num-epochs", type=int, default=10, help="passes over each batch (default 10)")
    parser.add_argument(
        "--lr", type=float, default=3e-4, help="learning rate (initial, with --lr-schedule linear; default 3e-4)"
    )
    parser.add_argument(
        "--lr-schedule",
        choices=("constant", "linear"),
        default="linear",
        help="linear (default): decays to 0 at the last iteration's env steps, as SB3's",
    )
    parser.add_argument("--num-env-runners", type=int, default=1, help="sampling actors (0: in this process)")
    parser.add_argument(
        "--num-envs-per-env-runner",
        type=int,
        default=None,
        help="envs each runner steps together; with --learn master, master slots (envs times masters: a "
        f"multiple of n_masters) (default: {ENVS_PER_RUNNER['master']}, rounded down to a multiple of n_masters, "
        f"with --learn master; {ENVS_PER_RUNNER['all']} with --learn all)",
    )
    parser.add_argument("--num-learners", type=int, default=0, help="learner actors (0: in this process)")
    parser.add_argument("--address", default=None, help="a running Ray cluster (default: start Ray locally)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("runs/rllib"))
    parser.add_argument("--torch-threads", type=int, default=1, help="torch's intra-op threads in this process")
    add_config_arguments(parser)
    return parser


def check_arguments(args: argparse.Namespace, n_masters: int = 1) -> None:
    """A ``ValueError`` naming the first out-of-range option; fills in the default envs per runner."""
    if args.num_envs_per_env_runner is None:
        default = ENVS_PER_RUNNER[args.learn]
        args.num_envs_per_env_runner = (
            max(n_masters, default - default % n_masters) if args.learn == "master" else default
        )
    for name in POSITIVE:
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')}: must be >= 1, got {getattr(args, name)}")
    for name in ("num_env_runners", "num_learners"):
        if getattr(args, name) < 0:
            raise ValueError(f"--{name.replace('_', '-')}: must be >= 0, got {getattr(args, name)}")
    if args.learn == "master" and args.num_envs_per_env_runner % n_masters:
        raise ValueError(
            f"--num-envs-per-env-runner: with --learn master, master slots: a multiple of n_masters ({n_masters}), "
            f"got {args.num_envs_per_env_runner}"
        )
    if args.minibatch_size > args.train_batch_size:
        raise ValueError(f"--minibatch-size: must be <= --train-batch-size ({args.train_batch_size})")


def build_config(args: argparse.Namespace, env_config: dict[str, Any]) -> PPOConfig:
    """The PPO configuration: the master module (``--learn master``) or both roles' modules
    (``all``), SB3's MLP policy and PPO settings (:data:`PPO`, :data:`MODEL`), one batch of
    ``--train-batch-size`` env steps per iteration, seeded envs and weights."""
    config = PPOConfig()
    if args.learn == "master":
        config = config.environment(MasterSlotsEnv, env_config=env_config, **RAW_ACTIONS).env_runners(
            env_runner_cls=MasterEnvRunner, gym_env_vectorize_mode="vector_entry_point"
        )
        modules = RLModuleSpec(module_class=SB3InitPPOModule)
    else:
        config = (
            config.environment(CoopAUVMultiAgentEnv, env_config=env_config, **RAW_ACTIONS)
            .env_runners(env_runner_cls=BatchedEnvRunner)
            .multi_agent(policies=set(ROLES), policy_mapping_fn=policy_mapping_fn)
        )
        modules = MultiRLModuleSpec(rl_module_specs={r: RLModuleSpec(module_class=SB3InitPPOModule) for r in ROLES})
    lr = args.lr
    if args.lr_schedule == "linear":  # RLlib interpolates between [env steps sampled, lr] points
        lr = [[0, args.lr], [args.iterations * args.train_batch_size * max(args.num_learners, 1), 0.0]]
    return (
        config.rl_module(rl_module_spec=modules, model_config=MODEL)
        .env_runners(num_env_runners=args.num_env_runners, num_envs_per_env_runner=args.num_envs_per_env_runner)
        .learners(num_learners=args.num_learners)
        .training(
            train_batch_size_per_learner=args.train_batch_size,
            minibatch_size=args.minibatch_size,
            num_epochs=args.num_epochs,
            lr=lr,
            learner_class=SB3AdamPPOLearner,
            **PPO,
        )
        .debugging(seed=args.seed)
    )


def module_returns(result: dict) -> dict[str, float]:
    """Mean episode return per module in an iteration's result; a module is left out before its
    first episode ends and when the iteration's value is NaN (no episode ended in the metrics
    window of the single-agent runner). RLlib's multi-agent runner reports
    it as ``module_episode_returns_mean``, its single-agent runner as ``module_episode_return_mean``."""
    runners = result.get("env_runners", {})
    returns = runners.get("module_episode_returns_mean") or runners.get("module_episode_return_mean") or {}
    return {k: float(v) for k, v in returns.items() if math.isfinite(v)}


def json_number(value: Any) -> Any:
    """``value``, with an infinite float as the string ``"inf"``: standard JSON has no infinity."""
    return str(value) if isinstance(value, float) and math.isinf(value) else value


def ppo_settings(config: PPOConfig) -> dict[str, Any]:
    """The PPO settings of a built configuration as ``run.json`` records them (``ppo``)."""
    spec = config.rl_module_spec
    specs = spec.rl_module_specs if isinstance(spec, MultiRLModuleSpec) else {MASTER_MODULE["master"]: spec}
    return {k: json_number(getattr(config, k)) for k in RECORDED} | {
        "model_config": {k: config.model_config[k] for k in RECORDED_MODEL},
        "module_classes": {m: s.module_class.__name__ for m, s in specs.items()},
        "learner_class": config.learner_class.__name__,
    }


def save(algo: Algorithm, args: argparse.Namespace, overrides: dict[str, Any], history: list[dict], steps: int) -> Path:
    """The checkpoint and ``run.json`` of the iterations in ``history``; returns the checkpoint folder."""
    checkpoint = Path(algo.save_to_path((args.out / "checkpoint").resolve()))
    run = {
        "engine": "rllib",
        "algo": "ppo",
        "learn": args.learn,
        "master_module": MASTER_MODULE[args.learn],
        "seed": args.seed,
        "iterations": args.iterations,
        "finished": len(history) == args.iterations,
        "env_steps": steps,
        "train_batch_size": args.train_batch_size,
        "ppo": ppo_settings(algo.config),
        "num_env_runners": args.num_env_runners,
        "num_envs_per_env_runner": args.num_envs_per_env_runner,
        "num_learners": args.num_learners,
        "modules": [MASTER_MODULE["master"]] if args.learn == "master" else list(ROLES),
        "preset": args.preset,
        "overrides": overrides,
        "history": history,
    }
    (args.out / "run.json").write_text(json.dumps(run, indent=2, default=str, allow_nan=False))
    return checkpoint


def train(argv: list[str] | None = None) -> Path:
    """Run the training the arguments describe; returns the checkpoint folder. On Ctrl-C, the
    checkpoint and ``run.json`` of the finished iterations are saved before re-raising."""
    args = build_parser().parse_args(argv)
    config, overrides = config_from_args(args)
    check_arguments(args, config.n_masters)
    env_config = {"preset": args.preset, **overrides}
    torch.set_num_threads(args.torch_threads)
    args.out.mkdir(parents=True, exist_ok=True)
    started = init_ray(args.address)
    try:
        algo = build_config(args, env_config).build_algo()
        history, steps = [], 0
        try:
            for i in range(args.iterations):
                start = time.perf_counter()
                result = algo.train()
                seconds = time.perf_counter() - start
                steps = int(result.get("num_env_steps_sampled_lifetime", 0))
                history.append({"iteration": i + 1, "seconds": seconds, "returns": module_returns(result)})
                returns = ", ".join(f"{k} {v:.2f}" for k, v in history[-1]["returns"].items())
                print(f"iteration {i + 1}/{args.iterations}: {seconds:.1f} s, mean episode return: {returns or '-'}")
        except KeyboardInterrupt:
            print(f"interrupted: saved {save(algo, args, overrides, history, steps)} after {len(history)} iterations")
            raise
        checkpoint = save(algo, args, overrides, history, steps)
        algo.stop()
    finally:
        if started:
            import ray

            ray.shutdown()
    return checkpoint


def main(argv: list[str] | None = None) -> None:
    print(f"saved {train(argv)}")


if __name__ == "__main__":
    main()
