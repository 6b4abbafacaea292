"""Regenerate the tables and figures of the Results page from the commands that produce them.

    python docs/make_results.py [NAME ...] [--list] [--render]

Each experiment runs its commands (``coop-auv`` commands or benchmark scripts) in a scratch
folder, then writes ``docs/results/NAME.md`` (the table, then the commands, the commit and the
date that produced it), ``docs/results/NAME.json`` (the last command's ``results.json``, or a
benchmark's last JSON line, with that provenance) and copies its
figures to ``docs/results/NAME_FIGURE.png``. ``docs/results.md`` includes the ``.md`` files, so
nothing on it is typed by hand. ``--render`` rewrites the ``.md`` files from the kept ``.json``
without running anything. With no names, every experiment runs (hours: the learned masters train
three policies).
"""

from __future__ import annotations

import argparse
import csv
import datetime
import json
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from coop_auv_env.pipeline import ESTIMATORS

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "docs" / "results"


@dataclass(frozen=True)
class Experiment:
    """``commands`` run in order (``{scratch}`` is the scratch folder); the last one's ``--out`` is read."""

    commands: tuple[tuple[str, ...], ...]
    table: Callable[[dict], str]
    figures: tuple[tuple[str, str], ...] = ()  #: (file the last command writes, caption)
    labels: tuple[tuple[str, str], ...] = ()  #: policy spec -> the name shown in a table


def estimator_table(results: dict) -> str:
    """``reproduce-paper``'s results: RMSE with its 95 % interval, over the bound, mean NEES with its band."""
    band = f"[{results['mhe_nees_lo']:.2f}, {results['mhe_nees_hi']:.2f}]"
    rows = ["| estimator | RMSE (m) | ± 95 % | / √PCRLB | NEES |", "|---|---|---|---|---|"]
    for e in ESTIMATORS:
        r = {k: results[f"{e}_{k}"] for k in ("rmse", "rmse_ci", "over_pcrlb", "nees")}
        rows.append(f"| {e.upper()} | {r['rmse']:.2f} | {r['rmse_ci']:.2f} | {r['over_pcrlb']:.2f} | {r['nees']:.3g} |")
    rows.append(f"| √PCRLB | {results['pcrlb_rmse']:.2f} | | 1 | |")
    after = f"{results['runs']} runs of {results['steps']} steps, after the first window; NEES band {band}."
    return "\n".join(rows) + f"\n\n{after}"


def policy_table(results: dict) -> str:
    """``evaluate``'s results: per policy the MHE RMSE and NEES, EKF, DR, contact, distance, paired difference."""
    labels = dict(results["labels"])
    first = next(iter(results["policies"]))
    rows = [
        "| policy | MHE RMSE (m) / NEES | EKF RMSE / NEES | DR RMSE | contact | distance (km) "
        f"| MHE − {labels.get(first, first)}, paired (m) |",
        "|---|---|---|---|---|---|---|",
    ]
    for spec, r in results["policies"].items():
        paired = "0" if spec == first else f"{r['mhe_rmse_minus_first']:+.2f} ± {r['mhe_rmse_minus_first_ci']:.2f}"
        rows.append(
            f"| {labels.get(spec, spec)} | {r['mhe_rmse']:.2f} ± {r['mhe_rmse_ci']:.2f} / {r['mhe_nees']:.2f} | "
            f"{r['ekf_rmse']:.2f} / {r['ekf_nees']:.2f} | {r['dr_rmse']:.2f} | {r['contact_fraction']:.2f} | "
            f"{r['distance_travelled'] / 1000:.2f} | {paired} |"
        )
    some = next(iter(results["policies"].values()))
    return "\n".join(rows) + (
        f"\n\n{results['episodes']} episodes; ± is the 95 % interval over episodes; "
        f"NEES band [{some['mhe_nees_lo']:.2f}, {some['mhe_nees_hi']:.2f}]."
    )


def sweep_table(results: dict) -> str:
    """``sweep``'s own Markdown table."""
    return results["markdown"].strip()


