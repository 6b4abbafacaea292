"""Compare master policies on the same seeded episodes: how the master's path shapes the slaves'
localization.

    python examples/evaluate_master.py [--episodes 20] [--policies stationary,abeam,greedy] [--out DIR]

Any mix of scripted policies (``agents.policies``) and saved SB3 models (paths to ``.zip``) works,
as in ``coop-auv evaluate``. Every policy flies the same seeds, so differences are paired.
"""

import argparse
from pathlib import Path

from agents.evaluate import evaluate, print_table, summarize_all, write_outputs
from coop_auv_env import make_config


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policies", default="stationary,abeam,greedy")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--max-cycles", type=int, default=200, help="steps per episode")
    parser.add_argument("--out", type=Path, default=None, help="write results.json, episodes.csv and plots here")
    args = parser.parse_args()

    config = make_config("realistic", max_cycles=args.max_cycles)
    results = evaluate(config, args.policies.split(","), args.episodes, seed=0)  # {policy: [Episode]}
    summary = summarize_all(results)  # RMSE means and 95 % intervals, mean NEES and bands, paired differences
    print_table(summary)
    if args.out is not None:
        write_outputs(args.out, config, results, summary)
    best = min(summary, key=lambda name: summary[name]["mhe_rmse"])
    print(f"lowest slave MHE RMSE: {best} ({summary[best]['mhe_rmse']:.2f} m)")


if __name__ == "__main__":
    main()
