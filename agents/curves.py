"""Learning curves of a ``coop-auv train`` run: the logs its callbacks write, and their plot.

The run folder holds ``eval/evaluations.npz`` (SB3's ``EvalCallback`` log: ``timesteps`` and
``results``, the evaluation episodes' returns), ``eval/mhe_error.csv`` (per evaluation, the steps,
the seconds since training started and the mean over its episodes of their MHE RMSE, m) and
``train_episodes.csv`` (each training episode's return and length at the step it ended).
:func:`plot_learning_curves` draws them in ``learning_curves.png``. A resumed run keeps the
entries of its logs up to its checkpoint's steps, as an uninterrupted run has them.
"""

from __future__ import annotations

import csv
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from stable_baselines3.common.callbacks import BaseCallback, EvalCallback
from stable_baselines3.common.vec_env import VecEnv

from agents.experiments.plots import save_figure

EVALUATIONS = Path("eval") / "evaluations.npz"
MHE_ERROR = Path("eval") / "mhe_error.csv"
TRAIN_EPISODES = Path("train_episodes.csv")
FIGURE = Path("learning_curves.png")


def _text_rows(path: Path) -> list[list[str]]:
    if not path.is_file():
        return []
    with path.open(newline="") as file:
        return list(csv.reader(file))[1:]


def read_rows(path: Path) -> np.ndarray:
    """A CSV log's rows (below its header) as a 2-D float array; no rows if there is no file."""
    rows = _text_rows(path)
    return np.array(rows, float) if rows else np.zeros((0, 0))


def append_rows(path: Path, rows: Iterable[Sequence[Any]]) -> None:
    """Append ``rows`` to the CSV log ``path``."""
    with path.open("a", newline="") as file:
        csv.writer(file).writerows(rows)


def restart_log(path: Path, header: Sequence[str], until: int | None) -> None:
    """Start the CSV log ``path`` afresh, or (``until`` steps: a resumed run) keep its rows up to there."""
    kept = [row for row in _text_rows(path) if until is not None and int(row[0]) <= until]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(",".join(header) + "\n")
    append_rows(path, kept)


class EpisodeLog(BaseCallback):
    """Appends each training episode's return and length (``VecMonitor``'s ``episode`` info) to
    ``run_dir/train_episodes.csv`` as it ends, so an interrupted run keeps them.

    Parameters:
        run_dir: the run folder.
        until: a resumed run's checkpoint steps (earlier rows up to there are kept), or ``None``.
    """

    def __init__(self, run_dir: Path, until: int | None = None) -> None:
        super().__init__()
        self.path, self.until = run_dir / TRAIN_EPISODES, until

    def _init_callback(self) -> None:
        restart_log(self.path, ("timesteps", "return", "length"), self.until)

    def _on_step(self) -> bool:
        ended = [info["episode"] for info in self.locals["infos"] if "episode" in info]
        if ended:
            append_rows(self.path, ((self.num_timesteps, float(e["r"]), e["l"]) for e in ended))
        return True