def consistency_table(results: dict) -> str:
    """``bench_consistency.py``'s rows: RMSE / mean NEES per world and model, for each master."""
    rows, masters = results["rows"], list(dict.fromkeys(r["master"] for r in results["rows"]))
    cell = {(r["master"], r["world"], r["model"]): r for r in rows}
    head = "| world | model | DR | " + " | ".join(f"{e.upper()} ({m})" for m in masters for e in ("ekf", "mhe")) + " |"
    lines = [head, "|---" * (3 + 2 * len(masters)) + "|"]
    for world, model in dict.fromkeys((r["world"], r["model"]) for r in rows):
        first = cell[masters[0], world, model]
        cells = [
            f"{cell[m, world, model][e]['rmse']:.2f} / {cell[m, world, model][e]['nees']:.1f}"
            for m in masters
            for e in ("ekf", "mhe")
        ]
        dr = f"{first['dr']['rmse']:.2f} / {first['dr']['nees']:.1f}"
        lines.append(f"| {world} | {model} | {dr} | " + " | ".join(cells) + " |")
    lo, hi = results["nees_band"]
    return "\n".join(lines) + (
        f"\n\nRMSE (m) / mean NEES over the second half of {results['episodes']} episodes of 200 steps; "
        f"2 is consistent, and the 95 % band of as many independent samples is [{lo:.2f}, {hi:.2f}]. "
        "`white`: the biases as white covariance and no bias states; `bias`: the default."
    )


def bound_table(results: dict) -> str:
    """``bench_realistic_bound.py``'s rows: RMSE of each estimator against the bias-aware bound."""
    lines = ["| master | world | DR | EKF | MHE | √PCRLB | MHE / √PCRLB | MHE NEES |", "|---" * 8 + "|"]
    for r in results["rows"]:
        lines.append(
            f"| {r['master']} | {r['world']} | {r['dr']:.2f} | {r['ekf']:.2f} | {r['mhe']:.2f} | {r['bound']:.2f} | "
            f"{r['mhe_over_bound']:.2f} | {r['mhe_nees']:.2f} |"
        )
    return "\n".join(lines) + f"\n\nRMSE (m) over the second half of {results['episodes']} episodes of 200 steps."


PAPER = ("reproduce-paper", "--runs", "100")
SWEEP = ("sweep", "--runs", "20")
TRAIN = ("train", "--eval-episodes", "16", "--eval-freq", "100000", "--no-progress")
ERRORS = ("fig5_errors.png", "Fig. 5: RMS error against time, with the bound")
CELLS = ("sweep.png", "EKF and MHE RMSE over the bound, per cell")
TIME = ("error_vs_time.png", "Each policy's slaves' MHE error against time, mean over episodes")
MODELS = tuple(f"{{scratch}}/ppo_s{s}/model.zip" for s in range(3))

EXPERIMENTS: dict[str, Experiment] = {
    "paper": Experiment(
        (PAPER,),
        estimator_table,
        (("fig4_trajectories.png", "Fig. 4: true, DR, EKF and MHE tracks"), ERRORS),
    ),
    "paper_cm": Experiment(((*PAPER, "--set", "range_sigma=0.01"),), estimator_table, (ERRORS,)),
    "paper_circle_1m": Experiment(
        ((*PAPER, "--master", "circle", "--set", "range_sigma=1.0"),), estimator_table, (ERRORS,)
    ),
    "sweep_curved": Experiment((SWEEP,), sweep_table, (CELLS,)),
    "sweep_circle": Experiment(((*SWEEP, "--master", "circle"),), sweep_table, (CELLS,)),
    "consistency": Experiment((("benchmarks/bench_consistency.py", "--episodes", "8"),), consistency_table),
    "realistic_bound": Experiment((("benchmarks/bench_realistic_bound.py", "--episodes", "8"),), bound_table),
    "scripted_masters": Experiment(
        (("evaluate", "--policies", "greedy,circle,abeam,stationary", "--episodes", "300", "--seed", "1000"),),
        policy_table,
        (TIME,),
    ),
    "learned_masters": Experiment(
        (
            *((*TRAIN, "--seed", str(s), "--out", f"{{scratch}}/ppo_s{s}") for s in range(3)),
            (
                "evaluate",
                "--engine",
                "batched",
                "--policies",
                ",".join(("greedy", *MODELS)),
                "--episodes",
                "300",
                "--seed",
                "1000",
            ),
        ),
        policy_table,
        (TIME,),
        tuple((m, f"PPO (the default `coop-auv train`), seed {s}") for s, m in enumerate(MODELS)),
    ),
}


