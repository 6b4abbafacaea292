"""What each vehicle knows: the slave and master observation vectors, and the modem reports.

Observations never contain truth. A slave knows its own estimate and sensors and what it heard;
a master knows its own navigation and the slaves' reports as heard over the modem.

Their layouts (and the global state's) are declared once, as :class:`Layout` s :data:`SLAVE`,
:data:`MASTER` and :data:`STATE`; the spaces, the scaling for learning, the parsing and the
manual's tables derive from them.

Arrays have the env axis ``E`` first; the estimators' rows (``E * S``, env-major) are reshaped to
``(E, S, ...)`` here.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from gymnasium import spaces

from coop_auv_env.config import EnvConfig
from coop_auv_env.pipeline import Estimates
from coop_auv_env.sensors import navigation_sigma
from coop_auv_env.simulator import StepResult


def uncertainty(cov: np.ndarray) -> np.ndarray:
    """``(..., 3)``: standard deviations along x and y and their correlation."""
    out = np.empty(cov.shape[:-2] + (3,))
    sigma = out[..., :2]
    np.sqrt(np.diagonal(cov, axis1=-2, axis2=-1), out=sigma)
    out[..., 2] = np.minimum(np.maximum(cov[..., 0, 1] / (sigma[..., 0] * sigma[..., 1]), -1.0), 1.0)
    return out


def bounds(config: EnvConfig) -> dict[str, tuple[float, float]]:
    """Finite bounds of the observed quantities; observations are clipped to them.

    Positions: the operating area widened by its size on each side; sigmas, ranges: up to that
    span; times: the episode duration; speeds and depths: generous physical limits.
    """
    x0, x1, y0, y1 = config.mission.area
    span = max(x1 - x0, y1 - y0)
    duration = config.max_cycles * config.decision_interval
    return {
        "x": (x0 - span, x1 + span),
        "y": (y0 - span, y1 + span),
        "relative": (-3 * span, 3 * span),
        "sigma": (0.0, 3 * span),
        "unit": (-1.0, 1.0),
        "flag": (0.0, 1.0),
        "speed": (-10.0, 10.0),
        "depth": (-100.0, 1e4),
        "range": (0.0, 3 * span),
        "time": (0.0, duration),
    }


@dataclass(frozen=True)
class Field:
    """One field of an observation vector: ``len(bounds)`` entries.

    ``bounds`` and ``scales`` name, per entry, a key of :func:`bounds` and of :func:`scales`
    (``scales`` empty: the vector is not scaled for learning)."""

    name: str
    meaning: str
    units: str
    bounds: tuple[str, ...]
    scales: tuple[str, ...] = ()

    @cached_property
    def size(self) -> int:
        return len(self.bounds)


@dataclass(frozen=True)
class Group:
    """Consecutive fields, once or repeated per vehicle: ``per`` names the counts summed
    (``("n_slaves",)``: once per slave; ``()``: once)."""

    fields: tuple[Field, ...]
    per: tuple[str, ...] = ()

    @cached_property
    def size(self) -> int:
        return sum(f.size for f in self.fields)

    def count(self, counts: Mapping[str, int]) -> int:
        return sum(counts[n] for n in self.per) if self.per else 1


#: count name -> (its symbol, the symbol of an index over it), for the tables
SYMBOLS = {"n_masters": ("M", "j"), "n_slaves": ("S", "i")}


@dataclass(frozen=True)
class Layout:
    """The order, units, bounds and scales of an observation vector: the one definition the
    spaces, the scaling for learning, the parsing and the manual's tables derive from."""

    groups: tuple[Group, ...]

    def size(self, **counts: int) -> int:
        """Length of the vector for ``counts`` (e.g. ``n_slaves=3``)."""
        return sum(g.size * g.count(counts) for g in self.groups)

    def unpack(self, vector: np.ndarray, **counts: int) -> dict[str, np.ndarray]:
        """Field name -> values: ``(..., size)``, or ``(..., count, size)`` for a repeated field."""
        vector = np.asarray(vector)
        if vector.shape[-1] != self.size(**counts):
            raise ValueError(
                f"observation: expected {self.size(**counts)} entries for {counts}, got {vector.shape[-1]}"
            )
        out, start = {}, 0
        for g in self.groups:
            n = g.count(counts)
            block = vector[..., start : start + g.size * n].reshape(
                *vector.shape[:-1], *((n,) if g.per else ()), g.size
            )
            offsets = np.cumsum([0] + [f.size for f in g.fields])
            out |= {f.name: block[..., a:b] for f, a, b in zip(g.fields, offsets, offsets[1:])}
            start += g.size * n
        return out

    def pack(self, fields: Mapping[str, np.ndarray]) -> np.ndarray:
        """The inverse of :meth:`unpack`: the vectors ``(..., dim)`` of ``fields`` by name."""
        blocks = []
        for g in self.groups:
            for f in g.fields:
                if np.shape(fields[f.name])[-1] != f.size:
                    raise ValueError(f"{f.name}: expected {f.size} entries last, got shape {np.shape(fields[f.name])}")
            block = np.concatenate([fields[f.name] for f in g.fields], -1)
            blocks.append(block.reshape(*block.shape[:-2], -1) if g.per else block)
        return np.concatenate(blocks, -1)

    def entries(self, attribute: str, config: EnvConfig) -> list[str]:
        """Each entry's ``"bounds"`` or ``"scales"`` key, in order, for ``config``'s vehicles."""
        counts = {"n_masters": config.n_masters, "n_slaves": config.n_slaves}
        return [k for g in self.groups for _ in range(g.count(counts)) for f in g.fields for k in getattr(f, attribute)]

    def space(self, config: EnvConfig) -> spaces.Box:
        """The Gymnasium space: every entry within its :func:`bounds`."""
        b = bounds(config)
        low, high = zip(*(b[k] for k in self.entries("bounds", config)))
        return spaces.Box(np.array(low, np.float32), np.array(high, np.float32), dtype=np.float32)

    def scale(self, config: EnvConfig) -> tuple[np.ndarray, np.ndarray]:
        """``(centre, half_width)`` float32 per entry: ``(obs - centre) / half_width`` is about ``[-1, 1]``."""
        unscaled = [f.name for g in self.groups for f in g.fields if len(f.scales) != f.size]
        if unscaled:
            raise ValueError(f"{unscaled[0]}: this layout is not scaled for learning")
        s = scales(config)
        centre, width = zip(*(s[k] for k in self.entries("scales", config)))
        return np.array(centre, np.float32), np.array(width, np.float32)

    def normalize(self, observation: np.ndarray, config: EnvConfig) -> np.ndarray:
        """``observation`` scaled by :meth:`scale`, clipped to ``[-CLIP, CLIP]`` (float32)."""
        centre, width = self.scale(config)
        return np.clip((observation - centre) / width, -CLIP, CLIP).astype(np.float32)

    def normalized_space(self, config: EnvConfig) -> spaces.Box:
        """The space of :meth:`normalize`'s output."""
        return spaces.Box(-CLIP, CLIP, (len(self.entries("bounds", config)),), np.float32)

    def table(self) -> str:
        """The manual's Markdown table: index, meaning and units of every field (``i`` indexes
        the slaves, ``j`` the masters, ``v`` all vehicles, masters first)."""
        rows, before, constant = ["| index | meaning | units |", "|---|---|---|"], [], 0
        for g in self.groups:
            index = "" if not g.per else SYMBOLS[g.per[0]][1] if len(g.per) == 1 else "v"
            stride = [f"{g.size}{index}"] if g.per else []
            start = constant
            for f in g.fields:
                first, last = (symbolic(before, start + k, stride) for k in (0, f.size - 1))
                rows.append(f"| {first if f.size == 1 else f'{first} .. {last}'} | {f.meaning} | {f.units} |")
                start += f.size
            if g.per:
                count = "+".join(SYMBOLS[n][0] for n in g.per)
                before = before + [f"{g.size}({count})" if len(g.per) > 1 else f"{g.size}{count}"]
            else:
                constant += g.size
        return "\n".join(rows)


