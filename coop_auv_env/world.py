"""Batched vehicle kinematics (eq. 1 plus depth), slave missions and their waypoint autopilot.

Arrays have the env axis ``E`` first and vehicles last (positions ``(E, V, 2)``). The sub-step
loop of :func:`fly` is compiled with numba: it is a few scalar operations per vehicle, which numpy
would spend hundreds of small calls on.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit, vectorize

from coop_auv_env.config import EnvConfig, MissionConfig, VehicleLimits


@vectorize(["float64(float64)"], cache=True)
def wrap_angle(angle: float) -> float:
    """Angle in ``[-pi, pi)``, rad (a ufunc: scalars, lists and arrays; also inside kernels)."""
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


@dataclass(frozen=True)
class VehicleState:
    """True kinematic state of ``V`` vehicles.

    Attributes:
        position: ``(..., V, 2)`` m, horizontal ``(x, y)``.
        heading: ``(..., V)`` rad, from the x axis, counter-clockwise (eq. 1).
        speed: ``(..., V)`` m/s through water.
        depth: ``(..., V)`` m, constant over an episode.
    """

    position: np.ndarray
    heading: np.ndarray
    speed: np.ndarray
    depth: np.ndarray

    def select(self, index: slice) -> VehicleState:
        """The vehicles ``index`` along the vehicle axis."""
        return VehicleState(
            self.position[..., index, :], self.heading[..., index], self.speed[..., index], self.depth[..., index]
        )


class KinematicLimits(NamedTuple):
    """Per-vehicle limits ``(V,)`` and the first-order speed gain for one sub-step ``dt`` (a
    NamedTuple, so that the compiled sub-step loop takes it as it is)."""

    min_speed: np.ndarray
    max_speed: np.ndarray
    max_turn_rate: np.ndarray
    speed_gain: np.ndarray  #: ``min(dt / time_constant, 1)``

    @classmethod
    def stack(cls, groups: list[tuple[VehicleLimits, int]], dt: float) -> KinematicLimits:
        """Limits of consecutive vehicle groups ``(limits, count)``, e.g. masters then slaves."""

        def column(get) -> np.ndarray:
            return np.concatenate([np.full(n, get(limits), dtype=float) for limits, n in groups])

        return cls(
            column(lambda lim: lim.min_speed),
            column(lambda lim: lim.max_speed),
            column(lambda lim: lim.max_turn_rate),
            column(lambda lim: min(dt / lim.speed_time_constant, 1.0) if lim.speed_time_constant > 0 else 1.0),
        )


@dataclass(frozen=True)
class Flight:
    """The true motion of ``E`` envs' ``V`` vehicles over the ``K`` sub-steps of one decision step.

    Attributes:
        positions: ``(E, K + 1, V, 2)`` m at the sub-step boundaries (straight lines in between).
        headings, speeds: ``(E, K, V)`` rad and m/s held during each sub-step.
        end: the vehicles at the step's end.
        segment, laps: ``(E, S)`` the slaves' mission segment and completed laps at the end.
        along: ``(E, S)`` m, each slave's along-track position on its segment at the end.
    """

    positions: np.ndarray
    headings: np.ndarray
    speeds: np.ndarray
    end: VehicleState
    segment: np.ndarray
    laps: np.ndarray
    along: np.ndarray


def fly(
    start: VehicleState,
    segment: np.ndarray,
    laps: np.ndarray,
    commands: tuple[np.ndarray, np.ndarray, np.ndarray],
    limits: KinematicLimits,
    paths: MissionPaths,
    mission: MissionConfig,
    current: np.ndarray,
    dt: float,
    substeps: int,
) -> Flight:
    """``substeps`` explicit-Euler sub-steps of eq. (1) with an ocean current and bounded inputs.

    ``commands = (speed (E, V), master turn rate (E, M), slave cross-track offset (E, S))``; the
    first ``M`` vehicles are masters, steered by their turn-rate command, the others slaves,
    steered by a line-of-sight autopilot along their mission shifted sideways by the offset:
    desired heading ``alpha + atan2(offset - e, lookahead)`` with ``alpha`` the segment direction
    and ``e`` the cross-track error, the heading error closed in ``heading_time_constant`` (never
    faster than one sub-step). Per sub-step:
    ``x += dt (v cos phi + c_x)``, ``y += dt (v sin phi + c_y)``; then the heading turns at the
    commanded rate clipped to ``max_turn_rate`` and the speed responds to its command (clipped to
    ``[min_speed, max_speed]``) with first-order gain ``speed_gain``. Within a sub-step a vehicle
    therefore moves in a straight line at constant velocity.
    """
    e, v = start.heading.shape
    positions = np.empty((e, substeps + 1, v, 2))
    headings, speeds = np.empty((e, substeps, v)), np.empty((e, substeps, v))
    end_heading, end_speed = np.empty((e, v)), np.empty((e, v))
    segment, laps, along = segment.copy(), laps.copy(), np.empty(segment.shape)
    _fly(
        (start.position, start.heading, start.speed, segment, laps),
        commands,
        limits,
        paths.arrays,
        (mission.lookahead, max(mission.heading_time_constant, dt)),
        current,
        dt,
        (positions, headings, speeds, end_heading, end_speed, along),
    )
    end = VehicleState(positions[:, -1].copy(), end_heading, end_speed, start.depth)
    return Flight(positions, headings, speeds, end, segment, laps, along)


@njit(cache=True)
def _fly(state, commands, limits, paths, guidance, current, dt, out):
    """The kernel of :func:`fly`: fills ``out`` and the ``segment``, ``laps`` of ``state`` in place.
    ``paths``: :class:`PathArrays`; ``guidance``: lookahead (m) and heading time constant (s)."""
    position, heading, speed, segment, laps = state
    speed_command, master_turn, offset = commands
    lookahead, heading_time_constant = guidance
    positions, headings, speeds, end_heading, end_speed, along = out
    n_envs, n_steps, n_vehicles = headings.shape
    n_masters = master_turn.shape[1]
    for e in range(n_envs):
        for i in range(n_vehicles):
            x, y, phi, u = position[e, i, 0], position[e, i, 1], heading[e, i], speed[e, i]
            command = min(max(speed_command[e, i], limits.min_speed[i]), limits.max_speed[i])
            positions[e, 0, i, 0], positions[e, 0, i, 1] = x, y
            for k in range(n_steps):
                headings[e, k, i], speeds[e, k, i] = phi, u
                if i < n_masters:
                    turn = master_turn[e, i]
                else:
                    s = i - n_masters
                    seg, lap, _, cross = _track(paths, s, segment[e, s], laps[e, s], x, y)
                    segment[e, s], laps[e, s] = seg, lap
                    desired = paths.angle[s, seg] + np.arctan2(offset[e, s] - cross, lookahead)
                    turn = wrap_angle(desired - phi) / heading_time_constant
                x += dt * (u * np.cos(phi) + current[0])
                y += dt * (u * np.sin(phi) + current[1])
                bound = limits.max_turn_rate[i]
                phi = wrap_angle(phi + dt * min(max(turn, -bound), bound))
                u += limits.speed_gain[i] * (command - u)
                positions[e, k + 1, i, 0], positions[e, k + 1, i, 1] = x, y
            end_heading[e, i], end_speed[e, i] = phi, u
            if i >= n_masters:
                s = i - n_masters
                segment[e, s], laps[e, s], along[e, s], _ = _track(paths, s, segment[e, s], laps[e, s], x, y)


@njit(cache=True)
def _locate(paths, s, segment, x, y):
    """Along-track and cross-track (left positive) coordinates, m, of ``(x, y)`` on slave ``s``'s segment."""
    rx, ry = x - paths.start[s, segment, 0], y - paths.start[s, segment, 1]
    tx, ty = paths.tangent[s, segment, 0], paths.tangent[s, segment, 1]
    return rx * tx + ry * ty, tx * ry - ty * rx


