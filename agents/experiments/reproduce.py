"""Reproduce the paper's simulation (section IV, Fig. 4 and 5) against the Cramér-Rao bound.

    coop-auv reproduce-paper --runs 100 --out runs/paper

The ``"paper"`` preset (sigma_v = 0.5 kn, sigma_phi = 0.3 deg, sigma_r = 10 m, window N = 6,
squared ranges of eq. 5, each ping used once, a ping every 10 s step, 30 m GPS prior; ``--set
paired=True`` reuses each ping at the next node as eq. 4-5 do, which counts it twice), one slave on its
curved (elliptical) mission and one master on a curved path of its own: a circle of
``MASTER_RADIUS`` at ``MASTER_SPEED`` around the area's centre, inside the slave's ellipse.
``--runs`` Monte Carlo runs (seeds ``--seed ...``) of ``--steps`` steps each. ``--master NAME``
flies a scripted policy of :mod:`agents.policies` instead (e.g. ``circle``: closed loop on the
slave's reports, so the geometry, and the bound along it, depend on the noise), or any spec of
:mod:`agents.policy_spec`. Each finished run is kept in ``OUT/episodes.jsonl`` as it ends
(:mod:`agents.journal`); ``--resume`` skips those, and gives the numbers of an uninterrupted run.

Writes to ``--out``: ``fig4_trajectories.png`` (true, DR, EKF and MHE tracks of the first run and
the master's path), ``fig5_errors.png`` (each estimator's error vs time: RMS over the runs with
the 10-90 % band, and the posterior Cramér-Rao bound) and ``results.json``: ``dr_rmse``,
``ekf_rmse``, ``mhe_rmse``, ``pcrlb_rmse`` (m, over every run, node ``k >= N``: after the first
window), the ratios ``*_over_pcrlb``, and each estimator's mean NEES over the same nodes
``*_nees`` with ``*_nees_lo``/``*_nees_hi``, the 95 % chi-square band of the mean of
``*_nees_samples`` independent samples (correlated in time, they spread wider: the band is a
reference; :mod:`agents.consistency`), with the configuration. ``--set key=value`` overrides
the preset (e.g. ``--set range_sigma=1.0``).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from agents import journal
from agents.config_args import CommandParser, UsageError, add_quiet_argument, blame, parse_overrides, shows_progress
from agents.consistency import BAND_NOTE, band_text, nees_fields
from agents.policies import SCRIPTED, MasterPolicy, speed_command
from agents.policy_spec import PolicySpec, load_policy, parse_spec
from coop_auv_env import dataset
from coop_auv_env.config import EnvConfig, make_config
from coop_auv_env.pipeline import ESTIMATORS
from estimators import nees

MASTER_SPEED = 2.0  #: m/s
MASTER_RADIUS = 300.0  #: m
BAND = (10, 90)  #: percentiles of the error band in Fig. 5
STYLE = {"dr": ("tab:red", "DR"), "ekf": ("tab:blue", "EKF"), "mhe": ("tab:green", "MHE")}


class CurvedMaster:
    """Open-loop master on a circle: constant speed and turn rate (``MASTER_SPEED``, ``MASTER_RADIUS``)."""

    name = "curved"

    def reset(self, config: EnvConfig, seed: int | None = None) -> None:
        turn = MASTER_SPEED / MASTER_RADIUS / config.master.max_turn_rate
        self.action = np.array([speed_command(MASTER_SPEED, config.master), turn], np.float32)

    def act(self, observation: np.ndarray) -> np.ndarray:
        return self.action


MASTERS = {"curved": CurvedMaster, **SCRIPTED}  #: the scripted masters ``--master`` names


def master_policy(spec: str) -> MasterPolicy:
    """``"curved"`` (open loop, the default), a scripted policy of :mod:`agents.policies`, or any
    other spec of :mod:`agents.policy_spec`."""
    return parse_spec(spec, MASTERS).load()


def paper_config(steps: int, master: str = "curved", **overrides) -> EnvConfig:
    """The paper preset with one slave and one master; the ``"curved"`` master starts on its
    circle around the area's centre, the others at the slave's start."""
    start = {}
    if master == "curved":
        area = overrides.get("area", make_config("paper").mission.area)
        centre = ((area[0] + area[1]) / 2, (area[2] + area[3]) / 2)
        start = {"master_start": (centre[0] + MASTER_RADIUS, centre[1]), "master_start_heading": math.pi / 2}
    return make_config("paper", **{"n_slaves": 1, "n_masters": 1, "max_cycles": steps, **start, **overrides})


def summarize(data: dataset.Dataset) -> dict[str, float]:
    """RMSE of each online estimator and of the bound over nodes ``k >= N``, the ratios, the
    95 % half-width of the per-run RMSE mean, the mean NEES over the same nodes with its band, and
    the fraction of MHE steps that fell back."""
    skip = data.config.estimator.window
    bound = dataset.pcrlb(data)[:, skip:]
    out = {"pcrlb_rmse": float(np.sqrt((bound**2).mean()))}
    for name in ESTIMATORS:
        offsets = (data.online(name) - data.truth)[:, skip:]
        errors = np.linalg.norm(offsets, axis=-1)
        per_run = np.sqrt((errors**2).mean(axis=(1, 2)))
        out[f"{name}_rmse"] = float(np.sqrt((errors**2).mean()))
        out[f"{name}_rmse_ci"] = float(1.96 * per_run.std(ddof=1) / np.sqrt(len(per_run))) if len(per_run) > 1 else 0.0
        out[f"{name}_over_pcrlb"] = out[f"{name}_rmse"] / out["pcrlb_rmse"]
        out |= nees_fields(name, nees(offsets, data.online_cov(name)[:, skip:]))
    out["mhe_over_ekf"] = out["mhe_rmse"] / out["ekf_rmse"]
    out["mhe_fallback_fraction"] = float((data.mhe_status != 0).mean())
    return out


def fig4_trajectories(path: Path, data: dataset.Dataset) -> None:
    """Fig. 4: the first run's true slave track, its DR, EKF and MHE estimates, the master's path."""
    from matplotlib.figure import Figure

    from agents.experiments.plots import save_figure

    fig = Figure(figsize=(7, 6))
    ax = fig.add_subplot(1, 1, 1)
    ax.plot(*data.master_truth[0, :, 0].T, color="tab:purple", lw=1.0, label="master (true)")
    ax.plot(*data.truth[0, :, 0].T, color="black", lw=1.6, label="slave (true)")
    for name, (colour, label) in STYLE.items():
        ax.plot(*data.online(name)[0, :, 0].T, color=colour, lw=0.9, ls="--" if name == "dr" else "-", label=label)
    ax.plot(*data.truth[0, 0, 0], "ko", ms=4)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"Trajectories, run 1 of {data.episodes} (start: dot)")
    ax.legend(fontsize=8)
    save_figure(fig, path)


def fig5_errors(path: Path, data: dataset.Dataset) -> None:
    """Fig. 5: each estimator's error vs time (RMS over runs, 10-90 % band) and the PCRLB."""
    from matplotlib.figure import Figure

    from agents.experiments.plots import save_figure

    fig = Figure(figsize=(8, 4.5))
    ax = fig.add_subplot(1, 1, 1)
    t = data.time
    for name, (colour, label) in STYLE.items():
        errors = np.linalg.norm(data.online(name) - data.truth, axis=-1).reshape(data.episodes, len(t), -1)
        errors = np.swapaxes(errors, 0, 1).reshape(len(t), -1)
        ax.plot(t, np.sqrt((errors**2).mean(1)), color=colour, label=f"{label} (RMS over runs)")
        ax.fill_between(t, *np.percentile(errors, BAND, axis=1), color=colour, alpha=0.15, lw=0)
    bound = np.sqrt((dataset.pcrlb(data) ** 2).mean(axis=(0, 2)))
    ax.plot(t, bound, color="black", ls=":", lw=1.5, label="√PCRLB")
    ax.axvline(t[data.config.estimator.window], color="0.6", lw=0.8)
    ax.set_yscale("log")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("position error (m)")
    ax.set_title(f"Localization error, {data.episodes} Monte Carlo runs (band: {BAND[0]}-{BAND[1]} %)")
    ax.legend(fontsize=8, ncol=2)
    save_figure(fig, path)


