"""Matplotlib drawing of one env: true and estimated tracks, uncertainty ellipses, acoustic pings.

Matplotlib is imported only by :meth:`Renderer.render`, so building an env with rendering off (or
recording steps) costs nothing. Every layer of the picture is one polyline, its pieces separated by
NaN rows, so a frame costs the same few artists however many slaves there are.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from coop_auv_env.config import EnvConfig
from coop_auv_env.pipeline import ESTIMATORS, Estimates
from coop_auv_env.simulator import SimState, StepResult
from coop_auv_env.world import MissionPaths

RENDER_MODES = ("human", "rgb_array")
FIGURE_INCHES = 6.4  #: square figure side, in
DPI = 100  #: so frames are 640 x 640 pixels
MARGIN = 0.05  #: fraction of the view's side left around the area and the true tracks
ELLIPSE_SIGMAS = 2.0  #: uncertainty ellipses at 2 sigma
ELLIPSE_ESTIMATORS = ("ekf", "mhe")
CIRCLE_ANGLES = np.linspace(0.0, 2.0 * np.pi, 129)  #: rad, vertices of drawn circles and ellipses
UNIT_CIRCLE = np.column_stack([np.cos(CIRCLE_ANGLES), np.sin(CIRCLE_ANGLES)])  #: (129, 2)

#: Matplotlib ``plot`` style of every layer, in drawing order; the labelled ones are in :data:`LEGEND`.
LAYERS: dict[str, dict[str, Any]] = {
    "area": {"color": "0.35", "lw": 1.0},
    "mission": {"color": "0.88", "lw": 0.8},
    "wavefront": {"color": "tab:cyan", "lw": 1.2, "label": "ping"},
    "heard": {"color": "tab:cyan", "lw": 0.6, "alpha": 0.6, "label": "range heard"},
    "outlier": {"color": "tab:red", "lw": 0.8, "alpha": 0.8, "label": "outlier"},
    "master": {"color": "tab:purple", "lw": 1.4, "label": "master"},
    "master_nav": {"color": "tab:purple", "marker": "x", "ms": 8, "mew": 2, "ls": "none", "label": "master nav"},
    "true": {"color": "black", "lw": 1.4, "label": "true"},
    "dr": {"color": "tab:orange", "ls": ":", "lw": 1.4, "label": "DR"},
    "ekf": {"color": "tab:blue", "ls": "--", "lw": 1.2, "label": "EKF"},
    "mhe": {"color": "tab:green", "ls": "-.", "lw": 1.2, "label": "MHE"},
    "ekf_ellipse": {"color": "tab:blue", "lw": 0.9},
    "mhe_ellipse": {"color": "tab:green", "lw": 0.9},
    "vehicles": {"color": "black", "marker": "o", "ms": 4, "ls": "none"},
}
LEGEND = ("true", "dr", "ekf", "mhe", "master", "master_nav", "wavefront", "heard", "outlier")  #: legend order


def polylines(pieces: list[np.ndarray]) -> np.ndarray:
    """``(N, 2)`` points of several polylines ``(n_i, 2)``, each followed by a NaN row (one artist draws all)."""
    gap = np.full((1, 2), np.nan)
    return np.concatenate([part for piece in pieces for part in (piece, gap)]) if pieces else np.empty((0, 2))


def tracks(history: np.ndarray) -> np.ndarray:
    """Polylines of the vehicles' tracks ``(T, V, 2)``."""
    return polylines(list(history.swapaxes(0, 1)))


def ellipses(mean: np.ndarray, cov: np.ndarray, scale: float) -> np.ndarray:
    """Polylines of the ``scale``-sigma ellipses ``mean + scale A u`` (``|u| = 1``, ``A A^T = cov``).

    ``mean (S, 2)`` m, ``cov (S, 2, 2)`` m^2.
    """
    w, v = np.linalg.eigh(cov)
    root = v * np.sqrt(np.maximum(w, 0.0))[:, None, :]
    return polylines(list(mean[:, None, :] + scale * UNIT_CIRCLE @ root.swapaxes(1, 2)))


def segments(start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """Polylines of the line segments ``start (N, 2)`` to ``end (N, 2)``."""
    return polylines(list(np.stack([start, end], axis=1)))


def rectangle(area: tuple[float, float, float, float]) -> np.ndarray:
    """Closed outline ``(5, 2)`` of ``(x_min, x_max, y_min, y_max)``."""
    x0, x1, y0, y1 = area
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]])


def mission_outlines(paths: MissionPaths) -> np.ndarray:
    """Polylines of the slaves' closed mission paths."""
    return polylines([np.concatenate([start[:n], start[:1]]) for start, n in zip(paths.start, paths.count)])


