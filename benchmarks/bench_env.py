"""Env-steps/s of coop_auv_v0 single and vectorized, MPE2 as the common reference, and PPO's fps.

    pip install -e ".[bench]"    # MPE2, the reference
    python benchmarks/bench_env.py [--seconds 3] [--ppo-steps 8192]

Realistic preset, 3 slaves, an MHE solve per slave every step (fast backend), zero-mean random
master actions. Measured side by side in one run:

- the single PettingZoo ``parallel_env`` and ``MasterVecEnv`` at B = 16, 64, 256, with the
  estimators on and off (off: dead reckoning only, so the difference is the cost of the EKF and
  MHE); PettingZoo MPE2 ``simple_spread`` with 4 agents;
- SB3 PPO training frames/s with the same hyper-parameters and number of envs (16, the training
  default, 64 and 256; rollouts of 2048 frames) on the native ``MasterVecEnv``, on SB3's
  ``DummyVecEnv`` over single ``MasterEnv``s, and on a zero-cost VecEnv of the same spaces
  (PPO's own ceiling on this machine);
- the resident memory before and after 10^5 env-steps of the vectorized env.

Torch runs one intra-op thread, as ``coop-auv train`` does by default. Every rate is the best of
three timed rounds (PPO's three envs interleaved round by round). The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import resource
import time

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from agents.master_env import MasterEnv
from agents.vec_env import MasterVecEnv
from coop_auv_env import coop_auv_v0, make_config
from coop_auv_env.pipeline import SlavePipeline

BATCHES = (16, 64, 256)
PPO_ENVS = (16, 64, 256)  #: 16: ``coop-auv train``'s default
ROLLOUT = 2048  #: frames per PPO rollout (n_steps = ROLLOUT / envs), as the training default
PPO_OPTIONS = {"batch_size": 256, "n_epochs": 10, "gamma": 0.99, "gae_lambda": 0.95}


class DeadReckoningOnly(SlavePipeline):
    """The slaves' pipeline with the EKF and MHE switched off: only dead reckoning runs."""

    def step(self, motion, ranges, navigation_sigma=None):
        self.filters["dr"].step(motion)
        return self.estimates()


def estimators_off(core) -> None:
    """Swap ``core``'s pipeline for dead reckoning only (before its first reset)."""
    core.pipeline = DeadReckoningOnly(core.config)


def best_rate(run, steps_per_call: int, seconds: float, rounds: int = 3) -> float:
    """Best of ``rounds`` rates (steps/s) of calling ``run`` repeatedly for about ``seconds``."""
    best = 0.0
    for _ in range(rounds):
        calls, start = 0, time.perf_counter()
        while (elapsed := time.perf_counter() - start) < seconds:
            run()
            calls += 1
        best = max(best, calls * steps_per_call / elapsed)
    return best


def single_env_rate(estimate: bool, seconds: float) -> float:
    env = coop_auv_v0.parallel_env()
    if not estimate:
        estimators_off(env.unwrapped.core)
    env.reset(seed=0)
    rng = np.random.default_rng(0)

    def run() -> None:
        if not env.agents:
            env.reset()
        env.step({"master_0": rng.uniform(-1, 1, 2)})

    return best_rate(run, 1, seconds)


def vec_env(batch: int, estimate: bool = True) -> MasterVecEnv:
    vec = MasterVecEnv(make_config(), batch)
    if not estimate:
        estimators_off(vec.core)
    vec.seed(0)
    vec.reset()
    return vec


def vec_env_rate(batch: int, estimate: bool, seconds: float) -> float:
    vec, rng = vec_env(batch, estimate), np.random.default_rng(0)
    return best_rate(lambda: vec.step(rng.uniform(-1, 1, (batch, 2))), batch, seconds)


def mpe2_rate(seconds: float) -> float:
    from mpe2 import simple_spread_v3

    env = simple_spread_v3.parallel_env(N=4)
    env.reset(seed=0)

    def run() -> None:
        if not env.agents:
            env.reset()
        env.step({agent: env.action_space(agent).sample() for agent in env.agents})

    return best_rate(run, 1, seconds)


class ZeroVecEnv(VecEnv):
    """A VecEnv of the master's spaces that costs nothing: zero observations and rewards, an
    episode end every ``max_cycles`` steps."""

    def __init__(self, template: VecEnv, max_cycles: int) -> None:
        super().__init__(template.num_envs, template.observation_space, template.action_space)
        self.max_cycles, self.steps = max_cycles, 0
        self.obs = np.zeros((self.num_envs, *self.observation_space.shape), np.float32)

    def reset(self):
        self.steps = 0
        return self.obs

    def step_async(self, actions) -> None:
        self.steps += 1

    def step_wait(self):
        done = self.steps >= self.max_cycles
        if done:
            self.steps = 0
        infos = [{"terminal_observation": self.obs[0]} if done else {} for _ in range(self.num_envs)]
        return self.obs, np.zeros(self.num_envs, np.float32), np.full(self.num_envs, done), infos

    def close(self) -> None:
        pass

    def get_attr(self, attr_name, indices=None):
        return [getattr(self, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name, value, indices=None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name, *args, indices=None, **kwargs):
        raise NotImplementedError

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False for _ in self._get_indices(indices)]


