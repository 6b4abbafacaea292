"""The paper's section IV simulation (Fig. 4 and 5) against the Cramér-Rao bound, from Python.

    python examples/reproduce_paper.py [--runs 100] [--out runs/paper]

The same as ``coop-auv reproduce-paper`` (all its options apply); the lines below show the calls
it makes, for use on your own configuration.
"""

import sys

from agents.experiments.reproduce import CurvedMaster, paper_config, summarize
from coop_auv_env import dataset


def main() -> None:
    if len(sys.argv) > 1:  # the full command, with its figures and results.json
        from agents.experiments.reproduce import main as command

        command(sys.argv[1:])
        return
    config = paper_config(steps=300)  # paper preset, 1 slave, the curved master
    data = dataset.record(config, CurvedMaster(), episodes=20, seed=0, progress="runs")
    summary = summarize(data)  # RMSE after the first window, the bound, the ratios, the mean NEES
    for key in ("dr_rmse", "ekf_rmse", "mhe_rmse", "pcrlb_rmse", "ekf_over_pcrlb", "mhe_over_pcrlb"):
        print(f"{key:<16}{summary[key]:8.2f}")


if __name__ == "__main__":
    main()