def commit() -> str:
    """The checkout's short commit, ``+`` if tracked files that can change a result (outside the
    documentation) differ from it."""
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True)
    status = ["git", "status", "--porcelain", "-uno", "--", ".", ":!docs", ":!README.md"]
    dirty = subprocess.run(status, cwd=ROOT, capture_output=True, text=True)
    return head.stdout.strip() + ("+" if dirty.stdout.strip() else "")


def shown(command: str) -> str:
    """A command as a user types it: ``benchmarks/X.py ...`` runs on python, the rest on ``coop-auv``."""
    return f"python {command}" if command.split()[0].endswith(".py") else f"coop-auv {command}"


def run(name: str, experiment: Experiment) -> dict:
    """Run ``experiment``'s commands; its results with their provenance, figures copied.

    A benchmark script's results are the JSON object of its last line; a command's, the files of
    its ``--out`` folder."""
    with tempfile.TemporaryDirectory() as scratch:
        out = Path(scratch) / "out"
        commands = [[a.replace("{scratch}", scratch) for a in c] for c in experiment.commands]
        script = commands[-1][0].endswith(".py")
        if not script:
            commands[-1] += ["--out", str(out)]
        for command in commands:
            print(shown(" ".join(command)), flush=True)
            python = [sys.executable] if command[0].endswith(".py") else [sys.executable, "-m", "agents.cli"]
            done = subprocess.run([*python, *command], cwd=ROOT, check=True, stdout=subprocess.PIPE, text=True)
            print(done.stdout, end="", flush=True)
        if script:
            results = json.loads(done.stdout.strip().splitlines()[-1])
        elif (out / "sweep.md").exists():
            results = {"markdown": (out / "sweep.md").read_text()}
        elif commands[-1][0] == "evaluate":
            policies = json.loads((out / "results.json").read_text())
            results = {"policies": {spec.replace(scratch, "RUN"): r for spec, r in policies.items()}}
            with open(out / "episodes.csv") as f:
                results["episodes"] = len({row["episode"] for row in csv.DictReader(f)})
        else:
            results = json.loads((out / "results.json").read_text())
        for figure, _ in experiment.figures:
            shutil.copyfile(out / figure, RESULTS / f"{name}_{figure}")
    typed = [" ".join(c).replace(f" --out {out}", "").replace(scratch, "RUN") for c in commands]
    date = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d")
    labels = [(spec.replace("{scratch}", "RUN"), label) for spec, label in experiment.labels]
    return results | {"commands": typed, "commit": commit(), "date": date, "labels": labels}


def render(name: str, experiment: Experiment, results: dict) -> str:
    commands = "\n".join(shown(c) for c in results["commands"])
    figures = "".join(f"\n![{caption}](results/{name}_{f})\n" for f, caption in experiment.figures)
    return (
        f"{experiment.table(results)}\n\nProduced by `python docs/make_results.py {name}` at commit "
        f"{results['commit']} on {results['date']}, which ran:\n\n```bash\n{commands}\n```\n{figures}"
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", help=f"experiments (default: all): {', '.join(EXPERIMENTS)}")
    parser.add_argument("--list", action="store_true", help="list the experiments and their commands")
    parser.add_argument("--render", action="store_true", help="rewrite the pages from the kept results only")
    args = parser.parse_args(argv)
    unknown = [n for n in args.names if n not in EXPERIMENTS]
    if unknown:
        allowed = ", ".join(EXPERIMENTS)
        parser.exit(2, f"make_results.py: error: unknown experiment {unknown[0]!r}; allowed: {allowed}\n")
    if args.list:
        for name, experiment in EXPERIMENTS.items():
            print(name, *(f"\n  {shown(' '.join(c))}" for c in experiment.commands))
        return
    RESULTS.mkdir(exist_ok=True)
    for name in args.names or EXPERIMENTS:
        experiment, kept = EXPERIMENTS[name], RESULTS / f"{name}.json"
        if not args.render:
            kept.write_text(json.dumps(run(name, experiment), indent=1) + "\n")
        (RESULTS / f"{name}.md").write_text(render(name, experiment, json.loads(kept.read_text())))
        print(f"wrote {RESULTS / name}.md")


if __name__ == "__main__":
    main()
