"""Soak: 10^6 env-steps of ``MasterVecEnv`` (B = 64) and 10^5 of ``coop_auv_v0.parallel_env``.

    python benchmarks/soak.py [--vec-steps 1000000] [--env-steps 100000] [--batch 64] [--seed 0] [--serial]

Realistic preset, seeded random master actions, episodes restarted as they end. The two parts run
side by side in their own processes (``--serial``: one after the other), so each one's memory is
its own. Per part: the resident memory after a warm-up (a tenth of the run, at most one episode:
kernels compiled, buffers allocated) and at the end, which must stay within 5 %; the non-finite
entries of the observations and rewards (terminal observations included), which must be 0; and
the MHE's solver fallbacks summed from the infos (slave-steps whose window fell back to its
filter). The last line is one JSON object; the exit status is 1 if a check failed.

The default run took 13.8 min on a 2-core machine of this project shared with other jobs
(2026-12-16): ``MasterVecEnv`` 2,435 env-steps/s, 441 -> 442 MiB; ``parallel_env`` 122 env-steps/s
(the longer part), 441 -> 441 MiB; nothing non-finite, no fallback.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context

import numpy as np
from bench_env import resident_mib

from agents.vec_env import MasterVecEnv
from coop_auv_env import coop_auv_v0, make_config

MEMORY_GROWTH = 0.05  #: the most the resident memory may grow from the warm-up to the end


def nonfinite(values) -> int:
    """Entries of ``values`` (an array, a list of arrays or numbers) that are NaN or inf."""
    return sum(int(np.count_nonzero(~np.isfinite(np.asarray(v, dtype=float)))) for v in values)


class Tally:
    """What a part counts: non-finite observations and rewards, fallbacks, memory, time."""

    def __init__(self, calls: int, steps_per_call: int, warm_up: int) -> None:
        self.calls, self.steps_per_call, self.warm_up = calls, steps_per_call, warm_up
        self.observations = self.rewards = self.fallbacks = 0
        self.memory_start = resident_mib()
        self.start = time.perf_counter()

    def add(self, call: int, observations, rewards, fallbacks: int) -> None:
        """Count call ``call``'s outputs; after the warm-up's last call, take the memory again."""
        self.observations += nonfinite(observations)
        self.rewards += nonfinite(rewards)
        self.fallbacks += fallbacks
        if call == self.warm_up - 1:
            self.memory_start, self.start = resident_mib(), time.perf_counter()

    def result(self) -> dict:
        end, seconds = resident_mib(), time.perf_counter() - self.start
        growth = end / self.memory_start - 1.0
        return {
            "env_steps": self.calls * self.steps_per_call,
            "env_steps_per_s": (self.calls - self.warm_up) * self.steps_per_call / seconds,
            "memory_mib": {"start": self.memory_start, "end": end, "growth": growth},
            "nonfinite_observations": self.observations,
            "nonfinite_rewards": self.rewards,
            "solver_fallbacks": self.fallbacks,
            "ok": growth <= MEMORY_GROWTH and self.observations == 0 and self.rewards == 0,
        }


def warm_up(calls: int, episode: int) -> int:
    """Calls before the memory is first taken: a tenth of the run, at most one episode."""
    return max(1, min(calls // 10, episode))


def soak_vec(env_steps: int, batch: int, seed: int) -> dict:
    """``env_steps`` of ``MasterVecEnv(make_config(), batch)`` (auto-reset at each episode's end)."""
    config = make_config()
    vec, rng = MasterVecEnv(config, batch), np.random.default_rng(seed)
    vec.seed(seed)
    vec.reset()
    calls = max(1, env_steps // batch)
    tally = Tally(calls, batch, warm_up(calls, config.max_cycles))
    for call in range(calls):
        obs, rewards, dones, infos = vec.step(rng.uniform(-1, 1, (vec.num_envs, 2)))
        terminal = [info["terminal_observation"] for info in infos if "terminal_observation" in info]
        tally.add(call, [obs, *terminal], [rewards], sum(info["solver_fallbacks"] for info in infos[:: vec.m]))
    return tally.result() | {"batch": batch}


def soak_env(env_steps: int, seed: int) -> dict:
    """``env_steps`` of ``coop_auv_v0.parallel_env()`` (reset at each episode's end)."""
    env, rng = coop_auv_v0.parallel_env(), np.random.default_rng(seed)
    env.reset(seed=seed)
    tally = Tally(env_steps, 1, warm_up(env_steps, env.config.max_cycles))
    for call in range(env_steps):
        if not env.agents:
            env.reset()
        obs, rewards, _, _, infos = env.step({agent: rng.uniform(-1, 1, 2) for agent in env.masters})
        tally.add(call, obs.values(), rewards.values(), infos["master_0"]["solver_fallbacks"])
    return tally.result()


def print_part(label: str, part: dict) -> None:
    memory = part["memory_mib"]
    print(
        f"{label:<20}{part['env_steps']:>10,}{part['env_steps_per_s']:>8,.0f}"
        f"{memory['start']:>9.0f} -> {memory['end']:<6.0f}{memory['growth']:>+8.1%}"
        f"{part['nonfinite_observations']:>9}{part['nonfinite_rewards']:>9}{part['solver_fallbacks']:>11,}"
        f"{'ok' if part['ok'] else 'FAILED':>8}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vec-steps", type=int, default=1_000_000, help="env-steps of MasterVecEnv")
    parser.add_argument("--env-steps", type=int, default=100_000, help="env-steps of parallel_env")
    parser.add_argument("--batch", type=int, default=64, help="MasterVecEnv's envs")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--serial", action="store_true", help="run the two parts one after the other")
    args = parser.parse_args()
    start = time.perf_counter()
    with ProcessPoolExecutor(1 if args.serial else 2, mp_context=get_context("spawn")) as pool:
        futures = {
            "vec_env": pool.submit(soak_vec, args.vec_steps, args.batch, args.seed),
            "parallel_env": pool.submit(soak_env, args.env_steps, args.seed),
        }
        parts = {name: future.result() for name, future in futures.items()}
    print(f"{'':<20}{'env-steps':>10}{'per s':>8}{'resident MiB':>19}{'growth':>8}", end="")
    print(f"{'NaN obs':>9}{'NaN rew':>9}{'fallbacks':>11}")
    for name, label in (("vec_env", f"MasterVecEnv B = {args.batch}"), ("parallel_env", "parallel_env")):
        print_part(label, parts[name])
    ok = all(part["ok"] for part in parts.values())
    seconds = time.perf_counter() - start
    print(f"{seconds / 60:.1f} min; fallbacks: slave-steps whose MHE fell back to its filter")
    print(json.dumps(parts | {"seconds": seconds, "ok": ok}))
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
