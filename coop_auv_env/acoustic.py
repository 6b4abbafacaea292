"""Acoustic channel: TDMA ping schedule, one-way travel time, loss, noise and outliers.

Master ``m`` pings at ``n * cycle + m * slot_duration`` (a schedule known to all), broadcasting
its navigation position and measured depth for the send time. A slave hears the ping when the
wavefront, travelling at the TRUE sound speed from the master's true position at send time,
reaches the slave's true position; it converts the travel time into a range with the ASSUMED
sound speed (section II-C).

Arrays have the env axis ``E`` first; the ping schedule is the same for every env. The delivery
of each (slave, master) pair is a compiled numba loop (:func:`_deliver`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit, vectorize

from coop_auv_env.config import AcousticConfig
from coop_auv_env.noise import StepNoise, draw_per_env
from estimators import Ranges

LIGHT_TIME_ITERATIONS = 4  #: fixed-point iterations; the error shrinks by ~speed / sound speed each


@dataclass(frozen=True)
class Track:
    """Piecewise-linear trajectories over one step: ``positions (E, K + 1, V, 2)`` m at ``times (K + 1,)`` s.

    Sub-steps are explicit Euler (constant velocity), so linear interpolation is exact.
    """

    times: np.ndarray
    positions: np.ndarray

    def at(self, t: np.ndarray) -> np.ndarray:
        """Positions ``(E, V, 2)`` of vehicle ``v`` at time ``t[v]`` (extrapolated outside the step)."""
        return _positions_at(np.asarray(t, dtype=float), self.times, self.positions)


@njit(cache=True)
def _positions_at(t, times, positions):
    """The kernel of :meth:`Track.at`."""
    n_envs, _, n_vehicles, _ = positions.shape
    out = np.empty((n_envs, n_vehicles, 2))
    for e in range(n_envs):
        for v in range(n_vehicles):
            out[e, v] = _position_at(t[v], times, positions, e, v)
    return out


def send_times(t0: float, t1: float, n_masters: int, slot: float) -> tuple[np.ndarray, np.ndarray]:
    """TDMA send time ``(M,)`` s of each master's next ping at or after ``t0``, and whether it is before ``t1``."""
    offset = slot * np.arange(n_masters)
    cycle = slot * n_masters
    t = np.ceil((t0 - offset) / cycle - 1e-9) * cycle + offset
    return t, t < t1 - 1e-9 * cycle


@dataclass(frozen=True)
class ChannelState:
    """Pings in flight and interference, carried between steps (truth, for ``state()``).

    Attributes:
        send_time: ``(E, M)`` s, each master's latest ping (``-inf`` before the first).
        source: ``(E, M, 2)`` m, its true position at send time.
        source_depth: ``(E, M)`` m, its true depth.
        anchor: ``(E, M, 2)`` m, the navigation position it broadcast.
        anchor_depth: ``(E, M)`` m, the measured depth it broadcast.
        anchor_sigma: ``(E, M)`` m, the navigation uncertainty it broadcast (std per axis).
        anchor_travelled: ``(E, M)`` m, the distance it had travelled, which it broadcast too.
        pending: ``(E, S, M)`` bool, the latest ping has not reached the slave yet.
        burst: ``(E, S, 2)`` s, start and end of each slave's current interference burst.
        assumed_sound_speed: ``(E,)`` m/s, what the slaves use to convert travel times.
    """

    send_time: np.ndarray
    source: np.ndarray
    source_depth: np.ndarray
    anchor: np.ndarray
    anchor_depth: np.ndarray
    anchor_sigma: np.ndarray
    anchor_travelled: np.ndarray
    pending: np.ndarray
    burst: np.ndarray
    assumed_sound_speed: np.ndarray

    @classmethod
    def initial(
        cls, config: AcousticConfig, n_slaves: int, n_masters: int, rngs: list[np.random.Generator]
    ) -> ChannelState:
        """Nothing in flight; each env's sound-speed error drawn from its generator."""
        e, m = len(rngs), n_masters
        error = config.sound_speed_error * draw_per_env(rngs, lambda rng: rng.uniform(-1.0, 1.0))
        return cls(
            send_time=np.full((e, m), -np.inf),
            source=np.zeros((e, m, 2)),
            source_depth=np.zeros((e, m)),
            anchor=np.zeros((e, m, 2)),
            anchor_depth=np.zeros((e, m)),
            anchor_sigma=np.zeros((e, m)),
            anchor_travelled=np.zeros((e, m)),
            pending=np.zeros((e, n_slaves, m), dtype=bool),
            burst=np.full((e, n_slaves, 2), -np.inf),
            assumed_sound_speed=config.sound_speed * (1.0 + error),
        )