def add_run_arguments(parser: argparse.ArgumentParser, runs: int, steps: int) -> None:
    """``--runs``, ``--steps``, ``--seed``, ``--master``, ``--set``, ``--resume`` and ``--quiet``,
    shared with ``coop-auv sweep``."""
    parser.add_argument("--runs", type=int, default=runs, help="Monte Carlo runs")
    parser.add_argument("--steps", type=int, default=steps, help="steps of 10 s per run")
    parser.add_argument("--seed", type=int, default=0, help="seed of the first run")
    names = ", ".join(MASTERS)
    parser.add_argument("--master", default="curved", help=f"the master's path or policy: {names}, or a policy spec")
    parser.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE", help="a paper-preset override"
    )
    parser.add_argument("--resume", action="store_true", help="skip the runs already kept in OUT/episodes.jsonl")
    add_quiet_argument(parser)


def check_run_arguments(args: argparse.Namespace) -> tuple[dict, PolicySpec]:
    """Validated ``--runs``, ``--steps`` and ``--master``; the ``--set`` overrides as a dict and the master's spec."""
    if args.runs < 1:
        raise UsageError(f"--runs: must be >= 1, got {args.runs}")
    if not 1 <= args.steps <= 10**6:
        raise UsageError(f"--steps: must be in [1, 1000000], got {args.steps}")
    with blame("--master"):
        master = parse_spec(args.master, MASTERS)
    overrides = parse_overrides(args.overrides)
    if "max_cycles" in overrides:
        raise UsageError("--set max_cycles: set by --steps")
    try:
        window = paper_config(args.steps, master.target, **overrides).estimator.window
    except ValueError as error:
        raise UsageError(f"--set {error}") from error
    if args.steps <= window:
        raise UsageError(f"--steps: must be > the MHE window ({window}) to measure after it, got {args.steps}")
    return overrides, master


