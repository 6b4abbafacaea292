"""A trained master against the greedy planner on missions and vehicle counts it may not have trained on.

    python benchmarks/bench_generalization.py MODEL.zip [--episodes 20] [--seed 1000]

From the default case (realistic preset: lawnmower missions, 3 slaves, 1 master) one factor at a
time: ``curved`` and ``waypoint`` missions (each slave flies a diamond around its own centre),
1, 2, 6 and 8 slaves, 2 masters. Each case flies the greedy planner and the model on the same seeded
episodes (``coop-auv evaluate --engine batched``: the model's episodes side by side); printed per
case: their mean MHE RMSE (m) with its 95 % half-width, their mean NEES, the paired difference
learned - greedy, and whether the model's training flew the case's configuration (from its
``run.json``: its vehicle counts, mission patterns and settings; waypoint missions are never
trained on). A model of
``--policy mlp`` flies only its own slave count; ``--policy sets`` flies up to its
``--max-slaves``. The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from agents.batched_eval import batched_runner
from agents.evaluate import evaluate, paired_difference, summarize
from agents.policy_spec import load_policies, parse_specs
from agents.sb3_policy import run_record, trained_configs
from coop_auv_env import make_config


def diamonds(n_slaves: int, area: tuple[float, float, float, float], radius: float = 300.0) -> list[list[tuple]]:
    """One closed diamond of waypoints per slave, centres spread along the area's diagonal."""
    x0, x1, y0, y1 = area
    paths = []
    for i in range(n_slaves):
        f = (i + 1) / (n_slaves + 1)
        cx, cy = x0 + f * (x1 - x0), y0 + (1 - f) * (y1 - y0)
        r = min(radius, cx - x0, x1 - cx, cy - y0, y1 - cy) * 0.9
        paths.append([(cx + r, cy), (cx, cy + r), (cx - r, cy), (cx, cy - r)])  # flown cyclically
    return paths


def cases() -> dict[str, dict]:
    """Case name -> config overrides, one factor changed at a time from the default."""
    area = make_config().mission.area
    return {
        "lawnmower, S=3, M=1 (default)": {},
        "curved, S=3, M=1": {"pattern": "curved"},
        "waypoints, S=3, M=1": {"waypoints": diamonds(3, area)},
        "lawnmower, S=1, M=1": {"n_slaves": 1},
        "lawnmower, S=2, M=1": {"n_slaves": 2},
        "lawnmower, S=6, M=1": {"n_slaves": 6},
        "lawnmower, S=8, M=1": {"n_slaves": 8},
        "lawnmower, S=3, M=2": {"n_masters": 2},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model", type=Path, help="a coop-auv train model.zip")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=1000, help="the first episode's seed")
    args = parser.parse_args()
    run = run_record(args.model)
    rows = {}
    for name, overrides in cases().items():
        config = make_config(**overrides)
        try:
            specs = parse_specs(["greedy", str(args.model)])
            runner = batched_runner(config, load_policies(specs, config))
            results = evaluate(config, ["greedy", str(args.model)], args.episodes, args.seed, runner=runner)
        except ValueError as error:  # e.g. an mlp model on another slave count
            rows[name] = {"skipped": str(error)}
            print(f"{name:32s} skipped: {error}", flush=True)
            continue
        greedy, learned = results["greedy"], results[str(args.model)]
        diff, ci = paired_difference(learned, greedy)
        g, m = summarize(greedy), summarize(learned)
        rows[name] = {
            "greedy": g["mhe_rmse"],
            "greedy_ci": g["mhe_rmse_ci"],
            "greedy_nees": g["mhe_nees"],
            "learned": m["mhe_rmse"],
            "learned_ci": m["mhe_rmse_ci"],
            "learned_nees": m["mhe_nees"],
            "paired": diff,
            "paired_ci": ci,
            "relative": diff / g["mhe_rmse"],
            "trained": config in trained_configs(run) if run else None,
        }
        r = rows[name]
        print(
            f"{name:32s} greedy {r['greedy']:5.2f} +- {r['greedy_ci']:.2f} m (NEES {r['greedy_nees']:.2f})  "
            f"learned {r['learned']:5.2f} +- {r['learned_ci']:.2f} m (NEES {r['learned_nees']:.2f})  "
            f"paired {r['paired']:+.2f} +- {r['paired_ci']:.2f} m ({100 * r['relative']:+.0f} %)"
            + {True: "", False: "  (not trained on)", None: "  (no run.json: trained on unknown)"}[r["trained"]],
            flush=True,
        )
    print(json.dumps({"model": str(args.model), "episodes": args.episodes, "seed": args.seed, "cases": rows}))


if __name__ == "__main__":
    main()