def symbolic(terms: list[str], constant: int, stride: list[str]) -> str:
    """An index as text: ``9+5j``, ``6(M+S)+6i+1``."""
    if not terms:
        return "+".join(([str(constant)] if constant or not stride else []) + stride)
    return "+".join(terms + stride + ([str(constant)] if constant else []))


CLIP = 5.0  # normalized observations are clipped to [-CLIP, CLIP]
UNCERTAINTY = "its standard deviations (x, y) and correlation"

SLAVE = Layout(
    (
        Group(
            (
                Field("estimate", "own MHE position estimate", "m", ("x", "y"), ("x", "y")),
                Field("uncertainty", UNCERTAINTY, "m, m, -", ("sigma", "sigma", "unit"), ("sigma", "sigma", "unit")),
                Field("speed", "DVL speed", "m/s", ("speed",), ("slave_speed",)),
                Field("heading", "cos, sin of compass heading", "-", ("unit", "unit"), ("unit", "unit")),
                Field("depth", "depth", "m", ("depth",), ("slave_depth",)),
            )
        ),
        Group(
            (
                Field("range", "master j: last range", "m", ("range",), ("range",)),
                Field("anchor", "its broadcast position", "m", ("x", "y"), ("x", "y")),
                Field("since", "time since that range", "s", ("time",), ("age",)),
                Field("heard", "heard this step", "0/1", ("flag",), ("flag",)),
            ),
            ("n_masters",),
        ),
        Group((Field("last_fix", "time since the last range from any master", "s", ("time",), ("age",)),)),
    )
)

