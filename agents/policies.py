"""Scripted master policies: classical baselines acting on the master's own observation only.

Every policy reads the raw master observation vector (layout
:data:`coop_auv_env.observations.MASTER`: navigation position, cos/sin heading,
speed, depth, then per slave its reported MHE estimate relative to the master, its standard
deviations and correlation, the report's age and the slave's reported velocity) plus static knowledge of the
:class:`~coop_auv_env.config.EnvConfig` (area, vehicle limits, modem range, decision interval,
sensor sigmas). None of them sees truth. Policies keep a clock by counting :meth:`act` calls,
so call ``act`` once per env step, starting with the observation of ``reset``.

Every policy is batched: ``act`` also takes the ``(R, dim)`` observations of ``R`` masters flown
side by side in lockstep and returns their ``(R, 2)`` actions, each row exactly what a copy
flying that row alone would do.

The greedy planner knows the TDMA schedule: each copy pings in its master's slot
(:attr:`Greedy.master`, set per copy by :func:`coop_auv_env.dataset.own_copies`; one slot per row
for a batch).

>>> policy = make_policy("greedy")
>>> policy.reset(env.config)
>>> action = policy.act(observations["master_0"])  # (2,) float32 in [-1, 1]
"""

from __future__ import annotations

import functools
import inspect
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np

from coop_auv_env import sensors
from coop_auv_env.acoustic import believed_range_sigma, loss_probability, send_times
from coop_auv_env.config import AcousticConfig, EnvConfig, VehicleLimits
from coop_auv_env.observations import MASTER
from coop_auv_env.pipeline import estimated_biases, sensor_biases, unmodelled_range_variance
from coop_auv_env.rewards import master_rewards
from coop_auv_env.world import KinematicLimits, wrap_angle
from estimators.biases import NO_BIASES, BiasModel
from estimators.models import slot_residuals, squared_slant_range

CRITERIA = ("trace", "logdet")
PENALTY_TERMS = ("area_exit", "contact_loss", "safety")  #: the reward terms the greedy planner avoids


class MasterPolicy(Protocol):
    """A master controller: ``reset`` at the start of an episode, then ``act`` once per step."""

    name: str

    def reset(self, config: EnvConfig, seed: int | None = None) -> None: ...

    def act(self, observation: np.ndarray) -> np.ndarray: ...


def positive(name: str, value: float) -> float:
    """``value`` if it is finite and above zero, else ``ValueError`` naming ``name``."""
    if not 0 < value < np.inf:
        raise ValueError(f"{name}: must be a finite number > 0, got {value!r}")
    return value


def at_least(name: str, value: float, low: float) -> float:
    """``value`` if it is finite and at least ``low``, else ``ValueError`` naming ``name`` and ``low``."""
    if not low <= value < np.inf:
        raise ValueError(f"{name}: must be a finite number >= {low:g}, got {value!r}")
    return value


def check_speed(speed: float | None, limits: VehicleLimits) -> None:
    """``ValueError`` naming ``speed`` unless it is ``None`` or within the vehicle's ``limits``."""
    if speed is not None and not limits.min_speed <= speed <= limits.max_speed:
        raise ValueError(f"speed: must be in [{limits.min_speed:g}, {limits.max_speed:g}] m/s, got {speed!r}")


# ---------------------------------------------------------------------- observation and commands
@dataclass(frozen=True)
class MasterView:
    """The master observation unpacked (SI units, area frame); every field has the observation's
    leading axes ``...`` (none for one vector).

    Attributes:
        position: ``(..., 2)`` m, own navigation. heading: ``(...)`` rad. speed: ``(...)`` m/s.
        depth: ``(...)`` m, measured. navigation_sigma: ``(...)`` m, its INS's per-axis sigma.
        reported: ``(..., S, 2)`` m, the slaves' last reported MHE estimates (absolute).
        covariance: ``(..., S, 2, 2)`` m^2, their reported covariances.
        age: ``(..., S)`` s, time since each reported estimate was made.
        velocity: ``(..., S, 2)`` m/s, the slaves' reported velocities through water.
    """

    position: np.ndarray
    heading: np.ndarray
    speed: np.ndarray
    depth: np.ndarray
    navigation_sigma: np.ndarray
    reported: np.ndarray
    covariance: np.ndarray
    age: np.ndarray
    velocity: np.ndarray


def read_observation(observation: np.ndarray, n_slaves: int) -> MasterView:
    """Unpack master observation vectors ``(..., dim)`` of ``n_slaves`` slaves (layout :data:`MASTER`)."""
    f = MASTER.unpack(np.asarray(observation, dtype=float), n_slaves=n_slaves)
    position, heading = f["navigation"], f["heading"]
    sx, sy, rho = np.moveaxis(f["uncertainty"], -1, 0)
    cross = rho * sx * sy
    covariance = np.stack([np.stack([sx**2, cross], -1), np.stack([cross, sy**2], -1)], -2)
    return MasterView(
        position=position,
        heading=np.arctan2(heading[..., 1], heading[..., 0]),
        speed=f["speed"][..., 0],
        depth=f["depth"][..., 0],
        navigation_sigma=f["navigation_sigma"][..., 0],
        reported=position[..., None, :] + f["relative"],
        covariance=covariance,
        age=f["age"][..., 0],
        velocity=f["velocity"],
    )


def dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(...)``, the dot products of the vectors ``(..., 2)`` of ``a`` and ``b``, rounded as
    ``a @ b`` of one pair is (a stacked matmul: the same result, bit for bit, in any batch)."""
    return (a[..., None, :] @ b[..., :, None])[..., 0, 0]


def commanded_speed(command: np.ndarray, limits: VehicleLimits) -> np.ndarray:
    """m/s, speed command in ``[-1, 1]`` mapped linearly onto ``[min_speed, max_speed]``."""
    return limits.min_speed + 0.5 * (np.clip(command, -1.0, 1.0) + 1.0) * (limits.max_speed - limits.min_speed)


def speed_command(speed: float | np.ndarray, limits: VehicleLimits) -> np.ndarray:
    """The speed commands in ``[-1, 1]`` for ``speed`` m/s (inverse of :func:`commanded_speed`, clipped)."""
    span = limits.max_speed - limits.min_speed
    if span <= 0:
        return np.zeros_like(speed, dtype=float)
    return np.clip(2.0 * (np.asarray(speed) - limits.min_speed) / span - 1.0, -1.0, 1.0)


def turn_command(desired_heading: np.ndarray, heading: np.ndarray, config: EnvConfig) -> np.ndarray:
    """Turn-rate commands closing the heading errors within one decision interval (clipped)."""
    rate = wrap_angle(desired_heading - heading) / config.decision_interval
    return np.clip(rate / config.master.max_turn_rate, -1.0, 1.0)


def velocity_action(view: MasterView, velocity: np.ndarray, config: EnvConfig) -> np.ndarray:
    """``(..., 2)`` actions steering the masters onto the ground ``velocity`` ``(..., 2)`` m/s
    (speed clipped to the limits; the heading kept where the velocity is zero)."""
    speed = np.hypot(velocity[..., 0], velocity[..., 1])
    heading = np.where(speed > 1e-9, np.arctan2(velocity[..., 1], velocity[..., 0]), view.heading)
    return np.stack([speed_command(speed, config.master), turn_command(heading, view.heading, config)], -1)


def unit(vector: np.ndarray, fallback_angle: np.ndarray) -> np.ndarray:
    """``vector`` ``(..., 2)`` normalized, or the unit vector at ``fallback_angle`` rad where it is (near) zero."""
    norm = np.hypot(vector[..., 0], vector[..., 1])[..., None]
    small = norm < 1e-6
    fallback = np.stack([np.cos(fallback_angle), np.sin(fallback_angle)], -1)
    return np.where(small, fallback, vector / np.where(small, 1.0, norm))


def left_normal(direction: np.ndarray) -> np.ndarray:
    """``direction`` ``(..., 2)`` turned 90 degrees counter-clockwise."""
    return np.stack([-direction[..., 1], direction[..., 0]], -1)


# ---------------------------------------------------------------------- slave reports
class SlaveTracker:
    """Slave positions extrapolated from their last reports (of one master, or of the rows of a
    batch: the leading axes ``...`` of the views it is given).

    Each report carries the slave's estimate and its velocity through water; the tracker moves
    the estimate on by that velocity plus the configured ocean current for the time since the
    report was made.

    Attributes:
        time: ``(..., S)`` s, when the stored reports were made. reported: ``(..., S, 2)`` m.
        velocity: ``(..., S, 2)`` m/s over ground.
    """

    def __init__(self, config: EnvConfig) -> None:
        n = config.n_slaves
        self.current = np.asarray(config.current, dtype=float)
        self.time = np.full(n, -np.inf)
        self.reported = np.zeros((n, 2))
        self.velocity = np.zeros((n, 2))

    def update(self, view: MasterView, now: float) -> None:
        """Take the reports of ``view``, observed at ``now`` s."""
        self.time = now - view.age
        self.reported = view.reported.copy()
        self.velocity = view.velocity + self.current

    def positions(self, times: np.ndarray) -> np.ndarray:
        """``(..., T, S, 2)`` m, the predicted slave positions at absolute ``times`` ``(T,)`` s."""
        elapsed = np.asarray(times, dtype=float)[:, None] - self.time[..., None, :]
        return self.reported[..., None, :, :] + elapsed[..., None] * self.velocity[..., None, :, :]

    def at(self, now: float) -> np.ndarray:
        """``(..., S, 2)`` m, the predicted slave positions at the absolute time ``now`` s."""
        return self.reported + (now - self.time)[..., None] * self.velocity

    def mean_velocity(self) -> np.ndarray:
        """``(..., 2)`` m/s, the slaves' mean estimated velocity."""
        return self.velocity.mean(axis=-2)


# ---------------------------------------------------------------------- policies
class ConstantPolicy:
    """A fixed action, set from the configuration at :meth:`reset`."""

    name = "constant"

    def __init__(self) -> None:
        self.action = np.zeros(2, dtype=np.float32)

    def reset(self, config: EnvConfig, seed: int | None = None) -> None:
        self.action = np.asarray(self.constant(config), dtype=np.float32)

    def constant(self, config: EnvConfig) -> np.ndarray:
        raise NotImplementedError

    def act(self, observation: np.ndarray) -> np.ndarray:
        return np.broadcast_to(self.action, np.shape(observation)[:-1] + (2,)).copy()


class Stationary(ConstantPolicy):
    """Loiter: minimum speed, circling at the maximum turn rate (radius ``min_speed / max_turn_rate``)."""

    name = "stationary"

    def constant(self, config: EnvConfig) -> np.ndarray:
        return np.array([-1.0, 1.0])


class Transit(ConstantPolicy):
    """A straight line along the start heading at ``speed`` m/s (default: the slaves' cruise speed)."""

    name = "transit"

    def __init__(self, speed: float | None = None) -> None:
        super().__init__()
        self.speed = speed

    def reset(self, config: EnvConfig, seed: int | None = None) -> None:
        check_speed(self.speed, config.master)
        super().reset(config, seed)

    def constant(self, config: EnvConfig) -> np.ndarray:
        speed = config.mission.cruise_speed if self.speed is None else self.speed
        return np.array([speed_command(speed, config.master), 0.0])