def wavefronts(pings: tuple[np.ndarray, np.ndarray, np.ndarray], time: float, speed: float, limit: float) -> np.ndarray:
    """Polylines of the latest pings' wavefronts at ``time`` s, those with a radius in ``[0, limit)`` m."""
    send_time, source, valid = pings
    radius = speed * (time - np.where(valid, send_time, np.inf))
    live = (radius >= 0.0) & (radius < limit)
    return polylines(list(source[live, None, :] + radius[live, None, None] * UNIT_CIRCLE))


def square_view(points: np.ndarray, margin: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """``(x limits, y limits)`` of the square around the finite ``points (N, 2)``, widened by ``margin``."""
    finite = points[np.isfinite(points).all(axis=1)]
    lo, hi = finite.min(axis=0), finite.max(axis=0)
    center, half = 0.5 * (lo + hi), 0.5 * (1.0 + 2.0 * margin) * float(np.max(hi - lo))
    return (center[0] - half, center[0] + half), (center[1] - half, center[1] + half)


class Renderer:
    """Draws an episode's frames from the steps recorded in it.

    One square axes in metres: the operating area, the slaves' mission paths (faint), every slave's
    true track and its DR, EKF and MHE estimate tracks, 2-sigma ellipses of the current EKF and MHE
    estimates, the masters' true paths and broadcast navigation positions, the latest pings'
    wavefronts while they are within modem range, and this step's receptions (source to slave,
    outliers in red). The title gives the time and each estimator's mean position error.

    Parameters:
        config: the environment configuration.
        render_mode: ``"rgb_array"`` (:meth:`render` returns a ``(640, 640, 3)`` uint8 frame) or
            ``"human"`` (a pyplot window, paced at ``fps``; drawn off-screen when headless).
        fps: frames per second of ``"human"`` mode.
    """

    def __init__(self, config: EnvConfig, render_mode: str, fps: float) -> None:
        if render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode: must be one of {RENDER_MODES}, got {render_mode!r}")
        if not fps > 0:
            raise ValueError(f"fps: must be > 0, got {fps!r}")
        self.config, self.render_mode, self.fps = config, render_mode, float(fps)
        acoustic, area = config.acoustic, config.mission.area
        diagonal = float(np.hypot(area[1] - area[0], area[3] - area[2]))
        self.ping_limit = acoustic.max_range if np.isfinite(acoustic.max_range) else diagonal  #: m, wavefronts drawn
        self.static = {"area": rectangle(area), "mission": mission_outlines(MissionPaths.from_config(config))}
        self.figure: Any = None  #: matplotlib Figure, made by the first render
        self.axes: Any = None
        self.artists: dict[str, Any] = {}  #: layer name -> Line2D
        self.title: Any = None
        self.time: float | None = None  #: s, of the latest recorded state (None before reset)
        self.step: StepResult | None = None  #: the latest recorded step (None at an episode's start)

    def reset(self, state: SimState, master_nav: np.ndarray, estimates: Estimates) -> None:
        """Start an episode's histories at its initial state: env 0 of the batched ``state`` and
        ``master_nav`` ``(E, M, 2)``; ``estimates`` of that env's slaves."""
        channel = state.channel
        self.time = state.time
        self.slave_track = [state.slaves.position[:1]]
        self.master_track = [state.masters.position[:1]]
        self.master_nav = np.asarray(master_nav[0], dtype=float)
        self.pings = (channel.send_time[0], channel.source[0], np.isfinite(channel.send_time[0]))
        self.estimates = estimates
        self.estimate_track = {name: [estimates.mean[name]] for name in ESTIMATORS}
        self.step = None

    def record(self, step: StepResult, estimates: Estimates) -> None:
        """Append one step of env 0 (its sub-step true tracks and the estimates at its end)."""
        if self.time is None:
            raise RuntimeError("Renderer.record called before reset")
        self.time, self.step, self.estimates = step.time, step, estimates
        self.pings = tuple(p[0] for p in step.pings)
        self.master_nav = step.master_nav[0]
        self.slave_track.append(step.slave_track[0, 1:])
        self.master_track.append(step.master_track[0, 1:])
        for name in ESTIMATORS:
            self.estimate_track[name].append(estimates.mean[name])

    def render(self) -> np.ndarray | None:
        """Draw the current frame: ``(H, W, 3)`` uint8 in ``"rgb_array"`` mode, ``None`` in ``"human"`` mode."""
        if self.time is None:
            raise RuntimeError("Renderer.render called before reset")
        if self.figure is None or (self.render_mode == "human" and not self.window_open()):
            self.open_figure()
        self.update_artists()
        canvas = self.figure.canvas
        if self.render_mode == "rgb_array":
            canvas.draw()
            return np.asarray(canvas.buffer_rgba())[..., :3].copy()
        if canvas.required_interactive_framework is None:  # headless backend (Agg, ...): no window to pace
            canvas.draw()
        else:
            import matplotlib.pyplot as plt

            plt.figure(self.figure.number)
            plt.pause(1.0 / self.fps)
        return None

    def close(self) -> None:
        """Free the figure (and close its window)."""
        if self.figure is not None and self.render_mode == "human":
            import matplotlib.pyplot as plt

            plt.close(self.figure)
        self.figure, self.axes, self.artists, self.title = None, None, {}, None

    def window_open(self) -> bool:
        """Whether the ``"human"`` figure is still open (its window was not closed by the user)."""
        import matplotlib.pyplot as plt

        return plt.fignum_exists(self.figure.number)

    def open_figure(self) -> None:
        """Create the figure, its axes, one artist per layer and the legend."""
        size = (FIGURE_INCHES, FIGURE_INCHES)
        if self.render_mode == "human":
            import matplotlib.pyplot as plt

            figure = plt.figure(figsize=size, dpi=DPI)
        else:
            from matplotlib.backends.backend_agg import FigureCanvasAgg
            from matplotlib.figure import Figure

            figure = Figure(figsize=size, dpi=DPI)
            FigureCanvasAgg(figure)
        axes = figure.add_axes((0.11, 0.17, 0.84, 0.76))
        axes.set_aspect("equal", adjustable="box")
        axes.set_xlabel("x (m)")
        axes.set_ylabel("y (m)")
        axes.tick_params(labelsize=8)
        self.artists = {name: axes.plot([], [], **style)[0] for name, style in LAYERS.items()}
        handles = [self.artists[name] for name in LEGEND]
        figure.legend(handles=handles, loc="lower center", ncol=5, fontsize=8, frameon=False)
        self.figure, self.axes, self.title = figure, axes, axes.set_title("", fontsize=10)

    def layers(self) -> dict[str, np.ndarray]:
        """``(N, 2)`` points of every layer of the current frame."""
        true = np.concatenate(self.slave_track)
        masters = np.concatenate(self.master_track)
        mean, cov = self.estimates.mean, self.estimates.cov
        return {
            **self.static,
            "wavefront": wavefronts(self.pings, self.time, self.config.acoustic.sound_speed, self.ping_limit),
            **self.receptions(true[-1]),
            "master": tracks(masters),
            "master_nav": self.master_nav,
            "true": tracks(true),
            **{name: tracks(np.stack(self.estimate_track[name])) for name in ESTIMATORS},
            **{f"{name}_ellipse": ellipses(mean[name], cov[name], ELLIPSE_SIGMAS) for name in ELLIPSE_ESTIMATORS},
            "vehicles": np.concatenate([true[-1], masters[-1]]),
        }

    def receptions(self, slaves: np.ndarray) -> dict[str, np.ndarray]:
        """Segments from each ping's source to the slaves that heard it this step, outliers apart."""
        if self.step is None:
            return {"heard": np.empty((0, 2)), "outlier": np.empty((0, 2))}
        log, source = self.step.ping_log, self.pings[1]
        slave, master = np.nonzero(log.heard[0])
        outlier = log.outlier[0, slave, master]
        return {
            "heard": segments(source[master[~outlier]], slaves[slave[~outlier]]),
            "outlier": segments(source[master[outlier]], slaves[slave[outlier]]),
        }

    def update_artists(self) -> None:
        """Give every layer's artist its points, frame the view and write the title."""
        points = self.layers()
        for name, artist in self.artists.items():
            artist.set_data(points[name][:, 0], points[name][:, 1])
        xlim, ylim = square_view(np.concatenate([points[k] for k in ("area", "true", "master")]), MARGIN)
        self.axes.set_xlim(xlim)
        self.axes.set_ylim(ylim)
        truth = self.slave_track[-1][-1]
        error = {name: np.linalg.norm(self.estimates.mean[name] - truth, axis=-1).mean() for name in ESTIMATORS}
        summary = ", ".join(f"{LAYERS[name]['label']} {error[name]:.1f}" for name in ESTIMATORS)
        each = "  ".join(f"{e:.1f}" for e in np.linalg.norm(self.estimates.mean["mhe"] - truth, axis=-1))
        self.title.set_text(f"t = {self.time:.0f} s    mean error (m): {summary}\nMHE error of each slave (m): {each}")