class MheEvalCallback(EvalCallback):
    """SB3's ``EvalCallback`` (logging to ``run_dir/eval``) on fixed episodes, that also writes
    ``eval/mhe_error.csv``: per evaluation, the steps trained, the wall-clock seconds since ``start``
    (``time.perf_counter()`` when the command started; default: when this callback was made) and
    the mean over its episodes of their MHE RMSE over slaves and steps (m, from the step infos'
    ``rms_errors["mhe"]``: what ``coop-auv evaluate`` reports of the same episodes).

    Every evaluation reseeds ``eval_env`` with ``seed``, so all fly the same episodes: with one
    master, env ``e`` flies the episode of seed ``seed + e`` (:class:`agents.vec_env.MasterVecEnv`),
    the episodes of ``coop-auv evaluate --seed SEED --episodes n_envs``. It reads the infos in the
    hook ``EvalCallback`` gives ``evaluate_policy`` (its ``_log_success_callback``), so exactly the
    episodes the evaluation counts. Resumed at ``until`` steps, it keeps the earlier evaluations up
    to there (and the best mean return among them) if they had as many episodes; a new run
    (``until=None``) drops an earlier run's. Further keyword arguments go to ``EvalCallback``.
    """

    def __init__(
        self,
        eval_env: VecEnv,
        run_dir: Path,
        seed: int,
        until: int | None = None,
        start: float | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(eval_env, log_path=str(run_dir / EVALUATIONS.parent), **kwargs)
        self.csv, self.npz, self.seed, self.until = run_dir / MHE_ERROR, run_dir / EVALUATIONS, seed, until
        self.squared: dict[int, list[float]] = {}  # per slot, the running episode's squared errors
        self.episodes: list[float] = []  # the current evaluation's episode RMSEs
        self.start = time.perf_counter() if start is None else start

    def _init_callback(self) -> None:
        super()._init_callback()
        restart_log(self.csv, ("timesteps", "seconds", "mhe_rmse"), self.until)
        if not self.npz.is_file():
            return
        with np.load(self.npz) as log:
            keep = log["timesteps"] <= (-1 if self.until is None else self.until)  # a new run keeps none
            keep &= log["results"].shape[1] == self.n_eval_episodes  # and none of another evaluation's size
            kept = {k: log[k][keep] for k in ("timesteps", "results", "ep_lengths")}
        if not keep.any():
            self.npz.unlink()
            return
        np.savez(self.npz, **kept)  # as EvalCallback writes it
        self.evaluations_timesteps = kept["timesteps"].tolist()
        self.evaluations_results = kept["results"].tolist()
        self.evaluations_length = kept["ep_lengths"].tolist()
        self.best_mean_reward = float(kept["results"].mean(axis=1).max())

    def _log_success_callback(self, locals_: dict[str, Any], globals_: dict[str, Any]) -> None:
        super()._log_success_callback(locals_, globals_)
        slot = locals_["i"]
        self.squared.setdefault(slot, []).append(locals_["info"]["rms_errors"]["mhe"] ** 2)
        if locals_["done"]:
            self.episodes.append(float(np.sqrt(np.mean(self.squared.pop(slot)))))

    def _on_step(self) -> bool:
        if self.eval_freq > 0 and self.n_calls % self.eval_freq == 0:
            self.eval_env.seed(self.seed)  # the same episodes at every evaluation
        evaluations = len(self.evaluations_timesteps)
        go_on = super()._on_step()
        if len(self.evaluations_timesteps) > evaluations:
            seconds = time.perf_counter() - self.start
            append_rows(self.csv, [(self.num_timesteps, round(seconds, 3), float(np.mean(self.episodes)))])
            self.episodes, self.squared = [], {}
        return go_on


def _band(ax, steps: np.ndarray, values: list[np.ndarray], label: str) -> None:
    """Mean of ``values[k]`` at ``steps[k]``, shaded +- its standard deviation."""
    mean, spread = np.array([v.mean() for v in values]), np.array([v.std() for v in values])
    ax.plot(steps, mean, marker=".", label=label)
    ax.fill_between(steps, mean - spread, mean + spread, alpha=0.25, lw=0)


def plot_learning_curves(run_dir: Path) -> Path:
    """Draw ``run_dir/learning_curves.png`` from the run folder's logs (an empty panel for a log not
    written yet): the evaluations' and the training episodes' mean return (+- standard deviation over
    episodes) and the evaluations' mean MHE RMSE, vs environment steps. Returns the PNG's path."""
    fig = Figure(figsize=(15, 4.2))
    axes = fig.subplots(1, 3, sharex=True)
    if (run_dir / EVALUATIONS).is_file():
        with np.load(run_dir / EVALUATIONS) as log:
            _band(axes[0], log["timesteps"], list(log["results"]), "evaluation episodes")
    episodes = read_rows(run_dir / TRAIN_EPISODES)
    if len(episodes):
        steps = np.unique(episodes[:, 0])
        _band(axes[1], steps, [episodes[episodes[:, 0] == s, 1] for s in steps], "training episodes")
    errors = read_rows(run_dir / MHE_ERROR)
    if len(errors):
        axes[2].plot(errors[:, 0], errors[:, 2], marker=".", label="evaluation episodes")
    titles = ("evaluation return", "training return", "evaluation MHE RMSE")
    labels = ("mean return (± std)", "mean return (± std)", "mean slave MHE RMSE (m)")
    for ax, title, label in zip(axes, titles, labels):
        ax.set_title(title)
        ax.set_xlabel("environment steps")
        ax.set_ylabel(label)
        if ax.has_data():
            ax.legend(fontsize=7)
        else:
            ax.text(0.5, 0.5, "no data yet", ha="center", va="center", transform=ax.transAxes, color="0.5")
    path = run_dir / FIGURE
    save_figure(fig, path)
    return path
