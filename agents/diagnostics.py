"""Why one master path beats another: the ping geometry and information of evaluation episodes.

    coop-auv analyze RUN_DIR [--out DIR]

Every episode of ``coop-auv evaluate`` carries, per slave and step, the quantities of
:mod:`estimators.geometry` (from what the slave logged, no truth) and the bias-aware posterior
Cramér-Rao bound along the path actually flown (:func:`coop_auv_env.dataset.bound_along`, from
the truth): :func:`episode_diagnostics`. ``evaluate --out`` adds their per-episode means to
``episodes.csv`` and ``results.json`` (:func:`episode_metrics`), keeps the per-step arrays in
``diagnostics.npz`` and draws :data:`FIGURES`; ``coop-auv analyze RUN_DIR`` draws them again from
those files (``episodes.csv`` and ``diagnostics.npz``) without running an episode, the same
plotted numbers bit for bit. ``coop_auv_env.dataset.diagnostics`` gives the same arrays for a
recorded dataset.
"""

from __future__ import annotations

import argparse
import csv
import json
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from agents.config_args import CommandParser, UsageError
from coop_auv_env.config import EnvConfig
from coop_auv_env.dataset import bound_along
from estimators import Motion, Ranges, geometry

FILENAME = "diagnostics.npz"  #: the per-step arrays of an evaluation, beside ``episodes.csv``
FIGURES = ("error_vs_spread.png", "ping_geometry_polar.png", "error_bound_geometry.png")
#: the per-episode columns :func:`episode_metrics` adds (``episodes.csv``, ``results.json``)
METRICS = ("window_min_eigenvalue", "window_circular_spread", "mean_ping_range", "information_per_slave", "pcrlb_rmse")
#: the per-step arrays kept per policy in :data:`FILENAME`, each ``(episodes, T, S[, M])``
STORED = ("error_mhe", "error_ekf", "bearing", "range", "information", "window_min_eigenvalue", "pcrlb")

Store = dict[str, dict[str, np.ndarray]]  #: per policy label, :data:`STORED` arrays by name


def episode_diagnostics(
    config: EnvConfig,
    estimate: np.ndarray,
    truth: np.ndarray,
    prior_cov: np.ndarray,
    true_parameters: np.ndarray,
    motions: Sequence[Motion],
    ranges: Sequence[Ranges],
    information: np.ndarray,
) -> dict[str, np.ndarray]:
    """One episode's per-step diagnostics of its ``S`` slaves over ``T`` steps.

    Parameters:
        config: the episode's configuration (its MHE ``window``).
        estimate: ``(T + 1, S, 2)`` m, the slaves' MHE estimates at the nodes (bearings from there).
        truth: ``(T + 1, S, 2)`` m, their true positions (the bound's path).
        prior_cov: ``(S, 2, 2)`` m^2, the prior every estimator started from.
        true_parameters: ``(S, 3)``, the episode's bias parameters (:data:`estimators.PARAMETERS`).
        motions, ranges: the ``T`` steps' dead-reckoned motions and raw ranges (``S`` rows, a slot per master).
        information: ``(T, S)``, what each step's ranges added to the EKF (``infos[slave]["information"]``).

    Returns :func:`estimators.geometry.step_diagnostics`' arrays, ``information`` and ``pcrlb``
    ``(T, S)`` m (the bound at each step's node).
    """
    heard = np.stack([r.mask for r in ranges])
    anchor = np.where(heard[..., None], np.stack([r.anchor for r in ranges]), 0.0)
    values = {name: np.where(heard, np.stack([getattr(r, name) for r in ranges]), 0.0) for name in ("range", "sigma")}
    out = geometry.step_diagnostics(
        estimate[1:], anchor, heard, values["range"], np.where(heard, values["sigma"], 1.0), config.estimator.window
    )
    bound = bound_along(config, prior_cov, motions, ranges, np.swapaxes(truth, 0, 1), true_parameters)
    return out | {"information": np.asarray(information, dtype=float), "pcrlb": bound[:, 1:].T}


def defined_mean(values: np.ndarray) -> float:
    """The mean of the finite entries of ``values``; NaN if there is none."""
    finite = np.asarray(values)[np.isfinite(values)]
    return float(finite.mean()) if finite.size else float("nan")


