"""Time per call of the slaves' estimator pipeline (DR, EKF, MHE on the fast backend) at E envs.

    python benchmarks/bench_pipeline.py [--steps 60] [--repeats 3] [--envs 1 16 256]

The motions and ranges of ``--steps`` env steps of the default configuration (the vectorized env,
seeded, random master actions) are recorded first; then a :class:`coop_auv_env.pipeline.SlavePipeline`,
reset to the same prior, replays them, and ``SlavePipeline.step`` is timed per call (each step's
fastest of ``--repeats`` replays, which filters out the noise of a shared machine, averaged over
the steps). The simulator's own cost is not included. ``digest`` hashes every estimate of the
replay, so two versions of the estimators can be checked for bit-identical results. The last line
is one JSON object.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import time

import numpy as np

from coop_auv_env import make_config
from coop_auv_env.config import EnvConfig
from coop_auv_env.core import EnvCore
from coop_auv_env.pipeline import Estimates, SlavePipeline


def record(config: EnvConfig, n_envs: int, steps: int):
    """The prior and ``steps`` (motion, ranges) inputs the core feeds its pipeline."""
    core = EnvCore(config, n_envs)
    core.reset([np.random.default_rng(seed) for seed in range(n_envs)])
    prior = core.pipeline.filters["dr"].mean.copy(), core.pipeline.filters["dr"].cov.copy()
    inputs, feed = [], core.pipeline.step

    def recording(*step_inputs):
        inputs.append(step_inputs)
        return feed(*step_inputs)

    core.pipeline.step = recording
    rng = np.random.default_rng(0)
    for _ in range(steps):
        core.step(rng.uniform(-1, 1, (n_envs, config.n_masters, 2)), np.zeros((n_envs, config.n_slaves, 2)))
    return prior, inputs


def replay(pipeline: SlavePipeline, prior, inputs) -> tuple[np.ndarray, list[Estimates]]:
    """Seconds per step call, and the estimates."""
    pipeline.reset(*prior)
    out, seconds = [], []
    for step_inputs in inputs:
        start = time.perf_counter()
        out.append(pipeline.step(*step_inputs))
        seconds.append(time.perf_counter() - start)
    return np.array(seconds), out


def digest(estimates: list[Estimates]) -> str:
    h = hashlib.sha256()
    for est in estimates:
        for name in sorted(est.mean):
            h.update(est.mean[name].tobytes())
            h.update(est.cov[name].tobytes())
        h.update(np.asarray(est.status, dtype=np.int64).tobytes())
        h.update(est.used.tobytes())
    return h.hexdigest()[:16]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=60)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--envs", type=int, nargs="+", default=[1, 16, 256])
    args = parser.parse_args()
    results = {}
    print(f"{'E':>5}{'rows':>7}{'us/call':>11}{'us/row':>9}  digest")
    for n_envs in args.envs:
        config = make_config()
        prior, inputs = record(config, n_envs, args.steps)
        pipeline = SlavePipeline(config)  # one per core, as in the env: its kernels outlive episodes
        replay(pipeline, prior, inputs)  # warm up: kernels built and loaded, compiled code cached
        runs = [replay(pipeline, prior, inputs) for _ in range(args.repeats)]
        per_call = np.min([t for t, _ in runs], axis=0).mean()  # each step's fastest replay: noise filtered
        rows = n_envs * config.n_slaves
        results[str(n_envs)] = {"us_per_call": 1e6 * per_call, "digest": digest(runs[0][1])}
        print(f"{n_envs:>5}{rows:>7}{1e6 * per_call:>11.1f}{1e6 * per_call / rows:>9.2f}  {digest(runs[0][1])}")
    print(json.dumps({"pipeline_step": results, "steps": args.steps, "repeats": args.repeats}))


if __name__ == "__main__":
    main()