@dataclass(frozen=True)
class PingLog:
    """Reception events of one step per slave and master slot, ``(E, S, M)``; NaN where none.

    Attributes:
        send_time: s. reception_time: s. true_range: m, true slant distance at reception.
        heard: bool, a range was delivered (in range, not lost). outlier: bool, the delivered
            range is a multipath or interference outlier. navigation_sigma: m, the per-axis
            navigation sigma the master broadcast with the ping (0 where none).
    """

    send_time: np.ndarray
    reception_time: np.ndarray
    true_range: np.ndarray
    heard: np.ndarray
    outlier: np.ndarray
    navigation_sigma: np.ndarray


@dataclass(frozen=True)
class ReceiverData:
    """What the slaves contribute to one channel step.

    Attributes:
        track: true slave trajectories of the step.
        depth: ``(E, S)`` m, true depths. measured_depth: ``(E, S)`` m, their depth-sensor readings.
        dr_displacement: ``(E, K, S, 2)`` m, measured dead-reckoning displacement of each sub-step.
    """

    track: Track
    depth: np.ndarray
    measured_depth: np.ndarray
    dr_displacement: np.ndarray


def believed_range_sigma(measured: np.ndarray, config: AcousticConfig) -> np.ndarray:
    """m, the range standard deviation a slave assumes, of the shape of ``measured``: white noise
    and quantization (``resolution^2 / 12``); at least 1 mm so noise-free setups stay valid. The
    sound-speed error, a scale error common to every range, and the master's navigation error,
    common to its pings, are not in it: the estimators model them, or add them where they do not
    (``coop_auv_env.pipeline.unmodelled_inputs``)."""
    variance = config.range_sigma**2 + config.range_resolution**2 / 12.0
    return np.full(np.shape(measured), max(np.sqrt(variance), 1e-3))


def range_scale_sigma(config: AcousticConfig) -> float:
    """Std of the range scale error ``c_assumed / c - 1``: uniform in ``+-sound_speed_error``."""
    return config.sound_speed_error / math.sqrt(3.0)


def loss_probability(distance: np.ndarray, config: AcousticConfig) -> np.ndarray:
    """Packet loss rising quadratically from ``loss_near`` at 0 m to ``loss_far`` at ``max_range``."""
    return packet_loss(distance, config.max_range, config.loss_near, config.loss_far)


@vectorize(["float64(float64, float64, float64, float64)"], cache=True)
def packet_loss(distance: float, max_range: float, loss_near: float, loss_far: float) -> float:
    """:func:`loss_probability` from the configuration's numbers (a ufunc, also for kernels)."""
    if max_range == np.inf:  # (numba's isfinite sets the invalid-operation flag on inf)
        return loss_near
    fraction = min(distance / max_range, 1.0)
    return loss_near + (loss_far - loss_near) * fraction**2


