"""RLlib's sampling from the batched core against SB3's, and the RLlib master against greedy.

    python benchmarks/bench_rllib.py [--runners 1 2] [--envs 64] [--steps 100] [--budget 20000]

Sampling (``Algorithm.env_runner_group``: every remote env runner samples at once, timed after a
warm-up; env steps over the wall-clock seconds) on one local Ray instance of ``--cpus`` CPUs:

- ``master``: ``coop-auv train --engine rllib --learn master``'s path, RLlib's single-agent runner
  on :class:`agents.rllib.vector_env.SharedMasterVectorEnv` (``--envs`` envs per runner);
- ``all_batched``: ``--learn all``'s path, the multi-agent runner on
  :class:`agents.rllib.vector_env.BatchedMultiAgentEnv` (``--ma-envs`` envs per runner);
- ``all_sync``: RLlib's own multi-agent runner, one :class:`agents.rllib.env.CoopAUVMultiAgentEnv`
  per env, stepped in a loop (``--ma-envs``);
- ``sb3``: SB3's PPO collecting rollouts (``collect_rollouts``, no update) on
  :class:`agents.vec_env.MasterVecEnv` of ``--envs`` envs, in this process: the same env as
  ``master``'s (every master acts with the one policy, the slaves fly their missions).

Every RLlib runner and SB3 act with a 64x64 MLP on one torch thread each. ``--budget N`` (0:
skip): ``--learn master`` on 2 runners for about ``N`` env steps, then its checkpoint and greedy
fly ``--episodes`` held-out episodes (seeds ``1000`` ...): their MHE RMSE and the paired
difference. The default budget is a smoke figure (a few minutes); whether RLlib's master matches
SB3's needs the budget SB3 trains with (``coop-auv train``'s default 1M steps).
Wall-clock figures move with the machine's other load (``load`` is the 1-minute load average
before and after). The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import tempfile
import time
from pathlib import Path

import ray
import torch
from ray.rllib.env.multi_agent_env_runner import MultiAgentEnvRunner
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import CallbackList

from agents.evaluate import evaluate, paired_difference, summarize
from agents.rllib.train import build_config, build_parser, check_arguments, train
from agents.vec_env import MasterVecEnv
from coop_auv_env.config import make_config

HELD_OUT = 1000  #: the first seed of the final comparison's episodes
PATHS = ("master", "all_batched", "all_sync")


def rllib_rate(path: str, runners: int, envs: int, steps: int, env_config: dict) -> float:
    """Env steps per second of ``runners`` remote env runners of ``path``, ``steps`` per env each."""
    options = ["--learn", "master" if path == "master" else "all", "--num-env-runners", str(runners)]
    args = build_parser().parse_args([*options, "--num-envs-per-env-runner", str(envs)])
    check_arguments(args)
    config = build_config(args, env_config)
    if path == "all_sync":
        config = config.env_runners(env_runner_cls=MultiAgentEnvRunner)
    algo = config.build_algo()
    group = algo.env_runner_group

    def sample(n: int) -> int:
        return sum(
            group.foreach_env_runner(lambda r: sum(len(e) for e in r.sample(num_timesteps=n)), local_env_runner=False)
        )

    sample(envs * 10)  # warm-up: first reset, compiled kernels loaded
    start = time.perf_counter()
    done = sample(envs * steps)
    rate = done / (time.perf_counter() - start)
    algo.stop()
    return rate


def sb3_rate(envs: int, steps: int, env_config: dict) -> float:
    """Frames per second of SB3's PPO collecting ``steps`` steps of ``envs`` envs (no update)."""
    venv = MasterVecEnv(make_config(**env_config), envs)
    model = PPO("MlpPolicy", venv, n_steps=steps, batch_size=envs * steps, device="cpu", seed=0)
    _, callback = model._setup_learn(envs * steps, CallbackList([]))
    model.collect_rollouts(venv, callback, model.rollout_buffer, n_rollout_steps=5)  # warm-up
    start = time.perf_counter()
    model.collect_rollouts(venv, callback, model.rollout_buffer, n_rollout_steps=steps)
    return envs * steps / (time.perf_counter() - start)