MASTER = Layout(
    (
        Group(
            (
                Field("navigation", "own navigation position", "m", ("x", "y"), ("x", "y")),
                Field("heading", "cos, sin of heading", "-", ("unit", "unit"), ("unit", "unit")),
                Field("speed", "speed", "m/s", ("speed",), ("master_speed",)),
                Field("depth", "depth", "m", ("depth",), ("master_depth",)),
                Field(
                    "navigation_sigma",
                    "own navigation error's standard deviation per axis, as the INS reports it",
                    "m",
                    ("sigma",),
                    ("navigation_sigma",),
                ),
                Field("clock", "mission clock: time since the episode start", "s", ("time",), ("clock",)),
            )
        ),
        Group(
            (
                Field(
                    "relative",
                    "slave i: its last reported MHE estimate relative to the master's navigation",
                    "m",
                    ("relative", "relative"),
                    ("relative", "relative"),
                ),
                Field("uncertainty", UNCERTAINTY, "m, m, -", ("sigma", "sigma", "unit"), ("sigma", "sigma", "unit")),
                Field("age", "the report's age", "s", ("time",), ("age",)),
                Field(
                    "velocity",
                    "the velocity through water the slave measured then",
                    "m/s",
                    ("speed", "speed"),
                    ("slave_speed", "slave_speed"),
                ),
            ),
            ("n_slaves",),
        ),
    )
)

STATE = Layout(
    (
        Group(
            (
                Field("position", "vehicle v (masters first): true position", "m", ("x", "y")),
                Field("heading", "cos, sin of heading", "-", ("unit", "unit")),
                Field("speed", "speed", "m/s", ("speed",)),
                Field("depth", "depth", "m", ("depth",)),
            ),
            ("n_masters", "n_slaves"),
        ),
        Group(
            (
                Field("dr", "slave i: DR estimate", "m", ("x", "y")),
                Field("ekf", "EKF estimate", "m", ("x", "y")),
                Field("mhe", "MHE estimate", "m", ("x", "y")),
            ),
            ("n_slaves",),
        ),
        Group((Field("time", "time", "s", ("time",)),)),
    )
)


def scales(config: EnvConfig) -> dict[str, tuple[float, float]]:
    """``(centre, half_width)`` of the scaled quantities: positions relative to the area,
    distances by half its size, sigmas by a tenth of it, speeds by the vehicle's maximum, depths
    around the mission's, times by ten decision intervals, the clock over the episode, a master's
    navigation sigma by the largest it can reach in an episode (at its maximum speed)."""
    x0, x1, y0, y1 = config.mission.area
    half = max(x1 - x0, y1 - y0) / 2
    age = 10 * config.decision_interval
    duration = config.max_cycles * config.decision_interval
    largest_sigma = navigation_sigma(config.master.max_speed * duration, config.sensors)
    master_depth, slave_depth = config.mission.master_depth, config.mission.slave_depth
    return {
        "x": ((x0 + x1) / 2, half),
        "y": ((y0 + y1) / 2, half),
        "relative": (0.0, half),
        "range": (0.0, half),
        "sigma": (0.0, half / 5),
        "unit": (0.0, 1.0),
        "flag": (0.0, 1.0),
        "master_speed": (0.0, config.master.max_speed),
        "slave_speed": (0.0, config.slave.max_speed),
        "master_depth": (master_depth, max(master_depth, 10.0)),
        "slave_depth": (slave_depth, max(slave_depth, 10.0)),
        "age": (0.0, age),
        "clock": (duration / 2, duration / 2),
        "navigation_sigma": (0.0, max(largest_sigma, 1.0)),
    }


def clipped(values: np.ndarray, space: spaces.Box) -> np.ndarray:
    """``values`` clipped into ``space`` (float32)."""
    return np.clip(values.astype(np.float32), space.low, space.high)


def rows_to_envs(rows: np.ndarray, n_envs: int) -> np.ndarray:
    """Estimator rows ``(E * S, ...)`` -> ``(E, S, ...)``."""
    return rows.reshape(n_envs, -1, *rows.shape[1:])