def channel_step(
    state: ChannelState,
    config: AcousticConfig,
    t0: float,
    t1: float,
    new_pings: tuple[np.ndarray, ...],
    receivers: ReceiverData,
    noise: StepNoise,
) -> tuple[ChannelState, Ranges, PingLog]:
    """Deliver every ping that reaches a slave in ``(t0, t1]``.

    ``new_pings = (send_time, sent, source, source_depth, anchor, anchor_depth, anchor_sigma,
    anchor_travelled)`` for each master:
    the pings of this step, ``send_time`` and ``sent`` (masters that ping) ``(M,)`` as the
    schedule is shared, the rest ``(E, M, ...)``. The returned Ranges have one row per slave of
    every env (``E * S``, env-major), the estimators' batch. Each master has two candidate pings,
    its pending previous one and this step's; a newer ping replaces the older one (a ping older
    than one cycle is abandoned). Beyond ``max_range`` nothing is ever heard; otherwise a
    reception is lost with :func:`loss_probability`, gets Gaussian noise and quantization, and may
    be a multipath outlier (positive bias) or, during an interference burst, a false early detection.
    """
    send_time, sent, source, source_depth, anchor, anchor_depth, anchor_sigma, anchor_travelled = new_pings
    e, s, m = state.pending.shape
    burst = state.burst.copy()  # updated in place by the kernel
    burst_start = -math.expm1(-config.burst_rate * (t1 - t0))  # Poisson: P(a burst starts in the step)
    heard, outlier, pending = (np.zeros((e, s, m), bool) for _ in range(3))
    log_send, log_reception, log_range = (np.full((e, s, m), np.nan) for _ in range(3))
    measured, depth_difference = np.ones((e, s, m)), np.zeros((e, s, m))
    heard_sigma, heard_travelled = np.zeros((e, s, m)), np.zeros((e, s, m))
    heard_anchor, offset = np.zeros((e, s, m, 2)), np.zeros((e, s, m, 2))
    constants = _Constants(
        t0, t1, config.sound_speed, config.range_sigma, config.range_resolution, config.max_range, config.loss_near,
        config.loss_far, config.multipath_rate, config.multipath_bias, burst_start, config.burst_duration,
    )  # fmt: skip
    _deliver(
        (
            state.send_time,
            state.source,
            state.source_depth,
            state.anchor,
            state.anchor_depth,
            state.anchor_sigma,
            state.anchor_travelled,
        ),
        state.pending,
        new_pings,
        (receivers.track.times, receivers.track.positions, receivers.depth, receivers.measured_depth),
        receivers.dr_displacement,
        (noise.burst, noise.range, noise.channel),
        state.assumed_sound_speed,
        constants,
        burst,
        (heard, outlier, pending, log_send, log_reception, log_range, measured, heard_anchor, depth_difference, offset),
        (heard_sigma, heard_travelled),
    )
    fraction = np.where(heard, (log_reception - t0) / (t1 - t0), 1.0)
    rows = e * s
    ranges = Ranges(
        range=measured.reshape(rows, m),
        sigma=believed_range_sigma(measured, config).reshape(rows, m),
        anchor=heard_anchor.reshape(rows, m, 2),
        depth_difference=depth_difference.reshape(rows, m),
        offset=offset.reshape(rows, m, 2),
        mask=heard.reshape(rows, m),
        fraction=np.clip(fraction, 0.0, 1.0).reshape(rows, m),
        travelled=heard_travelled.reshape(rows, m),
    )
    log = PingLog(log_send, log_reception, log_range, heard, outlier, np.where(heard, heard_sigma, 0.0))
    next_state = ChannelState(
        send_time=np.where(sent, send_time, state.send_time),
        source=np.where(sent[:, None], source, state.source),
        source_depth=np.where(sent, source_depth, state.source_depth),
        anchor=np.where(sent[:, None], anchor, state.anchor),
        anchor_depth=np.where(sent, anchor_depth, state.anchor_depth),
        anchor_sigma=np.where(sent, anchor_sigma, state.anchor_sigma),
        anchor_travelled=np.where(sent, anchor_travelled, state.anchor_travelled),
        pending=pending,
        burst=burst,
        assumed_sound_speed=state.assumed_sound_speed,
    )
    return next_state, ranges, log


class _Constants(NamedTuple):
    """The step's times and the configuration's numbers that :func:`_deliver` needs."""

    t0: float
    t1: float
    sound_speed: float
    range_sigma: float
    resolution: float
    max_range: float
    loss_near: float
    loss_far: float
    multipath_rate: float
    multipath_bias: float
    burst_start: float  #: probability that a burst starts in the step
    burst_duration: float


