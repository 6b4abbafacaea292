"""The realistic world's estimators against their own Cramér-Rao bound, with and without master drift.

    python benchmarks/bench_realistic_bound.py [--episodes 8] [--masters greedy circle]

For each scripted master, ``--episodes`` seeded episodes of the default (realistic) configuration
are recorded (:func:`coop_auv_env.dataset.record`) with every error source on, and again with the
masters' navigation drift off. Reported over the second half of the episodes: the RMSE of DR, EKF
and MHE, the bias-aware posterior Cramér-Rao bound along the recorded truths
(:func:`coop_auv_env.dataset.pcrlb`: compass bias, DVL scale, sound-speed error and each master's
drift unknown constants with the configured priors), the MHE's ratio to it, and its mean NEES.
The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import warnings

import numpy as np

from agents.policies import make_policy
from coop_auv_env import dataset, make_config
from coop_auv_env.pipeline import ESTIMATORS
from estimators import nees

WORLDS = {"all sources": {}, "no master drift": {"master_nav_drift": 0.0}}


def measure(master: str, overrides: dict, episodes: int, seed: int) -> dict[str, float]:
    """RMSE (m) of each estimator and of the bound, and the MHE's mean NEES, over the second half."""
    data = dataset.record(make_config(**overrides), make_policy(master), episodes=episodes, seed=seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the bound is approximate here: the docstring says why
        bound = dataset.pcrlb(data)
    half = slice(data.truth.shape[1] // 2, None)
    out = {"bound": float(np.sqrt((bound[:, half] ** 2).mean()))}
    for name in ESTIMATORS:
        error = data.online(name)[:, half] - data.truth[:, half]
        out[name] = float(np.sqrt((error**2).sum(-1).mean()))
    mhe_nees = nees(data.online("mhe")[:, half] - data.truth[:, half], data.online_cov("mhe")[:, half])
    return out | {"mhe_over_bound": out["mhe"] / out["bound"], "mhe_nees": float(np.mean(mhe_nees))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=8)
    parser.add_argument("--masters", nargs="+", default=["greedy", "circle"])
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    print(
        f"{'master':8s} {'world':16s}" + "".join(f"{k.upper():>8s}" for k in ESTIMATORS) + "   √PCRLB  MHE/√PCRLB  NEES"
    )
    rows = []
    for master in args.masters:
        for world, overrides in WORLDS.items():
            row = measure(master, overrides, args.episodes, args.seed)
            cells = "".join(f"{row[k]:8.2f}" for k in (*ESTIMATORS, "bound"))
            print(f"{master:8s} {world:16s}{cells} {row['mhe_over_bound']:11.2f} {row['mhe_nees']:5.2f}")
            rows.append({"master": master, "world": world, **row})
    print(json.dumps({"episodes": args.episodes, "rows": rows}))


if __name__ == "__main__":
    main()
