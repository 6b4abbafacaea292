"""Where MHE earns its cost: EKF and MHE RMSE over the Cramér-Rao bound across conditions.

    coop-auv sweep --runs 20 --out runs/sweep

The setting of ``coop-auv reproduce-paper`` (paper preset, one slave, the curved master; 10 s
steps) over a grid of prior uncertainty (5 m: well initialized, 30 m), range noise (1 m, 10 m),
ping interval (every step, every 3rd: 10 s, 30 s) and packet loss (0, 30 %), ``--runs`` Monte
Carlo runs per cell. Prints a Markdown table (RMSE after the first window, m, and the ratios to
the bound, with the issue's targets: well initialized MHE <= 1.1 x bound; 30 m prior MHE <= 1.5 x
bound and <= 0.25 x EKF; and each estimator's mean NEES over the same nodes with the 95 %
chi-square band of the mean of as many independent samples, a reference since they are correlated
in time: :mod:`agents.consistency`) and writes ``sweep.json``, ``sweep.md`` and ``sweep.png`` to
``--out``. Each finished run is kept in ``OUT/episodes.jsonl`` as it ends (:mod:`agents.journal`);
``--resume`` skips those.
"""

from __future__ import annotations

import argparse
import itertools
import json
from pathlib import Path

import numpy as np

from agents import journal
from agents.config_args import CommandParser, UsageError, shows_progress
from agents.consistency import BAND_NOTE, band_text
from agents.experiments.reproduce import (
    add_run_arguments,
    check_run_arguments,
    kept_runs,
    loaded_master,
    paper_config,
    summarize,
)

PRIORS = (5.0, 30.0)  #: m, initial_sigma
RANGE_SIGMAS = (1.0, 10.0)  #: m
PING_INTERVALS = (10.0, 30.0)  #: s, one master's TDMA slot (the step stays 10 s)
LOSSES = (0.0, 0.3)  #: packet-loss probability
STEP = 10.0  #: s, decision interval


def cell_overrides(prior: float, range_sigma: float, ping: float, loss: float) -> dict[str, float]:
    return {
        "initial_sigma": prior,
        "range_sigma": range_sigma,
        "slot_duration": ping,
        "decision_interval": STEP,
        "loss_near": loss,
        "loss_far": loss,
    }


def targets(cell: dict) -> str:
    """The issue's targets for the cell: met (``ok``) or missed, by how much."""
    if cell["prior"] <= 5.0:
        checks = [("MHE/√PCRLB", cell["mhe_over_pcrlb"], 1.1)]
    else:
        checks = [("MHE/√PCRLB", cell["mhe_over_pcrlb"], 1.5), ("MHE/EKF", cell["mhe_over_ekf"], 0.25)]
    missed = [f"{name} {value:.2f} > {limit}" for name, value, limit in checks if value > limit]
    return "; ".join(missed) if missed else "ok"


def markdown(cells: list[dict]) -> str:
    head = "| prior | σ_r | ping | loss | DR | EKF | MHE | √PCRLB | EKF/√PCRLB | MHE/√PCRLB | MHE/EKF "
    head += "| DR NEES | EKF NEES | MHE NEES | NEES 95 % band | targets |"
    rows = [head, "|" + "---|" * 16]
    for c in cells:
        rows.append(
            f"| {c['prior']:g} m | {c['range_sigma']:g} m | {c['ping']:g} s | {c['loss']:.0%} "
            f"| {c['dr_rmse']:.1f} | {c['ekf_rmse']:.2f} | {c['mhe_rmse']:.2f} | {c['pcrlb_rmse']:.2f} "
            f"| {c['ekf_over_pcrlb']:.2f} | {c['mhe_over_pcrlb']:.2f} | {c['mhe_over_ekf']:.2f} "
            f"| {c['dr_nees']:.2f} | {c['ekf_nees']:.2f} | {c['mhe_nees']:.2f} | {band_text(c, 'mhe')} "
            f"| {c['targets']} |"
        )
    samples = f"NEES: the mean over every run at the nodes k >= N, {cells[0]['mhe_nees_samples']} samples per cell;"
    return "\n".join(rows) + f"\n\n{samples}\n{BAND_NOTE}"


def plot(path: Path, cells: list[dict]) -> None:
    """EKF and MHE RMSE over the bound per cell (log scale), with the 1.1 and 1.5 target lines."""
    from matplotlib.figure import Figure

    from agents.experiments.plots import save_figure

    fig = Figure(figsize=(11, 4.5))
    ax = fig.add_subplot(1, 1, 1)
    x = np.arange(len(cells))
    for k, (name, colour) in enumerate((("ekf", "tab:blue"), ("mhe", "tab:green"))):
        ax.bar(x + (k - 0.5) * 0.4, [c[f"{name}_over_pcrlb"] for c in cells], 0.4, color=colour, label=name.upper())
    for level in (1.0, 1.1, 1.5):
        ax.axhline(level, color="0.3", lw=0.8, ls="-" if level == 1.0 else ":")
    labels = [f"{c['prior']:g}/{c['range_sigma']:g}/{c['ping']:g}/{c['loss']:.0%}" for c in cells]
    ax.set_xticks(x, labels, rotation=60, fontsize=8)
    ax.set_yscale("log")
    ax.set_ylabel("RMSE / √PCRLB")
    ax.set_xlabel("prior (m) / range σ (m) / ping interval (s) / loss")
    ax.legend()
    save_figure(fig, path)


def build_parser() -> argparse.ArgumentParser:
    parser = CommandParser(prog="coop-auv sweep", description=__doc__.splitlines()[0], epilog=BAND_NOTE)
    add_run_arguments(parser, runs=20, steps=300)
    parser.add_argument("--out", type=Path, default=Path("runs/sweep"), help="folder for sweep.json/.md/.png")
    return parser


def main(argv: list[str] | None = None) -> list[dict]:
    args = build_parser().parse_args(argv)
    overrides, master = check_run_arguments(args)
    swept = sorted(set(overrides) & set(cell_overrides(0.0, 0.0, 0.0, 0.0)))
    if swept:
        raise UsageError(f"--set {swept[0]}: the sweep sets it in every cell")
    base = paper_config(args.steps, master.target, **overrides)
    policy = loaded_master(master, base)
    cells = []
    grid = list(itertools.product(PRIORS, RANGE_SIGMAS, PING_INTERVALS, LOSSES))
    with kept_runs(args, "sweep", base, master) as kept:
        for k, values in enumerate(grid):
            config = paper_config(args.steps, master.target, **overrides, **cell_overrides(*values))
            progress = f"cell {k + 1}/{len(grid)}" if shows_progress(args) else None
            data = journal.record(kept, config, policy, args.runs, args.seed, progress, key=values)
            cell = dict(zip(("prior", "range_sigma", "ping", "loss"), values)) | summarize(data)
            cells.append(cell | {"targets": targets(cell)})
    table = markdown(cells)
    print(table)
    args.out.mkdir(parents=True, exist_ok=True)
    meta = {"runs": args.runs, "steps": args.steps, "seed": args.seed, "master": args.master, "overrides": overrides}
    (args.out / "sweep.json").write_text(json.dumps(meta | {"cells": cells}, indent=2))
    (args.out / "sweep.md").write_text(table + "\n")
    plot(args.out / "sweep.png", cells)
    print(f"wrote {args.out}/sweep.json, sweep.md, sweep.png")
    return cells


if __name__ == "__main__":
    from agents.cli import run

    run("sweep")