@njit(cache=True)
def _deliver(
    old, old_pending, new, receivers, dr_displacement, noise, assumed_sound_speed, const, burst, out, out_broadcast
):
    """The kernel of :func:`channel_step`: fills the ``(E, S, M)`` arrays of ``out`` and starts
    interference bursts in ``burst``. ``old`` and ``new`` are the older and this step's pings as
    in :class:`ChannelState` (``new``'s times and flags ``(M,)``); master ``m``'s older ping
    draws noise column ``m``, its ping of this step column ``M + m``; ``const``: :class:`_Constants`.
    ``out_broadcast``: the navigation sigma and the distance travelled broadcast with each heard ping."""
    old_send, old_source, old_depth, old_anchor, old_anchor_depth, old_sigma, old_travelled = old
    send_time, sent, source, source_depth, anchor, anchor_depth, anchor_sigma, anchor_travelled = new
    out_sigma, out_travelled = out_broadcast
    times, track, receiver_depth, measured_depth = receivers
    burst_uniform, normal, uniform = noise
    heard, outlier, pending, log_send, log_reception, log_range, measured, heard_anchor, depth_difference, offset = out
    t0, t1 = const.t0, const.t1
    n_envs, n_slaves, n_masters = old_pending.shape
    for e in range(n_envs):
        for i in range(n_slaves):
            # a slave not in a burst starts one (Poisson, rate burst_rate) at a uniform time of the step
            if burst[e, i, 1] <= t0 and burst_uniform[e, 0, i] < const.burst_start:
                burst[e, i, 0] = t0 + burst_uniform[e, 1, i] * (t1 - t0)
                burst[e, i, 1] = burst[e, i, 0] + const.burst_duration
            for m in range(n_masters):
                at = times, track, e, i, receiver_depth[e, i], const.sound_speed  # the receiver
                t_new, d_new = _arrival(sent[m], send_time[m], source, source_depth, m, at)
                new_arrives = t_new <= t1
                t_old, d_old = np.inf, 0.0
                if not new_arrives:  # the older ping still counts until the newer one arrives
                    t_old, d_old = _arrival(old_pending[e, i, m], old_send[e, m], old_source, old_depth, m, at)
                old_arrives = t_old <= t1
                pending[e, i, m] = (not new_arrives) if sent[m] else (old_pending[e, i, m] and not old_arrives)
                if new_arrives:
                    c, t_send, t_rx, distance = n_masters + m, send_time[m], t_new, d_new
                    where_x, where_y, where_depth = anchor[e, m, 0], anchor[e, m, 1], anchor_depth[e, m]
                    where_sigma, where_travelled = anchor_sigma[e, m], anchor_travelled[e, m]
                elif old_arrives:
                    c, t_send, t_rx, distance = m, old_send[e, m], t_old, d_old
                    where_x, where_y, where_depth = old_anchor[e, m, 0], old_anchor[e, m, 1], old_anchor_depth[e, m]
                    where_sigma, where_travelled = old_sigma[e, m], old_travelled[e, m]
                else:
                    continue
                log_send[e, i, m], log_reception[e, i, m], log_range[e, i, m] = t_send, t_rx, distance
                travel = assumed_sound_speed[e] * (t_rx - t_send)
                jammed = burst[e, i, 0] <= t_rx and t_rx < burst[e, i, 1]
                r, multipath = _measured_range(travel, jammed, normal[e, i, c], uniform[e, 1:, i, c], const)
                loss = packet_loss(distance, const.max_range, const.loss_near, const.loss_far)
                if distance <= const.max_range and uniform[e, 0, i, c] >= loss and r > 0:
                    heard[e, i, m], outlier[e, i, m] = True, multipath or jammed
                    measured[e, i, m], depth_difference[e, i, m] = r, measured_depth[e, i] - where_depth
                    heard_anchor[e, i, m, 0], heard_anchor[e, i, m, 1] = where_x, where_y
                    out_sigma[e, i, m], out_travelled[e, i, m] = where_sigma, where_travelled
                    offset[e, i, m, 0], offset[e, i, m, 1] = _dead_reckoned_offset(t_rx, times, dr_displacement, e, i)