def ppo_model(env: VecEnv) -> PPO:
    """PPO on ``env`` with the benchmark's hyper-parameters, after one rollout of warm-up."""
    model = PPO("MlpPolicy", env, seed=0, verbose=0, n_steps=ROLLOUT // env.num_envs, **PPO_OPTIONS)
    model.learn(ROLLOUT)
    return model


def ppo_rates(n_envs: int, timesteps: int, rounds: int = 3) -> dict[str, float]:
    """PPO's frames/s with ``n_envs`` envs: native vectorized, ``DummyVecEnv``, zero-cost ceiling.

    Each is the best of ``rounds`` timed ``learn(timesteps)``, the three interleaved round by
    round, so that a slow spell of a shared machine does not fall on one of them only.
    """
    config = make_config()
    native = MasterVecEnv(config, n_envs)
    models = {
        "vec": ppo_model(native),
        "dummy": ppo_model(DummyVecEnv([lambda: MasterEnv(config=config) for _ in range(n_envs)])),
        "ceiling": ppo_model(ZeroVecEnv(native, config.max_cycles)),
    }
    best = dict.fromkeys(models, 0.0)
    for _ in range(rounds):
        for name, model in models.items():
            start = time.perf_counter()
            model.learn(timesteps, reset_num_timesteps=False)
            best[name] = max(best[name], timesteps / (time.perf_counter() - start))
    return best


def resident_mib() -> float:
    """Current resident set size, MiB (Linux ``/proc``; the peak elsewhere)."""
    try:
        with open("/proc/self/statm") as statm:
            return int(statm.read().split()[1]) * resource.getpagesize() / 2**20
    except OSError:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def memory_over(env_steps: int, batch: int = 64) -> tuple[float, float]:
    """Resident MiB after a tenth of ``env_steps`` of the vectorized env and at the end."""
    vec, rng = vec_env(batch), np.random.default_rng(0)
    calls = env_steps // batch
    for k in range(calls):
        vec.step(rng.uniform(-1, 1, (batch, 2)))
        if k == calls // 10:
            early = resident_mib()
    return early, resident_mib()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0, help="per timed round")
    parser.add_argument("--ppo-steps", type=int, default=8_192, help="PPO frames per timed round")
    parser.add_argument("--memory-steps", type=int, default=100_000, help="env-steps of the memory run")
    args = parser.parse_args()
    torch.set_num_threads(1)

    single = {on: single_env_rate(on, args.seconds) for on in (True, False)}
    vec = {on: {b: vec_env_rate(b, on, args.seconds) for b in BATCHES} for on in (True, False)}
    try:
        mpe2 = mpe2_rate(args.seconds)
    except ImportError:
        mpe2 = float("nan")
        print("MPE2 is not installed (pip install -e '.[bench]'): no reference rate")
    print("env-steps/s (realistic, 3 slaves; MPE2 simple_spread, 4 agents)")
    print(f"{'env':<28}{'estimators on':>15}{'off':>12}{'on / MPE2':>12}")
    print(f"{'single parallel_env':<28}{single[True]:>15,.0f}{single[False]:>12,.0f}{single[True] / mpe2:>12.2f}")
    for b in BATCHES:
        print(f"{f'MasterVecEnv B = {b}':<28}{vec[True][b]:>15,.0f}{vec[False][b]:>12,.0f}{vec[True][b] / mpe2:>12.2f}")
    print(f"{'MPE2 simple_spread':<28}{mpe2:>15,.0f}")

    ppo = {n: ppo_rates(n, args.ppo_steps) for n in PPO_ENVS}
    print(f"\nPPO frames/s, rollouts of {ROLLOUT} frames, {PPO_OPTIONS}")
    print(f"{'envs':<6}{'MasterVecEnv':>14}{'DummyVecEnv':>13}{'zero-cost':>11}{'vec/ceiling':>13}{'vec/dummy':>11}")
    for n, fps in ppo.items():
        print(
            f"{n:<6}{fps['vec']:>14,.0f}{fps['dummy']:>13,.0f}{fps['ceiling']:>11,.0f}"
            f"{fps['vec'] / fps['ceiling']:>13.0%}{fps['vec'] / fps['dummy']:>10.1f}x"
        )

    early, late = memory_over(args.memory_steps)
    print(f"\nresident memory over {args.memory_steps:,} env-steps (B = 64): {early:.0f} -> {late:.0f} MiB")

    result = {
        "single_env_steps_per_s": single[True],
        "single_env_steps_per_s_no_estimators": single[False],
        "vec_env_steps_per_s": {str(b): vec[True][b] for b in BATCHES},
        "vec_env_steps_per_s_no_estimators": {str(b): vec[False][b] for b in BATCHES},
        "mpe2_steps_per_s": mpe2,
        "vec_256_over_mpe2": vec[True][256] / mpe2,
        # at the training default (16 envs); every env count under "ppo_by_envs"
        "ppo_fps_vec": ppo[16]["vec"],
        "ppo_fps_dummy": ppo[16]["dummy"],
        "ppo_fps_ceiling": ppo[16]["ceiling"],
        "ppo_vec_over_ceiling": ppo[16]["vec"] / ppo[16]["ceiling"],
        "ppo_vec_over_dummy": ppo[16]["vec"] / ppo[16]["dummy"],
        "ppo_by_envs": {str(n): fps | {"vec_over_ceiling": fps["vec"] / fps["ceiling"]} for n, fps in ppo.items()},
        "memory_mib": {"early": early, "end": late},
        "memory_steps": args.memory_steps,
        "seconds": args.seconds,
        "ppo_steps": args.ppo_steps,
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
