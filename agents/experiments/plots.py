"""PNG figures of an evaluation and its diagnostics, and :func:`save_figure`, which writes every
command's figures (matplotlib's Agg canvas; no display needed)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from agents.consistency import DOF
from coop_auv_env.config import EnvConfig
from coop_auv_env.pipeline import ESTIMATORS
from estimators import chi2_band

COLOURS = ["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:gray"]


def short_name(policy: str) -> str:
    """A policy's name in a figure: a model by its run folder (``runs/ppo_s0/model.zip`` and
    ``/tmp/x/ppo_s0/model.zip`` are ``ppo_s0``, ``.../ppo_s0/eval/best_model.zip`` is
    ``ppo_s0/eval/best_model``); another zip by its path without ``runs/`` and ``.zip`` (an
    absolute one by its folder and stem); a scripted name as it is."""
    if not policy.endswith(".zip"):
        return policy
    path = Path(policy).with_suffix("")
    if path.name == "model" and path.parent.name:
        return path.parent.name
    if path.parent.name == "eval" and path.parent.parent.name:
        return str(Path(path.parent.parent.name, "eval", path.name))
    parts = path.parts[-2:] if path.is_absolute() else path.parts
    return str(Path(*(parts[1:] if parts[0] == "runs" and len(parts) > 1 else parts)))


def save_figure(fig: Figure, path: Path) -> None:
    """Write ``fig`` (a bare :class:`~matplotlib.figure.Figure`, no pyplot) to ``path`` as a PNG at 100 dpi."""
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=100, bbox_inches="tight")


def trajectories(path: Path, config: EnvConfig, episodes: dict) -> None:
    """One panel per policy: the masters' and slaves' true tracks and the slaves' MHE tracks."""
    cols = min(len(episodes), 4)
    rows = -(-len(episodes) // cols)
    fig = Figure(figsize=(5 * cols, 5 * rows))
    x0, x1, y0, y1 = config.mission.area
    for k, (name, ep) in enumerate(episodes.items()):
        ax = fig.add_subplot(rows, cols, k + 1)
        ax.plot([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], color="0.6", lw=0.8)
        for i in range(ep.slaves.shape[1]):
            ax.plot(*ep.slaves[:, i].T, color="black", lw=1.0, label="slave (true)" if i == 0 else None)
            ax.plot(*ep.mhe[:, i].T, color="tab:green", lw=0.8, ls="-.", label="slave (MHE)" if i == 0 else None)
        for j in range(ep.masters.shape[1]):
            ax.plot(*ep.masters[:, j].T, color="tab:purple", lw=1.2, label="master" if j == 0 else None)
        ax.set_aspect("equal")
        ax.set_title(f"{short_name(name)}: MHE RMSE {np.sqrt((ep.errors['mhe'] ** 2).mean()):.1f} m")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.legend(loc="upper right", fontsize=7)
    save_figure(fig, path)


def error_vs_time(path: Path, config: EnvConfig, results: dict) -> None:
    """Slave MHE error (solid) and EKF error (dashed), mean over slaves and episodes, vs time."""
    fig = Figure(figsize=(8, 4.5))
    ax = fig.add_subplot(1, 1, 1)
    for k, (name, eps) in enumerate(results.items()):
        colour = COLOURS[k % len(COLOURS)]
        for estimator, style in (("mhe", "-"), ("ekf", "--")):
            mean = np.mean([e.errors[estimator].mean(axis=1) for e in eps], axis=0)
            t = config.decision_interval * np.arange(1, len(mean) + 1)
            ax.plot(t, mean, color=colour, ls=style, label=f"{short_name(name)} ({estimator.upper()})")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("mean slave position error (m)")
    ax.set_yscale("log")
    ax.legend(fontsize=7)
    save_figure(fig, path)


def nees_vs_time(path: Path, config: EnvConfig, results: dict) -> None:
    """One panel per estimator: its NEES, mean over slaves and episodes, vs time per policy, with
    the 95 % band of the mean of as many independent chi-square(2) samples (shaded) and 2 (dotted)."""
    fig = Figure(figsize=(13, 4.5))
    axes = fig.subplots(1, len(ESTIMATORS), sharey=True)
    for ax, estimator in zip(axes, ESTIMATORS):
        for k, (name, eps) in enumerate(results.items()):
            nees = np.concatenate([e.nees[estimator] for e in eps], axis=1)  # (T, episodes * S)
            t = config.decision_interval * np.arange(1, len(nees) + 1)
            ax.plot(t, nees.mean(axis=1), color=COLOURS[k % len(COLOURS)], lw=1.0, label=short_name(name))
        lo, hi = chi2_band(nees.shape[1], DOF)
        ax.axhspan(lo, hi, color="0.5", alpha=0.2, lw=0, label=f"95 % band ({nees.shape[1]} samples)")
        ax.axhline(DOF, color="0.3", lw=0.8, ls=":")
        ax.set_title(estimator.upper())
        ax.set_xlabel("time (s)")
        ax.set_yscale("log")
    axes[0].set_ylabel("mean slave NEES (2-D position)")
    axes[0].legend(fontsize=7)
    save_figure(fig, path)


def comparison(path: Path, summary: dict) -> None:
    """Bar chart of DR, EKF and MHE RMSE per policy with 95 % confidence intervals."""
    fig = Figure(figsize=(max(6, 1.6 * len(summary)), 4.5))
    ax = fig.add_subplot(1, 1, 1)
    names = list(summary)
    x = np.arange(len(names))
    for k, estimator in enumerate(("dr", "ekf", "mhe")):
        values = [summary[n][f"{estimator}_rmse"] for n in names]
        errors = [summary[n][f"{estimator}_rmse_ci"] for n in names]
        ax.bar(x + (k - 1) * 0.27, values, 0.27, yerr=errors, capsize=3, label=estimator.upper())
    ax.set_xticks(x, [short_name(n) for n in names], rotation=20)
    ax.set_ylabel("slave RMSE (m)")
    ax.legend()
    save_figure(fig, path)


def error_vs_spread(path: Path, data: dict) -> None:
    """Per episode, its MHE RMSE against the mean window bearing spread, one colour per policy:
    ``lambda_min`` of the window's range-direction information (left) and the circular spread
    (right); data of :func:`agents.diagnostics.spread_data`."""
    fig = Figure(figsize=(11, 4.5))
    axes = fig.subplots(1, 2, sharey=True)
    for k, (name, d) in enumerate(data.items()):
        colour = COLOURS[k % len(COLOURS)]
        axes[0].scatter(d["min_eigenvalue"], d["mhe_rmse"], s=14, color=colour, label=short_name(name))
        axes[1].scatter(d["circular_spread"], d["mhe_rmse"], s=14, color=colour)
    axes[0].set_xlabel("window min eigenvalue of range-direction information (m$^{-2}$), episode mean")
    axes[1].set_xlabel("window circular spread of bearings, episode mean")
    axes[0].set_ylabel("slave MHE RMSE (m)")
    axes[0].set_yscale("log")
    axes[0].legend(fontsize=7)
    save_figure(fig, path)


def ping_geometry_polar(path: Path, data: dict) -> None:
    """One polar panel per policy: where the master was, seen from each slave, at the pings of
    its first episode (bearing, range), coloured by the information the step added; data of
    :func:`agents.diagnostics.polar_data`."""
    cols = min(len(data), 4)
    rows = -(-len(data) // cols)
    fig = Figure(figsize=(5 * cols, 4.6 * rows))
    fig.subplots_adjust(wspace=0.45, hspace=0.4)
    values = np.concatenate([d["information"] for d in data.values()])
    # the colour scale ends at the 95th percentile: the first pings, on a 30 m prior, dwarf the rest
    top = float(np.quantile(values, 0.95)) if values.size and values.max() > 0 else 1.0
    for k, (name, d) in enumerate(data.items()):
        ax = fig.add_subplot(rows, cols, k + 1, projection="polar")
        order = np.argsort(d["information"], kind="stable")  # the most informative on top
        points = ax.scatter(
            d["bearing"][order], d["range"][order], c=d["information"][order], s=8, cmap="viridis", vmin=0.0, vmax=top
        )
        ax.set_title(f"{short_name(name)}: {len(d['bearing'])} pings, range (m) out", fontsize=9)
        ax.tick_params(labelsize=6)
    fig.colorbar(points, ax=fig.axes, shrink=0.8, extend="max", label="information added (log-det drop)")
    save_figure(fig, path)


def error_bound_geometry(path: Path, data: dict) -> None:
    """One column per policy: the MHE and EKF errors with the PCRLB along the flown path (top),
    the window's min eigenvalue (middle) and the first episode's ping bearings (bottom) vs time;
    data of :func:`agents.diagnostics.bound_data`."""
    fig = Figure(figsize=(4.5 * len(data), 8))
    axes = fig.subplots(3, len(data), sharex=True, squeeze=False)
    for k, (name, d) in enumerate(data.items()):
        top, middle, bottom = axes[:, k]
        top.plot(d["time"], d["mhe"], color="tab:green", label="MHE")
        top.plot(d["time"], d["ekf"], color="tab:blue", ls="--", label="EKF")
        top.plot(d["time"], d["pcrlb"], color="black", ls=":", label="PCRLB")
        top.set_yscale("log")
        top.set_title(short_name(name), fontsize=9)
        middle.plot(d["time"], d["min_eigenvalue"], color="tab:purple")
        bottom.scatter(d["ping_time"], np.degrees(d["ping_bearing"]), s=4, color="tab:orange")
        bottom.set_ylim(-180, 180)
        bottom.set_xlabel("time (s)")
    axes[0, 0].set_ylabel("mean slave error (m)")
    axes[0, 0].legend(fontsize=7)
    axes[1, 0].set_ylabel("window min eigenvalue (m$^{-2}$)")
    axes[2, 0].set_ylabel("ping bearing (deg), episode 1")
    save_figure(fig, path)