def episode_metrics(diagnostics: Mapping[str, np.ndarray]) -> dict[str, float]:
    """:data:`METRICS` of one episode: the means over slaves and steps of ``lambda_min(G_k)``
    (m^-2) and of the circular spread (steps with a ping in the window), the mean range of the
    heard pings (m), the information the ranges added to each slave's EKF over the episode
    (summed over steps, mean over slaves), and the bound's RMS over slaves and steps (m)."""
    return {
        "window_min_eigenvalue": float(diagnostics["window_min_eigenvalue"].mean()),
        "window_circular_spread": defined_mean(diagnostics["window_circular_spread"]),
        "mean_ping_range": defined_mean(diagnostics["range"]),
        "information_per_slave": float(diagnostics["information"].sum(0).mean()),
        "pcrlb_rmse": float(np.sqrt(np.square(diagnostics["pcrlb"]).mean())),
    }


def store_of(results: Mapping[str, Sequence]) -> Store:
    """The :data:`STORED` arrays of evaluation ``results`` (episodes by policy label), episodes stacked."""
    out = {}
    for label, episodes in results.items():
        per = {"error_mhe": [e.errors["mhe"] for e in episodes], "error_ekf": [e.errors["ekf"] for e in episodes]}
        per |= {name: [e.diagnostics[name] for e in episodes] for name in STORED if name not in per}
        out[label] = {name: np.stack(v) for name, v in per.items()}
    return out


def save_store(path: Path, store: Store, decision_interval: float) -> None:
    arrays = {f"{k}/{name}": v for k, per in enumerate(store.values()) for name, v in per.items()}
    np.savez_compressed(path, policies=np.array(list(store)), decision_interval=decision_interval, **arrays)


def load_store(path: Path) -> tuple[Store, float]:
    """What :func:`save_store` wrote: the store and the decision interval (s)."""
    with np.load(path, allow_pickle=False) as data:
        labels = [str(label) for label in data["policies"]]
        store = {label: {name: data[f"{k}/{name}"] for name in STORED} for k, label in enumerate(labels)}
        return store, float(data["decision_interval"])


def spread_data(rows: Sequence[Mapping[str, float]]) -> dict[str, dict[str, np.ndarray]]:
    """Per policy, per episode (``episodes.csv`` rows): MHE RMSE against the window spread."""
    out: dict[str, dict[str, list]] = {}
    for row in rows:
        per = out.setdefault(str(row["policy"]), {"min_eigenvalue": [], "circular_spread": [], "mhe_rmse": []})
        per["min_eigenvalue"].append(float(row["window_min_eigenvalue"]))
        per["circular_spread"].append(float(row["window_circular_spread"]))
        per["mhe_rmse"].append(float(row["mhe_rmse"]))
    return {label: {k: np.array(v) for k, v in per.items()} for label, per in out.items()}


def polar_data(store: Store) -> dict[str, dict[str, np.ndarray]]:
    """Per policy, every ping of its first episode (all slaves): its bearing (rad), range (m) and
    the information its step added."""
    out = {}
    for label, per in store.items():
        heard = np.isfinite(per["bearing"][0])
        information = np.broadcast_to(per["information"][0][..., None], heard.shape)
        out[label] = {
            "bearing": per["bearing"][0][heard],
            "range": per["range"][0][heard],
            "information": information[heard],
        }
    return out


def bound_data(store: Store, decision_interval: float) -> dict[str, dict[str, np.ndarray]]:
    """Per policy, vs time: the MHE and EKF errors (mean over episodes and slaves), the bound
    (RMS over them), ``lambda_min(G_k)`` (mean over them), and the first episode's ping bearings."""
    out = {}
    for label, per in store.items():
        steps = per["error_mhe"].shape[1]
        heard = np.isfinite(per["bearing"][0])
        step = np.broadcast_to(np.arange(steps)[:, None, None], heard.shape)
        out[label] = {
            "time": decision_interval * np.arange(1, steps + 1),
            "mhe": per["error_mhe"].mean(axis=(0, 2)),
            "ekf": per["error_ekf"].mean(axis=(0, 2)),
            "pcrlb": np.sqrt(np.square(per["pcrlb"]).mean(axis=(0, 2))),
            "min_eigenvalue": per["window_min_eigenvalue"].mean(axis=(0, 2)),
            "ping_time": decision_interval * (step[heard] + 1),
            "ping_bearing": per["bearing"][0][heard],
        }
    return out