class TrackingPolicy:
    """Base of the policies that follow the slaves' reports: keeps the clock and a :class:`SlaveTracker`.

    ``act`` takes one observation or a batch of rows (:attr:`batched`: :meth:`command` is written
    for views with leading axes)."""

    name = "tracking"

    def reset(self, config: EnvConfig, seed: int | None = None) -> None:
        self.config = config
        self.tracker = SlaveTracker(config)
        self.now = 0.0

    def act(self, observation: np.ndarray) -> np.ndarray:
        view = read_observation(observation, self.config.n_slaves)
        self.tracker.update(view, self.now)
        action = self.command(view)
        self.now += self.config.decision_interval
        return np.clip(action, -1.0, 1.0).astype(np.float32)

    def command(self, view: MasterView) -> np.ndarray:
        """The ``(..., 2)`` actions for ``view`` (the tracker already holds its reports)."""
        raise NotImplementedError

    def centroid(self) -> np.ndarray:
        """``(..., 2)`` m, the slaves' predicted centroid now."""
        return self.tracker.at(self.now).mean(axis=-2)

    def pursue(self, view: MasterView, point: np.ndarray, point_velocity: np.ndarray, time_constant: float):
        """Actions toward a moving ``point`` ``(..., 2)``: its velocity plus the offset closed in
        ``time_constant`` s."""
        return velocity_action(view, point_velocity + (point - view.position) / time_constant, self.config)


class Circle(TrackingPolicy):
    """Circle the slaves' estimated centroid counter-clockwise at ``radius`` m, at ground speed
    ``speed`` m/s (default: the master's maximum).

    A guidance vector field in the centroid's frame: tangential on the circle, turning inward
    (outward) by ``atan(gain * (d - radius) / radius)`` outside (inside); its relative speed is
    chosen so the ground speed (centroid velocity added) is ``speed`` where it can be.
    """

    name = "circle"

    def __init__(self, radius: float = 300.0, gain: float = 1.0, speed: float | None = None) -> None:
        self.radius = positive("radius", radius)
        self.gain = positive("gain", gain)
        self.speed = speed

    def reset(self, config: EnvConfig, seed: int | None = None) -> None:
        check_speed(self.speed, config.master)
        super().reset(config, seed)

    def command(self, view: MasterView) -> np.ndarray:
        offset = self.centroid() - view.position
        distance = np.hypot(offset[..., 0], offset[..., 1])
        bearing = np.arctan2(offset[..., 1], offset[..., 0])
        course = bearing - np.pi / 2 + np.arctan(self.gain * (distance - self.radius) / self.radius)
        direction = np.stack([np.cos(course), np.sin(course)], -1)
        drift = self.tracker.mean_velocity()
        along = dot(direction, drift)
        top = self.config.master.max_speed if self.speed is None else self.speed
        relative = -along + np.sqrt(np.maximum(along**2 - dot(drift, drift) + top**2, 0.0))
        return velocity_action(view, drift + relative[..., None] * direction, self.config)


class ZigZag(TrackingPolicy):
    """Zig-zag ahead of the slaves: a point ``lead`` m ahead of their centroid along their mean
    velocity, swept sideways by a triangle wave of ``amplitude`` m and ``period`` s, pursued."""

    name = "zigzag"

    def __init__(
        self, amplitude: float = 300.0, lead: float = 200.0, period: float = 900.0, time_constant: float = 60.0
    ) -> None:
        self.amplitude, self.lead = at_least("amplitude", amplitude, 0.0), lead
        self.period, self.time_constant = positive("period", period), positive("time_constant", time_constant)

    def sweep(self) -> tuple[float, float]:
        """Lateral offset (m) and its rate (m/s) of the triangle wave now."""
        phase = (self.now / self.period) % 1.0
        offset = self.amplitude * (1.0 - 4.0 * abs(phase - 0.5))
        rate = 4.0 * self.amplitude / self.period * (1.0 if phase < 0.5 else -1.0)
        return offset, rate

    def command(self, view: MasterView) -> np.ndarray:
        drift = self.tracker.mean_velocity()
        ahead = unit(drift, view.heading)
        side = left_normal(ahead)
        offset, rate = self.sweep()
        point = self.centroid() + self.lead * ahead + offset * side
        return self.pursue(view, point, drift + rate * side, self.time_constant)


class Abeam(TrackingPolicy):
    """Hold the slaves' centroid abeam: ``standoff`` m to the side of it, perpendicular to their
    mean velocity, on the side the master is on, moving with them."""

    name = "abeam"

    def __init__(self, standoff: float = 300.0, time_constant: float = 60.0) -> None:
        self.standoff = at_least("standoff", standoff, 0.0)
        self.time_constant = positive("time_constant", time_constant)

    def command(self, view: MasterView) -> np.ndarray:
        drift = self.tracker.mean_velocity()
        centroid = self.centroid()
        side = left_normal(unit(drift, view.heading))
        side = np.where((dot(side, view.position - centroid) < 0)[..., None], -side, side)
        return self.pursue(view, centroid + self.standoff * side, drift, self.time_constant)