@njit(cache=True)
def _measured_range(travel, jammed, normal, u, const):
    """Eq. (4) with the channel's errors: ``travel`` (m, the travel time times the assumed sound
    speed) plus Gaussian noise and, with probability ``multipath_rate``, a positive multipath bias; during
    an interference burst (``jammed``) a false early detection, a uniform fraction of it; then
    quantized. ``u``: three uniforms (multipath, its size, the fraction). Returns the range and
    whether it was multipath."""
    multipath = u[0] < const.multipath_rate
    r = travel + const.range_sigma * normal + multipath * const.multipath_bias * (0.5 + u[1])
    if jammed:
        r = travel * u[2]
    if const.resolution > 0:
        r = np.round(r / const.resolution) * const.resolution
    return r, multipath


@njit(cache=True)
def _arrival(waiting, t_send, source, source_depth, m, at):
    """Reception time (s; ``inf`` if the ping is not ``waiting``) and slant distance (m) of master
    ``m``'s ping sent at ``t_send`` from ``source[e, m]`` to receiver
    ``at = (times, track, e, i, depth, sound speed)``."""
    if not waiting:
        return np.inf, 0.0
    times, track, e, i, depth, sound_speed = at
    return _light_time(
        t_send, source[e, m, 0], source[e, m, 1], depth - source_depth[e, m], times, track, e, i, sound_speed
    )


@njit(cache=True)
def _substep(t, times):
    """Index of the sub-step holding ``t`` (the first or last one outside the step)."""
    k = np.floor((t - times[0]) / (times[1] - times[0]))
    return int(min(max(k, 0.0), len(times) - 2.0))


@njit(cache=True)
def _position_at(t, times, track, e, v):
    """``(x, y)`` m at ``t`` on vehicle ``v``'s piecewise-linear track ``track[e, :, v] (K + 1, 2)``
    (extrapolated outside the step; arrays and indices rather than views, which cost reference counting)."""
    k = _substep(t, times)
    w = (t - times[k]) / (times[1] - times[0])
    x0, y0 = track[e, k, v, 0], track[e, k, v, 1]
    return x0 + w * (track[e, k + 1, v, 0] - x0), y0 + w * (track[e, k + 1, v, 1] - y0)


@njit(cache=True)
def _light_time(t_send, source_x, source_y, depth_difference, times, track, e, i, sound_speed):
    """Reception time (s) and slant distance (m) of a ping sent at ``t_send`` from
    ``(source_x, source_y)`` to receiver ``i`` on the piecewise-linear ``track[e, :, i]`` at ``times``.

    Solves ``t - t_send = |p(t) - source| / c`` (the slave moves while the ping flies) by
    fixed-point iteration, a contraction with factor ``v / c``; ``p`` is extrapolated outside the step.
    """
    t, distance = t_send, 0.0
    for _ in range(LIGHT_TIME_ITERATIONS):
        x, y = _position_at(t, times, track, e, i)
        dx, dy = x - source_x, y - source_y
        distance = np.sqrt(dx**2 + dy**2 + depth_difference**2)
        t = t_send + distance / sound_speed
    return t, distance


@njit(cache=True)
def _dead_reckoned_offset(t, times, displacement, e, i):
    """``(x, y)`` m, slave ``i``'s dead-reckoning displacement from ``t`` to the step's end, from
    the sub-steps' displacements ``displacement[e, :, i] (K, 2)`` (constant velocity within each)."""
    k = _substep(t, times)
    fraction = (times[k + 1] - t) / (times[1] - times[0])
    x, y = fraction * displacement[e, k, i, 0], fraction * displacement[e, k, i, 1]
    for j in range(k + 1, displacement.shape[1]):
        x, y = x + displacement[e, j, i, 0], y + displacement[e, j, i, 1]
    return x, y
