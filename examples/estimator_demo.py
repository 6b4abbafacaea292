"""Dead reckoning vs EKF vs MHE on synthetic range-only scenarios (Monte Carlo, fixed seed).

    python examples/estimator_demo.py [--runs 100] [--steps 200]

Two cases: the paper's noise (0.5 kn, 0.3 deg, 10 m ranges, 30 m prior) and accurate modem
ranges (1 m) with the same 30 m prior, where the EKF locks in its early linearization error.
"""

import argparse

import numpy as np

from estimators import Constraints
from estimators.synthetic import position_errors, simulate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=100)
    parser.add_argument("--steps", type=int, default=200)
    args = parser.parse_args()
    constraints = Constraints(area=(-1e4, 1e4, -1e4, 1e4), noise_bound=5.0, max_range=2500.0)
    print(f"{'case':<34}{'DR':>9}{'EKF':>9}{'MHE':>9}   RMSE (m) over the second half")
    for label, sigma_range in [("paper: 10 m ranges, 30 m prior", 10.0), ("modem: 1 m ranges, 30 m prior", 1.0)]:
        sc = simulate(np.random.default_rng(0), args.runs, args.steps, sigma_range=sigma_range, master_radius=300.0)
        errors = position_errors(sc, window=6, constraints=constraints)
        half = args.steps // 2
        rmse = {k: np.sqrt((e[half:] ** 2).mean()) for k, e in errors.items()}
        print(f"{label:<34}{rmse['dr']:>9.2f}{rmse['ekf']:>9.2f}{rmse['mhe']:>9.2f}")


if __name__ == "__main__":
    main()
