"""Dead reckoning vs EKF vs MHE on synthetic range-only scenarios (Monte Carlo, fixed seed).

    python examples/estimator_demo.py [--runs 100] [--steps 200]

Two cases: the paper's noise (0.5 kn, 0.3 deg, 10 m ranges, 30 m prior) and accurate modem
ranges (1 m) with the same 30 m prior, where the EKF locks in its early linearization error.
Each estimator's RMSE and mean NEES over the second half of every run. The scenario is the
estimators' own model, so a consistent estimator's mean NEES is near 2; the 95 % chi-square band
printed is that of as many independent samples (a run's steps are correlated: a guide, not a
test). The last line is one JSON object.
"""

import argparse
import json

import numpy as np

from estimators import Constraints, chi2_band, nees
from estimators.synthetic import estimation_errors, simulate

CASES = (("paper: 10 m ranges, 30 m prior", 10.0), ("modem: 1 m ranges, 30 m prior", 1.0))


def summary(errors: np.ndarray, covariances: np.ndarray) -> dict[str, float]:
    """RMSE (m) of the position ``errors`` ``(..., 2)`` and their mean NEES under ``covariances``."""
    return {"rmse": float(np.sqrt((errors**2).sum(-1).mean())), "nees": float(nees(errors, covariances).mean())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=100)
    parser.add_argument("--steps", type=int, default=200)
    args = parser.parse_args()
    constraints = Constraints(area=(-1e4, 1e4, -1e4, 1e4), noise_bound=5.0, max_range=2500.0)
    half = args.steps // 2
    band = chi2_band(args.runs * (args.steps - half), 2)
    print(f"{'case':<34}{'DR':>14}{'EKF':>14}{'MHE':>14}   RMSE (m) / mean NEES over the second half")
    cases = {}
    for label, sigma_range in CASES:
        sc = simulate(np.random.default_rng(0), args.runs, args.steps, sigma_range=sigma_range, master_radius=300.0)
        results = estimation_errors(sc, window=6, constraints=constraints)
        cases[label] = {name: summary(e[half:], p[half:]) for name, (e, p) in results.items()}
        cells = (f"{r['rmse']:.2f} / {r['nees']:.2f}" for r in cases[label].values())
        print(f"{label:<34}" + "".join(f"{c:>14}" for c in cells))
    print(f"NEES band [{band[0]:.2f}, {band[1]:.2f}] ({args.runs} runs x {args.steps - half} steps)")
    print(json.dumps({"runs": args.runs, "steps": args.steps, "nees_band": band, "cases": cases}))


if __name__ == "__main__":
    main()
