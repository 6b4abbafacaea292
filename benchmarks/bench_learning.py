"""Time to beat the greedy planner: a ``coop-auv train`` run against greedy on its own evaluation episodes.

    python benchmarks/bench_learning.py [--seeds 0] [--final-episodes 100] [-- TRAIN OPTIONS...]

For each training seed, the greedy planner first flies the evaluation callback's episodes (seeds
``10000 + seed`` ..., :data:`agents.train.EVAL_SEED`; the callback flies the same ones at every
evaluation). Then ``coop-auv train`` runs with the options after ``--`` (default: its defaults)
and ``--eval-episodes``; from its ``eval/mhe_error.csv``:

- time to beat greedy: the wall-clock seconds from the start of ``coop-auv train`` until the first
  evaluation whose mean MHE RMSE is below greedy's on those episodes (``null``: never);
- frames/s: the steps trained over the command's wall-clock time (evaluations included);
- the final model against greedy on ``--final-episodes`` held-out episodes (seeds ``1000`` ...):
  their MHE RMSE and the paired difference with its 95 % half-width (``--final-episodes 0``: skipped).

Wall-clock figures move with the machine's other load. The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from agents import train
from agents.config_args import config_from_args
from agents.curves import MHE_ERROR, read_rows
from agents.evaluate import evaluate, paired_difference, summarize
from agents.sb3_policy import run_record

HELD_OUT = 1000  #: the first seed of the final comparison's episodes


def run(seed: int, options: list[str], eval_episodes: int, final_episodes: int, out: Path) -> dict:
    """One training seed: greedy on the callback's episodes, the training, the final comparison."""
    argv = [*options, "--seed", str(seed), "--eval-episodes", str(eval_episodes), "--out", str(out), "--no-progress"]
    config, _ = config_from_args(train.build_parser().parse_args(argv))
    greedy = summarize(evaluate(config, ["greedy"], eval_episodes, train.EVAL_SEED + seed)["greedy"])["mhe_rmse"]
    start = time.perf_counter()
    model = train.train(argv)
    seconds = time.perf_counter() - start
    log = read_rows(out / MHE_ERROR)  # timesteps, seconds, mhe_rmse
    beaten = log[log[:, 2] < greedy] if len(log) else log
    result = {
        "seed": seed,
        "greedy_on_eval_episodes": greedy,
        "best_eval_mhe_rmse": float(log[:, 2].min()) if len(log) else None,
        "time_to_beat_greedy_s": float(beaten[0, 1]) if len(beaten) else None,
        "steps_to_beat_greedy": int(beaten[0, 0]) if len(beaten) else None,
        "train_seconds": seconds,
        "frames_per_s": run_record(model)["timesteps"] / seconds,
    }
    if final_episodes:
        final = evaluate(config, ["greedy", str(model)], final_episodes, HELD_OUT)
        diff, ci = paired_difference(final[str(model)], final["greedy"])
        result |= {
            "final_greedy": summarize(final["greedy"])["mhe_rmse"],
            "final_learned": summarize(final[str(model)])["mhe_rmse"],
            "final_paired": diff,
            "final_paired_ci": ci,
        }
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0], help="training seeds")
    parser.add_argument("--eval-episodes", type=int, default=16, help="the callback's (and greedy's) episodes")
    parser.add_argument("--final-episodes", type=int, default=100, help="held-out episodes of the final comparison")
    parser.add_argument("--out", type=Path, default=None, help="run folders (default: a temporary folder)")
    parser.add_argument("train_options", nargs=argparse.REMAINDER, help="after --: options of coop-auv train")
    args = parser.parse_args()
    options = [o for o in args.train_options if o != "--"]
    with tempfile.TemporaryDirectory() as scratch:
        root = args.out or Path(scratch)
        results = [run(s, options, args.eval_episodes, args.final_episodes, root / f"seed{s}") for s in args.seeds]
    for r in results:
        beat = "never" if r["time_to_beat_greedy_s"] is None else f"{r['time_to_beat_greedy_s']:.0f} s"
        line = f"seed {r['seed']}: greedy {r['greedy_on_eval_episodes']:.2f} m on the eval episodes, best eval "
        line += f"{r['best_eval_mhe_rmse']:.2f} m, beats greedy after {beat}; {r['frames_per_s']:.0f} frames/s"
        if "final_paired" in r:
            line += f"; held out: {r['final_learned']:.2f} vs {r['final_greedy']:.2f} m, paired "
            line += f"{r['final_paired']:+.2f} +- {r['final_paired_ci']:.2f} m"
        print(line)
    print(json.dumps({"options": options, "runs": results}))


if __name__ == "__main__":
    main()