def figure_data(rows: Sequence[Mapping[str, float]], store: Store, decision_interval: float) -> dict[str, dict]:
    """What each of :data:`FIGURES` plots, by file name."""
    return dict(zip(FIGURES, (spread_data(rows), polar_data(store), bound_data(store, decision_interval))))


def draw(out: Path, data: Mapping[str, dict]) -> None:
    """Draw :data:`FIGURES` into ``out`` from :func:`figure_data`."""
    from agents.experiments import plots  # matplotlib only when drawing

    drawers = (plots.error_vs_spread, plots.ping_geometry_polar, plots.error_bound_geometry)
    for name, drawer in zip(FIGURES, drawers):
        drawer(out / name, data[name])


def write(out: Path, config: EnvConfig, results: Mapping[str, Sequence], rows: Sequence[Mapping]) -> dict[str, dict]:
    """``evaluate --out``'s part: :data:`FILENAME` and :data:`FIGURES`; returns the plotted data."""
    store = store_of(results)
    save_store(out / FILENAME, store, config.decision_interval)
    data = figure_data(rows, store, config.decision_interval)
    draw(out, data)
    return data


def print_table(summary: Mapping[str, Mapping[str, float]]) -> None:
    """The policies' geometry beside their MHE RMSE (:data:`METRICS`, means over episodes)."""
    head = f"{'policy':<28}{'MHE RMSE':>10}{'min eig':>10}{'circ spread':>13}{'range':>9}{'info':>9}{'PCRLB':>9}"
    print(head)
    for name, s in summary.items():
        label = name if len(name) <= 27 else "…" + name[-26:]
        cells = f"{s['mhe_rmse']:>10.2f}{s['window_min_eigenvalue']:>10.3g}{s['window_circular_spread']:>13.3f}"
        print(
            f"{label:<28}{cells}{s['mean_ping_range']:>9.0f}{s['information_per_slave']:>9.1f}{s['pcrlb_rmse']:>9.2f}"
        )
    print("min eig: lambda_min of the MHE window's range-direction information (m^-2); circ spread: 1 - mean")
    print("resultant length of the window's bearings; range: m; info: EKF log-det drop per slave per episode;")
    print("PCRLB: the bias-aware bound along the flown path, RMS over slaves and steps (m). docs/diagnostics.md")


def read_rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def analyze(run_dir: Path, out: Path | None = None) -> dict[str, dict]:
    """Redraw :data:`FIGURES` of the evaluation in ``run_dir`` into ``out`` (default: ``run_dir``);
    returns the plotted data. A :class:`UsageError` naming ``RUN_DIR`` if a file is missing."""
    for name in ("episodes.csv", FILENAME, "results.json"):
        if not (run_dir / name).is_file():
            raise UsageError(f"RUN_DIR: {run_dir} has no {name} (the --out folder of coop-auv evaluate, this version)")
    rows = read_rows(run_dir / "episodes.csv")
    missing = [name for name in METRICS if rows and name not in rows[0]]
    if missing or not rows:
        raise UsageError(f"RUN_DIR: {run_dir / 'episodes.csv'} lacks the columns {missing or METRICS}")
    store, interval = load_store(run_dir / FILENAME)
    data = figure_data(rows, store, interval)
    out = run_dir if out is None else out
    out.mkdir(parents=True, exist_ok=True)
    draw(out, data)
    print_table(json.loads((run_dir / "results.json").read_text()))
    return data


def build_parser() -> argparse.ArgumentParser:
    parser = CommandParser(prog="coop-auv analyze", description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", metavar="RUN_DIR", type=Path, help="the --out folder of a coop-auv evaluate run")
    parser.add_argument("--out", type=Path, default=None, help="folder for the figures (default: RUN_DIR)")
    return parser


def main(argv: list[str] | None = None) -> dict[str, dict]:
    args = build_parser().parse_args(argv)
    if not args.run_dir.is_dir():
        raise UsageError(f"RUN_DIR: {args.run_dir} is not a folder")
    data = analyze(args.run_dir, args.out)
    print(f"wrote {', '.join(FIGURES)} in {args.out or args.run_dir}")
    return data


if __name__ == "__main__":
    from agents.cli import run

    run("analyze")