def kept_runs(args: argparse.Namespace, command: str, config: EnvConfig, master: PolicySpec) -> journal.Journal:
    """The journal of ``OUT/episodes.jsonl`` for a run of ``command`` on ``config`` (``--resume``: continued)."""
    run = journal.run_description(command, config, master=master.label)
    with blame("--out"):
        return journal.Journal(args.out / journal.FILENAME, run, args.resume)


def loaded_master(master: PolicySpec, config: EnvConfig) -> MasterPolicy:
    with blame("--master"):
        return load_policy(master, config)


def build_parser() -> argparse.ArgumentParser:
    parser = CommandParser(prog="coop-auv reproduce-paper", description=__doc__.splitlines()[0], epilog=BAND_NOTE)
    add_run_arguments(parser, runs=100, steps=300)
    parser.add_argument("--out", type=Path, default=Path("runs/paper"), help="folder for the figures and results")
    return parser


def main(argv: list[str] | None = None) -> dict[str, float]:
    args = build_parser().parse_args(argv)
    overrides, master = check_run_arguments(args)
    config = paper_config(args.steps, master.target, **overrides)
    policy = loaded_master(master, config)
    with kept_runs(args, "reproduce-paper", config, master) as kept:
        data = journal.record(
            kept, config, policy, args.runs, args.seed, progress="reproduce-paper" if shows_progress(args) else None
        )
    summary = summarize(data)
    args.out.mkdir(parents=True, exist_ok=True)
    meta = {"runs": args.runs, "steps": args.steps, "seed": args.seed, "master": args.master, "overrides": overrides}
    results = summary | meta | {"config": json.loads(dataset.config_to_json(config))}
    (args.out / "results.json").write_text(json.dumps(results, indent=2))
    fig4_trajectories(args.out / "fig4_trajectories.png", data)
    fig5_errors(args.out / "fig5_errors.png", data)
    print(f"{'':<8}{'RMSE (m)':>10}{'± 95 %':>8}{'/ √PCRLB':>10}{'NEES':>10}{'95 % band':>15}", end="")
    print(f"   after the first window, {args.runs} runs")
    for name in ESTIMATORS:
        ci, ratio = summary[f"{name}_rmse_ci"], summary[f"{name}_over_pcrlb"]
        print(f"{name.upper():<8}{summary[f'{name}_rmse']:>10.2f}{ci:>8.2f}{ratio:>10.2f}", end="")
        print(f"{summary[f'{name}_nees']:>10.4g}{band_text(summary, name):>15}")
    print(f"{'√PCRLB':<8}{summary['pcrlb_rmse']:>10.2f}")
    print(f"NEES: the mean over every run and slave at the nodes k >= N ({summary['mhe_nees_samples']} samples);")
    print(BAND_NOTE)
    print(f"wrote {args.out}/results.json, fig4_trajectories.png, fig5_errors.png")
    return summary


if __name__ == "__main__":
    from agents.cli import run

    run("reproduce-paper")