# ---------------------------------------------------------------------- greedy information planner
def predict_master(
    position: np.ndarray, heading: np.ndarray, speed: np.ndarray, commands: np.ndarray, config: EnvConfig, steps: int
) -> np.ndarray:
    """``(..., C, steps * substeps + 1, 2)`` m: master positions at the sub-step boundaries, each
    of the ``(C, 2)`` commands held for ``steps`` decision steps from the ``position`` ``(..., 2)``,
    ``heading`` and ``speed`` ``(...)`` (eq. 1, Euler sub-steps as the env's).

    Noise-free and closed form: the heading turns at the commanded rate, the speed follows its
    command with the first-order gain of one sub-step, the current adds.
    """
    k = config.substeps * steps
    dt = config.decision_interval / config.substeps
    gain = KinematicLimits.stack([(config.master, 1)], dt).speed_gain[0]
    target = commanded_speed(commands[:, :1], config.master)  # (C, 1)
    n = np.arange(k)
    speed, heading = np.asarray(speed)[..., None, None], np.asarray(heading)[..., None, None]
    speeds = target + (speed - target) * (1.0 - gain) ** n  # speed during each sub-step (..., C, k)
    headings = heading + np.clip(commands[:, 1:], -1.0, 1.0) * config.master.max_turn_rate * dt * n
    velocity = speeds[..., None] * np.stack([np.cos(headings), np.sin(headings)], -1) + np.asarray(config.current)
    path = np.cumsum(dt * velocity, axis=-2)
    start = np.zeros(path.shape[:-2] + (1, 2))
    return np.asarray(position)[..., None, None, :] + np.concatenate([start, path], axis=-2)


def step_process_noise(velocity: np.ndarray, config: EnvConfig) -> np.ndarray:
    """``(..., S, 2, 2)`` m^2: the dead-reckoning covariance a slave at cruise speed reports for one
    decision step (:func:`coop_auv_env.sensors.dead_reckoning`), oriented along the estimated
    ``velocity`` ``(..., S, 2)``; isotropic (the mean variance) where the velocity is unknown (zero)."""
    shape, velocity = velocity.shape[:-1], velocity.reshape(-1, 2)
    k, n = config.substeps, len(velocity)
    heading = np.broadcast_to(np.arctan2(velocity[:, 1], velocity[:, 0]), (1, k, n))
    speed = np.full((1, k, n), config.mission.cruise_speed)
    q = sensors.dead_reckoning(speed, heading, config.decision_interval / k, config.sensors)[0].covariance.copy()
    unknown = np.linalg.norm(velocity, axis=1) < 1e-9
    q[unknown] = 0.5 * np.trace(q[unknown], axis1=-2, axis2=-1)[:, None, None] * np.eye(2)
    return q.reshape(shape + (2, 2))


def bias_transition(velocity: np.ndarray, elapsed: float | np.ndarray, biases: BiasModel) -> np.ndarray:
    """``(..., S, 2 + P, 2 + P)``, the transition of a slave's position and ``biases``' parameters
    over ``elapsed`` s (a number or an array broadcasting to ``(..., S)``) at ``velocity``
    ``(..., S, 2)`` m/s through water (eq. 2 with the corrections, linearized at zero: the
    displacement ``g`` gains ``beta g_perp + kappa g``; the parameters are constant, and the range
    scale and the masters' drift do not move the slave)."""
    g = np.asarray(elapsed, dtype=float)[..., None] * np.asarray(velocity, dtype=float)
    moving = {"heading": np.stack([-g[..., 1], g[..., 0]], -1), "dvl_scale": g}
    n = 2 + biases.size
    transition = np.broadcast_to(np.eye(n), g.shape[:-1] + (n, n)).copy()
    for i, name in enumerate(biases.names):
        if name in moving:
            transition[..., :2, 2 + i] = moving[name]
    return transition


def predict_joint(
    covariance: np.ndarray, velocity: np.ndarray, process: np.ndarray, elapsed: float | np.ndarray, biases: BiasModel
) -> np.ndarray:
    """``(..., S, 2 + P, 2 + P)`` joint covariances ``elapsed`` s later: ``F P F^T`` plus the
    positions' white process noise ``process`` ``(..., S, 2, 2)`` per second (:func:`bias_transition`)."""
    f = bias_transition(velocity, elapsed, biases)
    out = f @ covariance @ np.swapaxes(f, -1, -2)
    out[..., :2, :2] += np.asarray(elapsed, dtype=float)[..., None, None] * process
    return out


def joint_covariance(position: np.ndarray, cross: np.ndarray, parameters: np.ndarray) -> np.ndarray:
    """``(..., S, 2 + P, 2 + P)`` from the reported position covariances ``(..., S, 2, 2)`` and the
    planner's own cross-covariances ``(..., S, 2, P)`` and parameter covariances ``(..., S, P, P)``,
    the cross terms shrunk where needed so the whole stays positive definite (at most 0.9 of the
    position covariance is explained by the parameters)."""
    if parameters.shape[-1] == 0:
        return position.copy()
    explained = np.linalg.solve(position, cross @ np.linalg.solve(parameters, np.swapaxes(cross, -1, -2)))
    largest = np.linalg.eigvals(explained).real.max(-1)
    cross = cross * np.sqrt(np.minimum(1.0, 0.9 / np.maximum(largest, 1e-300)))[..., None, None]
    return np.block([[position, cross], [np.swapaxes(cross, -1, -2), parameters]])


def slant_range(slaves: np.ndarray, anchor: np.ndarray, depth_difference: float | np.ndarray) -> np.ndarray:
    """m, slant range from a ping sent at ``anchor`` ``(..., 2)`` to ``slaves`` ``(..., 2)`` with
    the vertical ``depth_difference`` (a number or broadcasting to ``(...)``;
    :func:`estimators.models.squared_slant_range`)."""
    return np.sqrt(
        squared_slant_range(slaves[..., 0], slaves[..., 1], anchor[..., 0], anchor[..., 1], depth_difference, 0.0, 0.0)
    )


