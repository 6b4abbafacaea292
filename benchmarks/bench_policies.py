"""Milliseconds per step of every scripted master policy: one batched call against a copy per row.

    python benchmarks/bench_policies.py [--rows 64] [--steps 20] [--rounds 3]

The masters' observations of ``--rows`` envs of the default configuration (seeds 0 ...) are
recorded for ``--steps`` steps while ``circle`` flies them; each policy then acts on that record,
once as one batched copy given the ``(rows, dim)`` observations per step and once as ``rows``
copies given one row each, after an untimed warm-up, the two interleaved round by round, in
process CPU time (less disturbed than wall time by other processes on a shared machine); the
best round of each is reported, with whether both gave the same actions bit for bit. A residual
master (``coop-auv train --residual NAME``) pays the batched figure per training step of
``rows`` envs. The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from agents.policies import SCRIPTED, make_policy
from coop_auv_env import coop_auv_v0, make_config

CONFIG = make_config()  #: the default configuration, of the recorded envs and of every policy


def record(rows: int, steps: int) -> np.ndarray:
    """``(steps, rows, dim)``: ``master_0``'s observations of ``rows`` envs flown by ``circle``."""
    envs = [coop_auv_v0.parallel_env(config=CONFIG) for _ in range(rows)]
    observations = np.stack([env.reset(seed=k)[0]["master_0"] for k, env in enumerate(envs)])
    pilot = make_policy("circle")
    pilot.reset(CONFIG)
    out = []
    for _ in range(steps):
        out.append(observations)
        actions = pilot.act(observations)
        observations = np.stack([env.step({"master_0": a})[0]["master_0"] for env, a in zip(envs, actions)])
    return np.stack(out)


def fly_batched(name: str, observations: np.ndarray) -> tuple[float, np.ndarray]:
    """CPU seconds and ``(steps, rows, 2)`` actions of one copy acting on every row at once."""
    policy = make_policy(name)
    policy.reset(CONFIG)
    start = time.process_time()
    actions = np.stack([policy.act(step) for step in observations])
    return time.process_time() - start, actions


def fly_copies(name: str, observations: np.ndarray) -> tuple[float, np.ndarray]:
    """CPU seconds and ``(steps, rows, 2)`` actions of a copy per row, each acting on its row."""
    copies = [make_policy(name) for _ in range(observations.shape[1])]
    for policy in copies:
        policy.reset(CONFIG)
    start = time.process_time()
    actions = np.stack([np.stack([p.act(o) for p, o in zip(copies, step)]) for step in observations])
    return time.process_time() - start, actions


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=64)
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    observations = record(args.rows, args.steps)
    results = {}
    for name in SCRIPTED:
        fly_batched(name, observations[:2])  # untimed: the first calls' costs
        fly_copies(name, observations[:2])
        batched, copies, identical = [], [], True
        for _ in range(args.rounds):
            seconds, one = fly_batched(name, observations)
            batched.append(seconds)
            seconds, many = fly_copies(name, observations)
            copies.append(seconds)
            identical &= bool(np.array_equal(one, many))
        ms = {"batched": 1e3 * min(batched) / args.steps, "copies": 1e3 * min(copies) / args.steps}
        results[name] = ms | {"speedup": ms["copies"] / ms["batched"], "identical": identical}
        print(
            f"{name:>10}: {ms['batched']:8.2f} ms per step batched, {ms['copies']:8.2f} ms with a copy per row "
            f"({results[name]['speedup']:.1f}x){'' if identical else ', ACTIONS DIFFER'}"
        )
    print(json.dumps({"rows": args.rows, "steps": args.steps, "rounds": args.rounds, "policies": results}))


if __name__ == "__main__":
    main()
