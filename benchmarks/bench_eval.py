"""Evaluation throughput, episodes/s: the serial ``coop-auv evaluate`` vs ``--engine ray`` on 1 and 2 workers.

    pip install -e ".[rllib]"    # Ray
    python benchmarks/bench_eval.py [--episodes 8] [--policies stationary,greedy] [--max-cycles 200]

Realistic preset, 3 slaves, every policy flying the same seeded episodes, as ``coop-auv evaluate``
does. Ray starts once, locally on 2 CPUs (its start-up time is printed apart); each Ray run
includes starting its worker actors (imports, env) and loading the policies there. Each run's
episodes are checked equal to the serial run's. The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import time

import ray

from agents.evaluate import evaluate
from agents.policy_spec import parse_specs
from agents.ray_eval import ray_runner
from agents.rllib import init_ray
from coop_auv_env import make_config


def metrics(results: dict) -> dict:
    return {name: [e.metrics() for e in episodes] for name, episodes in results.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=8, help="per policy")
    parser.add_argument("--policies", default="stationary,greedy")
    parser.add_argument("--max-cycles", type=int, default=200)
    args = parser.parse_args()
    config = make_config(max_cycles=args.max_cycles)
    specs = args.policies.split(",")
    total = args.episodes * len(specs)

    start = time.perf_counter()
    serial = metrics(evaluate(config, specs, args.episodes, seed=0))
    rates = {"serial": total / (time.perf_counter() - start)}
    start = time.perf_counter()
    init_ray(num_cpus=2)
    startup = time.perf_counter() - start
    identical = True
    for workers in (1, 2):
        start = time.perf_counter()
        runner = ray_runner(config, parse_specs(specs), workers)
        on_ray = metrics(evaluate(config, specs, args.episodes, seed=0, runner=runner))
        rates[f"ray_{workers}"] = total / (time.perf_counter() - start)
        identical &= on_ray == serial
    ray.shutdown()

    print(f"{total} episodes of {args.max_cycles} steps ({args.policies}); Ray start-up {startup:.1f} s (not counted)")
    print("  ".join(f"{name}: {rate:.2f} episodes/s" for name, rate in rates.items()))
    print(f"speed-up on 2 workers: {rates['ray_2'] / rates['serial']:.2f}x; episodes equal to serial: {identical}")
    result = {
        "episodes": total,
        "max_cycles": args.max_cycles,
        "policies": specs,
        "episodes_per_s": rates,
        "ray_startup_s": startup,
        "identical": identical,
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