@dataclass
class Heard:
    """Per env, slave and master ``(E, S, M)``, the last ping heard: ``range``, broadcast
    ``anchor`` and ``reception_time`` (``-inf`` before the first), and whether one was heard this step."""

    range: np.ndarray
    anchor: np.ndarray
    reception_time: np.ndarray
    now: np.ndarray

    @classmethod
    def nothing(cls, n_envs: int, n_slaves: int, n_masters: int) -> Heard:
        shape = (n_envs, n_slaves, n_masters)
        return cls(np.zeros(shape), np.zeros(shape + (2,)), np.full(shape, -np.inf), np.zeros(shape, bool))

    def update(self, step: StepResult) -> None:
        heard, e = step.ping_log.heard, len(self.range)
        self.range = np.where(heard, rows_to_envs(step.ranges.range, e), self.range)
        self.anchor = np.where(heard[..., None], rows_to_envs(step.ranges.anchor, e), self.anchor)
        self.reception_time = np.where(heard, step.ping_log.reception_time, self.reception_time)
        self.now = heard


@dataclass
class Reports:
    """What each master last heard from each slave over the modem: estimate, covariance,
    velocity, time.

    A slave answers each ping it hears on the same link, with the estimate it had before that
    step and the velocity through water its DVL and compass measured then (one cycle of
    latency); so master ``j`` hears slave ``i`` at step ``k`` iff slave ``i`` heard ``j``'s ping
    at ``k``. Before the dive every master knows the initial estimates and the planned velocities.
    """

    mean: np.ndarray  # (E, M, S, 2)
    cov: np.ndarray  # (E, M, S, 2, 2)
    velocity: np.ndarray  # (E, M, S, 2) m/s
    time: np.ndarray  # (E, M, S) s, when the reported estimate was made

    @classmethod
    def initial(cls, estimates: Estimates, velocity: np.ndarray, n_masters: int) -> Reports:
        """``velocity``: ``(E, S, 2)`` m/s, the slaves' planned velocities."""
        n_envs = len(velocity)
        mean, cov = rows_to_envs(estimates.mean["mhe"], n_envs), rows_to_envs(estimates.cov["mhe"], n_envs)

        def every_master(values: np.ndarray) -> np.ndarray:
            return np.repeat(values[:, None], n_masters, axis=1)

        return cls(
            every_master(mean),
            every_master(cov),
            every_master(velocity),
            np.zeros(mean.shape[:1] + (n_masters, mean.shape[1])),
        )

    def update(self, heard: np.ndarray, previous: Estimates, velocity: np.ndarray, previous_time: float) -> None:
        """``heard`` ``(E, S, M)``: which pings of this step were heard; ``previous`` and
        ``velocity`` ``(E, S, 2)``: the slaves' estimates and measured velocities before it."""
        link, e = np.swapaxes(heard, 1, 2), len(heard)  # (E, M, S)
        self.mean = np.where(link[..., None], rows_to_envs(previous.mean["mhe"], e)[:, None], self.mean)
        self.cov = np.where(link[..., None, None], rows_to_envs(previous.cov["mhe"], e)[:, None], self.cov)
        self.velocity = np.where(link[..., None], velocity[:, None], self.velocity)
        self.time = np.where(link, previous_time, self.time)


def slave_observations(step_time: float, estimates: Estimates, sensors: np.ndarray, heard: Heard) -> np.ndarray:
    """``(E, S, dim)`` slave observations (:data:`SLAVE`); ``sensors`` is ``(E, S, 3)`` speed, heading, depth."""
    e = len(sensors)
    speed, heading, depth = sensors[..., 0:1], sensors[..., 1:2], sensors[..., 2:3]
    since = np.minimum(step_time - heard.reception_time, step_time)
    return SLAVE.pack(
        {
            "estimate": rows_to_envs(estimates.mean["mhe"], e),
            "uncertainty": uncertainty(rows_to_envs(estimates.cov["mhe"], e)),
            "speed": speed,
            "heading": np.concatenate([np.cos(heading), np.sin(heading)], -1),
            "depth": depth,
            "range": heard.range[..., None],
            "anchor": heard.anchor,
            "since": since[..., None],
            "heard": heard.now[..., None],
            "last_fix": since.min(axis=-1, keepdims=True),
        }
    )


def master_observations(step_time: float, nav: np.ndarray, own: np.ndarray, reports: Reports) -> np.ndarray:
    """``(E, M, dim)`` master observations (:data:`MASTER`); ``nav`` is ``(E, M, 2)``, ``own``
    ``(E, M, 4)`` heading, speed, depth and navigation sigma."""
    heading, speed, depth, nav_sigma = (own[..., k : k + 1] for k in range(4))
    return MASTER.pack(
        {
            "navigation": nav,
            "heading": np.concatenate([np.cos(heading), np.sin(heading)], -1),
            "speed": speed,
            "depth": depth,
            "navigation_sigma": nav_sigma,
            "clock": np.full(nav.shape[:-1] + (1,), step_time),
            "relative": reports.mean - nav[..., None, :],
            "uncertainty": uncertainty(reports.cov),
            "age": (step_time - reports.time)[..., None],
            "velocity": reports.velocity,
        }
    )