def learned_against_greedy(budget: int, episodes: int, env_config: dict, out: Path) -> dict:
    """``--learn master`` on 2 runners for about ``budget`` env steps, then against greedy."""
    iterations = max(1, round(budget / build_parser().get_default("train_batch_size")))
    argv = ["--iterations", str(iterations)]
    argv += ["--num-env-runners", "2", "--out", str(out), "--seed", "0"]
    argv += [a for k, v in env_config.items() if k != "preset" for a in ("--set", f"{k}={v}")]
    start = time.perf_counter()
    checkpoint = train(argv)
    seconds = time.perf_counter() - start
    spec = f"rllib:{checkpoint}"
    final = evaluate(make_config(**env_config), ["greedy", spec], episodes, HELD_OUT)
    diff, ci = paired_difference(final[spec], final["greedy"])
    run = json.loads((out / "run.json").read_text())
    return {
        "env_steps": run["env_steps"],
        "train_seconds": seconds,
        "episodes": episodes,
        "greedy_mhe_rmse": summarize(final["greedy"])["mhe_rmse"],
        "rllib_mhe_rmse": summarize(final[spec])["mhe_rmse"],
        "paired": diff,
        "paired_ci": ci,
    }


def commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    except OSError:
        return "unknown"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runners", type=int, nargs="+", default=[1, 2], help="env-runner counts to time")
    parser.add_argument("--envs", type=int, default=64, help="envs per runner: master path and SB3")
    parser.add_argument("--ma-envs", type=int, default=16, help="envs per runner: the multi-agent paths")
    parser.add_argument("--steps", type=int, default=100, help="timed steps per env (the multi-agent paths: half)")
    parser.add_argument("--paths", nargs="+", default=list(PATHS), choices=PATHS)
    parser.add_argument("--budget", type=int, default=20000, help="env steps of the learning run (0: skip)")
    parser.add_argument("--episodes", type=int, default=20, help="held-out episodes against greedy")
    parser.add_argument("--cpus", type=int, default=2, help="CPUs of the local Ray instance")
    parser.add_argument("--preset", default="realistic", choices=["realistic", "paper"])
    args = parser.parse_args()
    env_config = {"preset": args.preset}
    torch.set_num_threads(1)
    load = [os.getloadavg()[0]]
    ray.init(address="local", num_cpus=args.cpus, include_dashboard=False, log_to_driver=False)
    sampling: dict[str, dict[str, float]] = {}
    for path in args.paths:
        envs, steps = (args.envs, args.steps) if path == "master" else (args.ma_envs, max(1, args.steps // 2))
        sampling[path] = {str(n): rllib_rate(path, n, envs, steps, env_config) for n in args.runners}
        rates = ", ".join(f"{n} runners {r:.0f}" for n, r in sampling[path].items())
        print(f"{path} ({envs} envs per runner): {rates} env-steps/s")
    sb3 = sb3_rate(args.envs, args.steps, env_config)
    print(f"sb3 ({args.envs} envs, one process): {sb3:.0f} frames/s collecting rollouts")
    result = {
        "commit": commit(),
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "cpus": os.cpu_count(),
        "envs": args.envs,
        "ma_envs": args.ma_envs,
        "sampling_env_steps_per_s": sampling,
        "sb3_frames_per_s": sb3,
    }
    if args.budget:
        with tempfile.TemporaryDirectory() as scratch:
            learned = learned_against_greedy(args.budget, args.episodes, env_config, Path(scratch))
        result["learned"] = learned
        print(
            f"rllib master after {learned['env_steps']} env steps ({learned['train_seconds']:.0f} s): MHE RMSE "
            f"{learned['rllib_mhe_rmse']:.2f} m vs greedy {learned['greedy_mhe_rmse']:.2f} m, paired "
            f"{learned['paired']:+.2f} +- {learned['paired_ci']:.2f} m over {args.episodes} episodes"
        )
    ray.shutdown()
    load.append(os.getloadavg()[0])
    result["load"] = load
    print(json.dumps(result))


if __name__ == "__main__":
    main()
