"""Time per MHE window solve (N = 6): IPOPT reference vs the fast batched backend, side by side.

    python benchmarks/bench_estimators.py [--ipopt-problems 100] [--repeats 5]

Problems are random windows with a 30 m prior (``estimators.synthetic.window_problems``) and the
operating-area, noise-bound and modem-range constraints of the realistic preset (mostly
inactive, as in an episode), first as white-noise windows (positions only), then bias-aware ones
(the realistic preset's heading, DVL-scale and range-scale parameters shared by the window, as
the env estimates them). The fast backend is timed per problem at B = 1, 16, 256, 4096 (best of
``--repeats`` calls, kernel compiled beforehand); IPOPT one problem per call, and the largest
difference between them is reported. A last table times problems whose bounds are active. The
last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from coop_auv_env import make_config
from coop_auv_env.pipeline import estimated_biases
from estimators import NO_BIASES, Constraints, FastBackend, IpoptBackend
from estimators.synthetic import window_problems

WINDOW = 6
BATCHES = (1, 16, 256, 4096)
REALISTIC = Constraints(area=(-1e4, 1e4, -1e4, 1e4), noise_bound=5.0, max_range=2500.0)
ACTIVE = Constraints(area=(-1e4, 1e4, -1e4, 1e4), noise_bound=5.0, max_range=240.0)


def best_time(fn, repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def fast_us_per_problem(backend, constraints, batch: int, repeats: int, biases=NO_BIASES) -> float:
    problem, guess, params, _ = window_problems(batch, batch, WINDOW, constraints, biases=biases)
    backend.solve(problem, guess, params)  # compile / load the kernel
    return 1e6 * best_time(lambda: backend.solve(problem, guess, params), repeats) / batch


def against_ipopt(fast, ipopt, problems: int, biases) -> tuple[float, float]:
    """IPOPT's µs per solve and the largest ``|fast - IPOPT|`` over ``problems`` windows."""
    problem, guess, params, _ = window_problems(0, problems, WINDOW, REALISTIC, biases=biases)
    ipopt.solve(problem, guess[:1], params[:1])
    start = time.perf_counter()
    reference = ipopt.solve(problem, guess, params)
    ipopt_us = 1e6 * (time.perf_counter() - start) / problems
    ours = fast.solve(problem, guess, params)
    both = reference.converged & ours.converged
    return ipopt_us, float(np.abs(ours.z[both] - reference.z[both]).max())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ipopt-problems", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    fast, ipopt = FastBackend(), IpoptBackend()
    print(f"MHE window N={WINDOW}, threads={os.environ.get('OMP_NUM_THREADS', 'all cores')}")
    print(f"{'window':<12}{'backend':<28}{'B':>6}{'us/problem':>14}{'speedup vs IPOPT':>20}")
    out = {}
    for name, biases in (("white", NO_BIASES), ("bias-aware", estimated_biases(make_config()))):
        ipopt_us, max_diff = against_ipopt(fast, ipopt, args.ipopt_problems, biases)
        per_problem = {str(b): fast_us_per_problem(fast, REALISTIC, b, args.repeats, biases) for b in BATCHES}
        print(f"{name:<12}{'IPOPT (casadi nlpsol)':<28}{1:>6}{ipopt_us:>14.1f}{1.0:>20.1f}")
        for b, us in per_problem.items():
            print(f"{name:<12}{'fast (compiled IPM/LM)':<28}{b:>6}{us:>14.2f}{ipopt_us / us:>20.1f}")
        print(f"{name:<12}max |fast - IPOPT| over {args.ipopt_problems} problems: {max_diff:.2e}")
        out[name] = {
            "ipopt_us_per_solve": ipopt_us,
            "fast_us_per_problem": per_problem,
            "speedup_at_256": ipopt_us / per_problem["256"],
            "max_abs_diff": max_diff,
        }
    active = {str(b): fast_us_per_problem(fast, ACTIVE, b, args.repeats) for b in (256, 4096)}
    for b, us in active.items():
        print(f"{'white':<12}{'fast, range bounds active':<28}{b:>6}{us:>14.2f}")
    out["white"]["fast_us_per_problem_active_bounds"] = active
    print(json.dumps(out | {"ipopt_problems": args.ipopt_problems, "repeats": args.repeats}))


if __name__ == "__main__":
    main()
