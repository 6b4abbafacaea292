"""Env-steps/s of the batched core (simulation, estimators, rewards, observations) in CPU time.

    python benchmarks/bench_core.py [--envs 256] [--steps 20] [--rounds 4]

``EnvCore`` of the default configuration at ``--envs`` envs, random master actions, slaves on
their missions; each round resets every env and times ``--steps`` steps in process CPU time
(less disturbed than wall time by other processes on a shared machine); the best round after the
first (which compiles and loads) is reported. To compare two versions, run it in each checkout in
turn, several times, interleaved: ``PYTHONPATH=OTHER_CHECKOUT python benchmarks/bench_core.py``.
The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from coop_auv_env import make_config
from coop_auv_env.core import EnvCore


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=int, default=256)
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--rounds", type=int, default=4)
    args = parser.parse_args()
    config = make_config()
    core = EnvCore(config, args.envs)
    rng = np.random.default_rng(0)
    actions = [rng.uniform(-1, 1, (args.envs, config.n_masters, 2)) for _ in range(args.steps)]
    slave_actions = np.zeros((args.envs, config.n_slaves, 2))
    seconds = []
    for _ in range(args.rounds):
        core.reset([np.random.default_rng(seed) for seed in range(args.envs)])
        start = time.process_time()
        for action in actions:
            core.step(action, slave_actions)
        seconds.append(time.process_time() - start)
    rate = args.steps * args.envs / min(seconds[1:] or seconds)
    print(f"EnvCore, B = {args.envs}: {rate:,.0f} env-steps/s (CPU time, best of {len(seconds) - 1} rounds)")
    print(json.dumps({"envs": args.envs, "steps": args.steps, "rounds": args.rounds, "env_steps_per_s": rate}))


if __name__ == "__main__":
    main()