@njit(cache=True)
def _track(paths, s, segment, laps, x, y):
    """Advance slave ``s`` past the segments whose end it crossed; ``(segment, laps, along, cross)``.

    (Whole arrays and indices, not per-slave views: views cost reference counting in the loop.)
    """
    length, count = paths.length, paths.count[s]
    along, cross = _locate(paths, s, segment, x, y)
    for _ in range(count):
        if along < length[s, segment]:
            break
        segment += 1
        if segment >= count:
            segment, laps = 0, laps + 1
        along, cross = _locate(paths, s, segment, x, y)
    return segment, laps, along, cross


def lawnmower_paths(mission: MissionConfig, n_slaves: int) -> list[np.ndarray]:
    """One boustrophedon survey per slave, each in its own horizontal strip of the area."""
    x_min, x_max, y_min, y_max = mission.area
    spacing = mission.lane_spacing
    margin = min(spacing, 0.25 * (x_max - x_min))
    strip = (y_max - y_min) / n_slaves
    paths = []
    for i in range(n_slaves):
        lanes = max(1, int((strip - spacing) // spacing) + 1)
        ys = y_min + i * strip + 0.5 * (strip - (lanes - 1) * spacing) + spacing * np.arange(lanes)
        left, right = x_min + margin, x_max - margin
        ends = [(left, right) if j % 2 == 0 else (right, left) for j in range(lanes)]
        paths.append(np.array([(x, y) for (a, b), y in zip(ends, ys) for x in (a, b)]))
    return paths


#: the curved paths' outermost semi-axes at most this fraction of the area's width and height
CURVED_EXTENT = 0.45


def curved_paths(mission: MissionConfig, n_slaves: int, vertices: int = 72) -> list[np.ndarray]:
    """Gently curving closed tracks (the paper's curved path): concentric ellipses, one per slave,
    the innermost of semi-axes 0.3 and 0.2 of the area's width and height, each next one
    ``lane_spacing`` further out, or closer where the outermost would otherwise reach beyond
    :data:`CURVED_EXTENT` of the area's size from its centre (so that they all lie in the area)."""
    x_min, x_max, y_min, y_max = mission.area
    width, height = x_max - x_min, y_max - y_min
    centre = np.array([(x_min + x_max) / 2, (y_min + y_max) / 2])
    room = min((CURVED_EXTENT - 0.3) * width, (CURVED_EXTENT - 0.2) * height)
    spacing = min(mission.lane_spacing, room / max(n_slaves - 1, 1))
    theta = 2.0 * np.pi * np.arange(vertices) / vertices
    paths = []
    for i in range(n_slaves):
        a, b = 0.3 * width + i * spacing, 0.2 * height + i * spacing
        paths.append(centre + np.stack([a * np.cos(theta), b * np.sin(theta)], -1))
    return paths


class PathArrays(NamedTuple):
    """The ``(S, P, ...)`` segment arrays of :class:`MissionPaths`, as the compiled loops take them."""

    start: np.ndarray
    tangent: np.ndarray
    length: np.ndarray
    angle: np.ndarray
    count: np.ndarray


class MissionPaths:
    """Closed polylines the slaves follow, padded into ``(S, P)`` segment arrays.

    Segment ``i`` of slave ``s`` runs from vertex ``i`` to vertex ``(i + 1) % n_s``; a mission
    repeats when finished. Mission progress is the distance along the path (laps included).
    """

    def __init__(self, polylines: list[np.ndarray]) -> None:
        count = np.array([len(p) for p in polylines])
        size = int(count.max())
        self.start = np.zeros((len(polylines), size, 2))
        self.tangent = np.zeros_like(self.start)
        self.length = np.ones((len(polylines), size))
        for s, path in enumerate(polylines):
            delta = np.roll(path, -1, axis=0) - path
            self.start[s, : len(path)] = path
            self.length[s, : len(path)] = np.hypot(delta[:, 0], delta[:, 1])
            self.tangent[s, : len(path)] = delta / self.length[s, : len(path), None]
        self.angle = np.arctan2(self.tangent[..., 1], self.tangent[..., 0])
        self.count = count
        valid = np.arange(size) < count[:, None]
        self.lap_length = np.where(valid, self.length, 0.0).sum(1)
        self.cumulative = np.cumsum(np.where(valid, self.length, 0.0), 1) - np.where(valid, self.length, 0.0)
        self.rows = np.arange(len(polylines))
        self.arrays = PathArrays(self.start, self.tangent, self.length, self.angle, self.count)

    @classmethod
    def from_config(cls, config: EnvConfig) -> MissionPaths:
        mission = config.mission
        if mission.waypoints is not None:
            return cls([np.asarray(p, dtype=float) for p in mission.waypoints])
        build = lawnmower_paths if mission.pattern == "lawnmower" else curved_paths
        return cls(build(mission, config.n_slaves))

    def progress(self, segment: np.ndarray, laps: np.ndarray, along: np.ndarray) -> np.ndarray:
        """``(..., S)`` m travelled along the mission path."""
        seg_length = self.length[self.rows, segment]
        return (
            laps * self.lap_length
            + self.cumulative[self.rows, segment]
            + np.minimum(np.maximum(along, 0.0), seg_length)
        )