def range_gradient(
    slaves: np.ndarray,
    anchor: np.ndarray,
    depth_difference: float | np.ndarray,
    acoustic: AcousticConfig,
    biases: BiasModel = NO_BIASES,
    travelled: float | np.ndarray = 0.0,
    added_variance: float | np.ndarray = 0.0,
):
    """``(..., 2 + P)``, the gradient ``a`` in the slave's position and its ``biases``' parameters
    (at zero, the prior mean) of the estimators' normalized range residual
    (:func:`estimators.models.slot_residuals`: slant range over the believed sigma, with the
    ``added_variance`` m^2 of the errors they do not model) for a ping sent at ``anchor``
    ``(..., 2)`` with the vertical ``depth_difference`` by a master that had flown ``travelled`` m
    (both numbers or ``(...)``, as ``added_variance``; its drift is ``biases``' first master's):
    one ping's Fisher information is ``a a^T``. ``ValueError`` if ``biases`` has the drift of
    more than one master."""
    if biases.master_drift and biases.masters != 1:
        raise ValueError(f"biases: must hold the drift of one master (masters=1), got masters={biases.masters}")
    slaves, anchor = np.broadcast_arrays(np.asarray(slaves, dtype=float), np.asarray(anchor, dtype=float))
    depth_difference = np.broadcast_to(depth_difference, slaves.shape[:-1]).reshape(-1, 1)
    travelled = np.broadcast_to(np.asarray(travelled, dtype=float), slaves.shape[:-1]).reshape(-1, 1)
    added_variance = np.broadcast_to(added_variance, slaves.shape[:-1]).reshape(-1, 1)
    shape, flat = slaves.shape, slaves.reshape(-1, 2)
    state = np.ascontiguousarray(np.concatenate([flat, np.zeros((len(flat), biases.size))], 1))
    distance = slant_range(flat, anchor.reshape(-1, 2), depth_difference[:, 0])[:, None]
    fields = (
        distance,
        np.hypot(believed_range_sigma(distance, acoustic), np.sqrt(added_variance)),  # exact with none added
        np.ascontiguousarray(anchor.reshape(-1, 1, 2)),
        np.ascontiguousarray(depth_difference, dtype=float),
        np.zeros((len(state), 1, 2)),
        np.ascontiguousarray(travelled),
    )
    return slot_residuals(state, biases.index, biases.drift_column(0), fields, 0, False)[1].reshape(
        *shape[:-1], 2 + biases.size
    )


