"""Accuracy and consistency of the slaves' estimators in the realistic world, one error source at a time.

    python benchmarks/bench_consistency.py [--episodes 8] [--masters random greedy]

For each world (every constant error source alone, all of them, none, and all of them with 10 cm
ranges or an 11 degree compass bias) and each estimation model (``white``: the biases'
covariance added as white noise, as a textbook filter does, the master's drift as its broadcast
variance and a consider term; ``bias``: the default, bias parameters and the masters' drift
estimated; both with the EKF gate's mask in the window), ``--episodes`` seeded
episodes of the default configuration run side by side in one batched core, the master flown by
a scripted policy (``random``: seeded uniform actions;
``greedy``: the information planner) and the slaves on their missions. Reported per estimator
(DR, EKF, MHE): the position RMSE over the second half of the episodes (m) and the mean NEES of
the reported position covariance (2 is consistent; the two-sided 95 % band of a mean of that
many independent 2-dof samples is printed beside it, although successive steps are correlated).
The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from agents.policies import make_policy
from coop_auv_env import make_config
from coop_auv_env.core import EnvCore
from coop_auv_env.pipeline import ESTIMATORS
from estimators import consistency

SOURCES = {
    "heading bias": "heading_bias_sigma",
    "DVL scale": "dvl_scale_bias_sigma",
    "sound speed": "sound_speed_error",
    "master drift": "master_nav_drift",
}
WHITE = {  #: a textbook filter: no bias parameters, the biases as white noise
    **{f"estimate_{name}": False for name in ("heading_bias", "dvl_scale", "range_scale", "master_drift")},
    "huber": None,
}


def worlds() -> dict[str, dict[str, float]]:
    """Configuration overrides of each world: one source alone, all (the default), none; and all
    sources with 10 cm ranges or an 11 degree compass bias (sigma), where linearizing once is
    poorer and the window's relinearization should show."""
    config = make_config()
    default = {
        key: getattr(config.acoustic if key == "sound_speed_error" else config.sensors, key) for key in SOURCES.values()
    }
    off = {key: 0.0 for key in SOURCES.values()}
    out = {"all sources": {}, "no biases": off}
    out.update({f"{name} alone": {**off, key: default[key]} for name, key in SOURCES.items()})
    out.update({"all, 10 cm ranges": {"range_sigma": 0.1}, "all, compass 11 deg": {"heading_bias_sigma": 0.2}})
    return out


def run(overrides: dict, master: str, episodes: int, seed: int) -> dict[str, dict[str, float]]:
    """RMSE (m), mean NEES and MHE fallback fraction over the second half of ``episodes`` episodes."""
    config = make_config(**overrides)
    core = EnvCore(config, episodes)
    obs, _ = core.reset([np.random.default_rng(seed + e) for e in range(episodes)])
    policies = [make_policy(master) for _ in range(episodes)] if master != "random" else None
    if policies:
        for e, policy in enumerate(policies):
            policy.reset(config, seed + e)
    actions = np.random.default_rng(seed + 10_000)
    squared = {k: [] for k in ESTIMATORS}
    nees = {k: [] for k in ESTIMATORS}
    fallbacks = []
    slave_actions = np.zeros((episodes, config.n_slaves, 2))
    for step in range(config.max_cycles):
        if policies:
            act = np.stack([[p.act(obs[e, 0])] for e, p in enumerate(policies)])
        else:
            act = actions.uniform(-1, 1, (episodes, config.n_masters, 2))
        transition = core.step(act, slave_actions)
        obs = transition.master_obs
        if step < config.max_cycles // 2:
            continue
        for k in ESTIMATORS:  # the core's own per-slave errors and NEES (E, S)
            squared[k].append(transition.errors[k] ** 2)
            nees[k].append(transition.nees[k])
        fallbacks.append(core.estimates.status != 0)
    return {
        k: {"rmse": float(np.sqrt(np.mean(squared[k]))), "nees": float(np.mean(nees[k])), "samples": np.size(nees[k])}
        for k in ESTIMATORS
    } | {"fallback": float(np.mean(fallbacks))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=8)
    parser.add_argument("--masters", nargs="+", default=["random", "greedy"])
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    results = []
    for master in args.masters:
        print(f"\nmaster: {master}   (RMSE m / mean NEES; 2 is consistent)")
        print(f"{'world':22s} {'model':6s} " + " ".join(f"{k.upper():>13s}" for k in ESTIMATORS) + "  fallbacks")
        for world, overrides in worlds().items():
            for model, extra in (("white", WHITE), ("bias", {})):
                start = time.perf_counter()
                row = run({**overrides, **extra}, master, args.episodes, args.seed)
                cells = " ".join(f"{row[k]['rmse']:6.2f} /{row[k]['nees']:5.1f}" for k in ESTIMATORS)
                print(f"{world:22s} {model:6s} {cells}  {row['fallback']:6.1%}  ({time.perf_counter() - start:.0f} s)")
                results.append({"master": master, "world": world, "model": model, **row})
    n = results[0]["mhe"]["samples"]
    band = [float(v) for v in consistency.chi2_band(n, 2)]
    print(f"\n95 % band of a mean NEES of {n} independent 2-dof samples: [{band[0]:.2f}, {band[1]:.2f}]")
    floor = {
        r["master"]: r["mhe"]["rmse"] for r in results if r["world"] == "master drift alone" and r["model"] == "bias"
    }
    allsrc = {r["master"]: r["mhe"]["rmse"] for r in results if r["world"] == "all sources" and r["model"] == "bias"}
    ratio = {m: allsrc[m] / floor[m] for m in floor}
    print(
        "bias-aware MHE, all sources / master drift alone (target <= 1.3): "
        + ", ".join(f"{m} {v:.2f}" for m, v in ratio.items())
    )
    print(json.dumps({"episodes": args.episodes, "nees_band": band, "all_over_floor": ratio, "rows": results}))


if __name__ == "__main__":
    main()