def range_update(covariance: np.ndarray, gradient: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """EKF range update ``P+ = (P^-1 + w a a^T)^-1`` in covariance form (batched).

    ``covariance`` ``(..., n, n)``; ``gradient`` ``(..., n)`` the residual's gradient ``a``
    (:func:`range_gradient`); ``weight`` ``(...)`` in ``[0, 1]`` (0: no update, ``P+ = P``).
    Computed as ``P - w P a a^T P / (w a^T P a + 1)``.
    """
    pa = covariance @ gradient[..., None]  # (..., 2, 1)
    innovation = (gradient[..., None, :] @ pa)[..., 0, 0]
    gain = weight / (weight * innovation + 1.0)
    return covariance - gain[..., None, None] * (pa @ np.swapaxes(pa, -1, -2))


def reception_weight(distance: np.ndarray, acoustic: AcousticConfig, loss_weighting: bool) -> np.ndarray:
    """``[0, 1]``: 0 beyond the modem range, else the reception probability (1 without ``loss_weighting``)."""
    weight = (distance <= acoustic.max_range).astype(float)
    return weight * (1.0 - loss_probability(distance, acoustic)) if loss_weighting else weight


def range_error_models(config: EnvConfig) -> tuple[BiasModel, BiasModel]:
    """The world's constant errors and those the estimators estimate
    (:func:`coop_auv_env.pipeline.sensor_biases`, :func:`~coop_auv_env.pipeline.estimated_biases`)."""
    return sensor_biases(config), estimated_biases(config)


def ping_update(
    covariance: np.ndarray,
    anchor: np.ndarray,
    slaves: np.ndarray,
    depth_difference: float | np.ndarray,
    config: EnvConfig,
    loss_weighting: bool,
    biases: BiasModel = NO_BIASES,
    travelled: float | np.ndarray = 0.0,
    range_errors: tuple[BiasModel, BiasModel] | None = None,
) -> np.ndarray:
    """Covariances ``(..., S, 2 + P, 2 + P)`` of the slaves' positions and ``biases``' parameters
    after a ping sent at ``anchor`` ``(..., 1, 2)`` by a master that had ``travelled`` m
    (``(..., 1)`` or a number) and heard at ``slaves`` ``(..., S, 2)`` (slant geometry), weighted
    by :func:`reception_weight`; its range variance is the estimators' (the range errors they do
    not estimate added: :func:`coop_auv_env.pipeline.unmodelled_range_variance` of
    ``range_errors``, :func:`range_error_models` of ``config`` unless given)."""
    distance = slant_range(slaves, anchor, depth_difference)
    weight = reception_weight(distance, config.acoustic, loss_weighting)
    every, modelled = range_error_models(config) if range_errors is None else range_errors
    added = unmodelled_range_variance(distance, travelled, every, modelled)
    gradient = range_gradient(slaves, anchor, depth_difference, config.acoustic, biases, travelled, added)
    return range_update(covariance, gradient, weight)


def ping_schedule(t0: float, t1: float, config: EnvConfig) -> list[tuple[float, int]]:
    """``(send time s, master)`` of every TDMA ping in ``[t0, t1)``, in time order (the schedule
    of :func:`coop_auv_env.acoustic.send_times`)."""
    cycle = config.cycle_duration
    first, _ = send_times(t0, t1, config.n_masters, config.acoustic.slot_duration)
    pings = [(float(t), m) for m, start in enumerate(first) for t in np.arange(start, t1 - 1e-9 * cycle, cycle)]
    return sorted(pings)


def path_at(path: np.ndarray, t: float, config: EnvConfig) -> np.ndarray:
    """``(..., 2)`` m, the predicted ``path`` ``(..., T, 2)`` (sub-step boundaries from its start)
    at ``t`` s after its start, linearly interpolated."""
    u = t / (config.decision_interval / config.substeps)
    i = min(int(u), path.shape[-2] - 2)
    return path[..., i, :] + (u - i) * (path[..., i + 1, :] - path[..., i, :])


def path_length(path: np.ndarray) -> np.ndarray:
    """``(..., T)`` m, the distance flown along ``path`` ``(..., T, 2)`` from its start."""
    steps = np.linalg.norm(np.diff(path, axis=-2), axis=-1)
    return np.concatenate([np.zeros(steps.shape[:-1] + (1,)), np.cumsum(steps, axis=-1)], axis=-1)


def step_penalties(path: np.ndarray, slaves: np.ndarray, config: EnvConfig) -> np.ndarray:
    """``(..., C)``, the master reward's penalties (:func:`coop_auv_env.rewards.master_rewards`:
    area exit, contact loss, safety; positive) summed over the decision steps of the master
    ``path`` ``(..., C, J, 2)`` and the predicted ``slaves`` ``(..., J, S, 2)``, in reward units."""
    zeros = np.zeros(path.shape[:-1] + (1, 2))
    slaves = slaves[..., None, :, :, :]  # each candidate's
    _, terms = master_rewards(config, np.zeros(slaves.shape[-2]), path[..., None, :], slaves, zeros)
    return -sum(terms[k] for k in PENALTY_TERMS).sum(axis=(-2, -1))


def penalty_cost(penalties: np.ndarray, covariance: np.ndarray, config: EnvConfig, criterion: str) -> np.ndarray:
    """``(..., C)``, reward-unit ``penalties`` ``(..., C)`` in the criterion's units (nats for
    ``logdet``), given the slaves' position ``covariance`` ``(..., S, 2, 2)``:
    the reward trades one unit for ``error_scale / error_weight`` m of the team's mean error, so a
    penalty ``p`` costs what raising every slave's RMS error ``e_i = sqrt(tr P_i)`` by ``d = p
    error_scale / error_weight`` costs: ``sum_i 4 ln(1 + d / e_i)`` for ``logdet`` (the log-det of
    a covariance scaled to ``(e + d)^2 / e^2``), ``sum_i (e_i + d)^2 - e_i^2`` for ``trace``."""
    r = config.reward
    d = penalties[..., None] * r.error_scale / max(r.error_weight, 1e-12)
    e = np.sqrt(np.trace(covariance, axis1=-2, axis2=-1))[..., None, :]
    if criterion == "trace":
        return ((e + d) ** 2 - e**2).sum(-1)
    return (4.0 * np.log1p(d / e)).sum(-1)


def uncertainty_cost(covariance: np.ndarray, criterion: str) -> np.ndarray:
    """``(..., C)`` sum over slaves of ``trace`` of the positions' block (m^2) or ``logdet`` of the
    ``(..., C, S, n, n)`` covariances (all of them: positions and parameters)."""
    if criterion == "trace":
        return np.trace(covariance[..., :2, :2], axis1=-2, axis2=-1).sum(-1)
    return np.linalg.slogdet(covariance)[1].sum(-1)


def command_grid(n_speeds: int, n_turns: int) -> np.ndarray:
    """``(n_speeds * n_turns, 2)`` candidate commands spanning ``[-1, 1]^2``."""
    speed, turn = np.meshgrid(np.linspace(-1, 1, n_speeds), np.linspace(-1, 1, n_turns), indexing="ij")
    return np.column_stack([speed.ravel(), turn.ravel()])


class Greedy(TrackingPolicy):
    """Greedy information planner: the command of a grid minimizing the slaves' predicted uncertainty.

    Bias-aware: each slave's state is its position and the bias parameters its estimators
    estimate (:func:`coop_auv_env.pipeline.estimated_biases`: compass bias, DVL scale, sound
    speed, and this master's navigation drift, of which each slave estimates its own copy; the
    ping's sender had travelled the odometer the master's reported navigation sigma gives,
    :func:`coop_auv_env.sensors.travelled_distance`, plus its path since), so a ping is worth both
    what it tells of the position now and what it tells of the parameters that make the position
    (or the ranges' anchor) drift later. The joint covariance is the slave's reported
    position covariance with the planner's own parameter and cross covariances
    (:func:`joint_covariance`; from the priors, updated with this master's pings that were heard).

    Each step, every candidate command is held for ``lookahead`` steps: the master's path is
    predicted (:func:`predict_master`), each slave moves with its estimated velocity, its joint
    covariance is brought to now (the report's age, plus this master's last ping if it was heard,
    i.e. the report is fresh) and then updated with this master's pings of the lookahead at their
    send times in its TDMA slot (:func:`ping_schedule`; slot ``master``, one per row, set per copy by
    :func:`coop_auv_env.dataset.own_copies`), propagated by :func:`predict_joint` in between;
    each ping is sent from the predicted path and scored with the estimators' slant-range model
    (:func:`ping_update`). Other masters' pings are left out: their positions are unknown here
    (a bearing-averaged guess at this master's distance measured worse with two masters). The
    cost is the criterion of the final covariances (``logdet``: of positions and parameters;
    ``parameters=False``: of the positions only) plus ``penalty`` times the reward's penalties
    along the path in the criterion's units (:func:`penalty_cost`; ``penalty = 1``: the reward's
    own exchange rate).
    """

    name = "greedy"

    def __init__(
        self,
        lookahead: int = 4,
        n_speeds: int = 3,
        n_turns: int = 7,
        criterion: str = "logdet",
        loss_weighting: bool = True,
        penalty: float = 1.0,
        parameters: bool = True,
    ) -> None:
        if criterion not in CRITERIA:
            raise ValueError(f"criterion: must be one of {CRITERIA}, got {criterion!r}")
        self.lookahead = at_least("lookahead", lookahead, 1)
        self.criterion, self.loss_weighting = criterion, loss_weighting
        self.penalty, self.parameters = at_least("penalty", penalty, 0.0), parameters
        n_speeds, n_turns = at_least("n_speeds", n_speeds, 2), at_least("n_turns", n_turns, 2)  # both ends
        self.commands = command_grid(n_speeds, n_turns)
        self.master: int | np.ndarray = 0  #: the TDMA slot of the master flying this copy (``(R,)``: of each row)

    def reset(self, config: EnvConfig, seed: int | None = None) -> None:
        super().reset(config, seed)
        self.biases = replace(estimated_biases(config), masters=1)  # this master's drift only
        self.range_errors = range_error_models(config)  # once, not per planned ping
        p, n = self.biases.size, config.n_slaves
        self.cross = np.zeros((n, 2, p))  #: m, the planner's position-parameter covariances ``(..., S, 2, P)``
        self.parameter_covariance = np.broadcast_to(self.biases.prior_cov(), (n, p, p)).copy()
        self.last_ping = np.zeros(2)  #: m, where this master's last ping was sent (``(..., 2)``)
        self.last_travelled = np.zeros(())  #: m, its odometer then (``(...)``)
        self.pinged = np.zeros((), dtype=bool)  #: whether it pinged in the last step (``(...)``)

    def act(self, observation: np.ndarray) -> np.ndarray:
        """One observation ``(dim,)`` or a batch ``(R, dim)``: the planner plans on rows."""
        observation = np.asarray(observation)
        if observation.ndim not in (1, 2):
            raise ValueError(f"observation: expected (dim,) or (R, dim), got shape {observation.shape}")
        if observation.ndim == 1:
            return super().act(observation[None])[0]
        return super().act(observation)

    def depth_difference(self, view: MasterView) -> np.ndarray:
        """``(R,)`` m, the masters' measured depths less the slaves' mission depth."""
        return view.depth - self.config.mission.slave_depth

    def water_velocity(self) -> np.ndarray:
        """``(R, S, 2)`` m/s, the slaves' estimated velocities through water (what their DVLs measure)."""
        return self.tracker.velocity - self.tracker.current

    def odometer(self, view: MasterView, path: np.ndarray) -> np.ndarray:
        """``(R, C, T)`` m, the distance the master will have travelled along the candidates'
        ``path`` ``(R, C, T, 2)``: what its reported navigation sigma tells now, plus the path."""
        now = sensors.travelled_distance(view.navigation_sigma, self.config.sensors)
        return now[:, None, None] + path_length(path)

    def slots(self, rows: int) -> np.ndarray:
        """``(rows,)``, each row's TDMA slot."""
        return np.broadcast_to(np.asarray(self.master), (rows,))

    def current_covariance(self, view: MasterView, rate: np.ndarray) -> np.ndarray:
        """``(R, S, 2 + P, 2 + P)``: the joint covariances (:func:`joint_covariance`) with the last
        ping (if heard) and the report's age; keeps their parameter blocks for the next step."""
        rows = len(view.covariance)
        cross = np.broadcast_to(self.cross, (rows,) + self.cross.shape[-3:])
        parameters = np.broadcast_to(self.parameter_covariance, (rows,) + self.parameter_covariance.shape[-3:])
        joint = joint_covariance(view.covariance, cross, parameters)
        heard = self.pinged[..., None] & (view.age <= 1.5 * self.config.decision_interval)
        if heard.any():
            depth = self.depth_difference(view)[:, None]
            anchor = np.where(self.pinged[..., None], self.last_ping, view.position)[:, None]  # own where none
            travelled = self.last_travelled[..., None]
            updated = ping_update(
                joint, anchor, view.reported, depth, self.config, False, self.biases, travelled, self.range_errors
            )
            joint = np.where(heard[..., None, None], updated, joint)
        joint = predict_joint(joint, self.water_velocity(), rate, view.age, self.biases)
        self.cross, self.parameter_covariance = joint[..., :2, 2:], joint[..., 2:, 2:]
        return joint

    def predicted_covariance(
        self, view: MasterView, path: np.ndarray, odometer: np.ndarray, pings: list[tuple[float, int]]
    ) -> np.ndarray:
        """``(R, C, S, 2 + P, 2 + P)`` at the end of the lookahead along the candidates' ``path``
        ``(R, C, T, 2)`` (with the master's ``odometer`` ``(R, C, T)`` along it): each row updated
        with its own slot's ``pings`` only."""
        config, horizon = self.config, self.lookahead * self.config.decision_interval
        rate = step_process_noise(self.tracker.velocity, config) / config.decision_interval
        current = self.current_covariance(view, rate)
        covariance = np.repeat(current[:, None], path.shape[1], axis=1)  # each candidate's
        velocity, rate, biases = self.water_velocity()[:, None], rate[:, None], self.biases
        depth = self.depth_difference(view)[:, None, None]
        slots, elapsed = self.slots(len(path)), np.zeros(len(path))
        for send, master in pings:
            mine = slots == master  # only these rows' master sends this ping
            if not mine.any():
                continue
            rows = slice(None) if mine.all() else np.flatnonzero(mine)
            grown = predict_joint(
                covariance[rows], velocity[rows], rate[rows], (send - self.now - elapsed[rows])[:, None, None], biases
            )
            anchor = path_at(path[rows], send - self.now, config)[..., None, :]
            travelled = path_at(odometer[rows][..., None], send - self.now, config)
            slaves = self.tracker.at(send)[rows][:, None]
            covariance[rows] = ping_update(
                grown, anchor, slaves, depth[rows], config, self.loss_weighting, biases, travelled, self.range_errors
            )
            elapsed[rows] = send - self.now
        return predict_joint(covariance, velocity, rate, (horizon - elapsed)[:, None, None], biases)

    def command(self, view: MasterView) -> np.ndarray:
        """``(R, 2)``: each row's candidate command of least predicted uncertainty plus penalties."""
        config, steps = self.config, self.lookahead
        interval, k = config.decision_interval, config.substeps
        path = predict_master(view.position, view.heading, view.speed, self.commands, config, steps)
        pings = ping_schedule(self.now, self.now + steps * interval, config)
        odometer = self.odometer(view, path)
        covariance = self.predicted_covariance(view, path, odometer, pings)
        scored = covariance if self.parameters else covariance[..., :2, :2]
        slaves = self.tracker.positions(self.now + interval * np.arange(1, steps + 1))
        penalties = penalty_cost(
            step_penalties(path[..., k::k, :], slaves, config), view.covariance, config, self.criterion
        )
        best = np.argmin(uncertainty_cost(scored, self.criterion) + self.penalty * penalties, axis=-1)
        chosen = np.arange(len(best)), best
        self.remember_ping(path[chosen], odometer[chosen], pings)
        return self.commands[best]

    def remember_ping(self, flown: np.ndarray, odometer: np.ndarray, pings: list[tuple[float, int]]) -> None:
        """Store where each row's first own ping of this step is sent along its chosen path
        ``flown`` ``(R, T, 2)`` and the ``odometer`` ``(R, T)`` then (:attr:`last_ping`,
        :attr:`last_travelled`, :attr:`pinged`)."""
        slots, interval, rows = self.slots(len(flown)), self.config.decision_interval, len(flown)
        self.pinged, self.last_ping, self.last_travelled = (
            np.zeros(rows, dtype=bool),
            np.zeros((rows, 2)),
            np.zeros(rows),
        )
        for send, master in pings:
            if send >= self.now + interval:
                break
            first = (slots == master) & ~self.pinged
            self.last_ping[first] = path_at(flown[first], send - self.now, self.config)
            self.last_travelled[first] = path_at(odometer[first][..., None], send - self.now, self.config)[..., 0]
            self.pinged |= first


Factory = Callable[[], MasterPolicy]

SCRIPTED: dict[str, Callable[..., MasterPolicy]] = {
    "stationary": Stationary,
    "transit": Transit,
    "circle": Circle,
    "zigzag": ZigZag,
    "abeam": Abeam,
    "greedy": Greedy,
}


def scripted_factory(
    text: str,
    scripted: Mapping[str, Callable[..., MasterPolicy]] = SCRIPTED,
    label: str | None = None,
    others: str = "",
) -> Factory:
    """The factory of the scripted policy ``text``: ``NAME`` (its default parameters) or
    ``NAME:KEY=VALUE[:KEY=VALUE...]``, each ``KEY`` one of its constructor's parameters
    (``circle:radius=200``, ``greedy:lookahead=6:criterion=trace``). ``ValueError`` naming the
    text and what is allowed for an unknown name or key, a value of the wrong type, or one out of
    range (the policy is built once to check); the messages quote ``label`` (default ``text``),
    and an unknown name's lists ``others``, the forms allowed besides."""
    label = repr(text if label is None else label)
    name, *pairs = (part.strip() for part in text.strip().split(":"))
    if name not in scripted:
        raise ValueError(f"{label}: unknown policy name {name!r}; allowed names: {', '.join(sorted(scripted))}{others}")
    build = scripted[name]
    types = parameter_types(build)
    allowed = f"KEY one of {', '.join(types)}" if types else f"{name} takes no parameters"
    parameters = {}
    for pair in pairs:
        key, sep, value = (part.strip() for part in pair.partition("="))
        if not sep:
            raise ValueError(f"{label}: {pair!r} is not KEY=VALUE ({allowed})")
        if key not in types or key in parameters:
            problem = "given twice" if key in parameters else "unknown key"
            raise ValueError(f"{label}: {key!r}: {problem} ({allowed})")
        parameters[key] = parse_value(types[key], value, f"{label}: {key}")
    factory = functools.partial(build, **parameters)
    try:
        factory()
    except ValueError as error:
        raise ValueError(f"{label}: {error}") from None
    return factory


def parameter_types(build: Callable[..., MasterPolicy]) -> dict[str, type]:
    """The constructor parameters of a scripted policy and their types (``X | None``: ``X``)."""
    hints = typing.get_type_hints(build.__init__)
    types = {key: hints.get(key, str) for key in inspect.signature(build).parameters}  # unhinted: text
    return {
        key: next(t for t in typing.get_args(kind) or (kind,) if t is not type(None)) for key, kind in types.items()
    }


def parse_value(kind: type, text: str, label: str) -> bool | int | float | str:
    """``text`` as a value of ``kind`` (``bool``: ``true`` or ``false``); ``ValueError`` naming ``label``."""
    if kind is bool:
        if text.lower() not in ("true", "false"):
            raise ValueError(f"{label}: must be true or false, got {text!r}")
        return text.lower() == "true"
    try:
        return kind(text)
    except ValueError:
        raise ValueError(f"{label}: must be {'an' if kind is int else 'a'} {kind.__name__}, got {text!r}") from None


def make_policy(text: str) -> MasterPolicy:
    """A new scripted policy ``NAME`` or ``NAME:KEY=VALUE...`` (:func:`scripted_factory`)."""
    return scripted_factory(text)()
