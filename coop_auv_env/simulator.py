"""The batched simulation core: actions -> true motion -> sensors -> acoustic channel.

One :class:`Simulator` holds ``M`` masters and ``S`` slaves of one env as one vehicle array
(masters first). Observations, estimators and rewards are built on its :class:`StepResult`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from coop_auv_env import acoustic, sensors
from coop_auv_env.config import EnvConfig
from coop_auv_env.world import (
    KinematicLimits,
    MissionPaths,
    VehicleState,
    integrate,
    line_of_sight_turn_rate,
)
from estimators import Motion, Ranges

MASTER_SPACING = 100.0  # m, between masters at the start


@dataclass(frozen=True)
class SimState:
    """Everything true about an episode (for ``state()``; observations must not use it).

    Attributes:
        steps: decision steps taken. time: s.
        vehicles: ``M + S`` vehicles, masters first (see :attr:`masters`, :attr:`slaves`).
        segment: ``(S,)`` current mission segment. laps: ``(S,)`` completed mission laps.
        nav_error: ``(M, 2)`` m, master navigation estimate minus truth.
        biases: per-episode sensor errors.
        channel: pings in flight, bursts, assumed sound speed.
    """

    steps: int
    time: float
    vehicles: VehicleState
    segment: np.ndarray
    laps: np.ndarray
    nav_error: np.ndarray
    biases: sensors.SensorBiases
    channel: acoustic.ChannelState

    @property
    def n_masters(self) -> int:
        return self.nav_error.shape[0]

    @property
    def masters(self) -> VehicleState:
        return self.vehicles.select(slice(None, self.n_masters))

    @property
    def slaves(self) -> VehicleState:
        return self.vehicles.select(slice(self.n_masters, None))


@dataclass(frozen=True)
class StepResult:
    """Outcome of one decision step (``S`` slaves, ``M`` masters, ``K`` sub-steps).

    Attributes:
        time: s at the step's end (the estimation node).
        slave_motion: ``Motion`` ``(S)``, dead-reckoned from the measured DVL and compass.
        ranges: ``Ranges`` ``(S, M)`` heard in the step.
        ping_log: reception events (send/reception times, true ranges, outliers).
        pings: ``(send_time (M,) s, source (M, 2) m, valid (M,))``, each master's latest ping for
            rendering its wavefront ``sound_speed * (t - send_time)``.
        slaves, masters: true vehicle states at the step's end.
        master_nav: ``(M, 2)`` m, the masters' navigation estimate at the step's end.
        master_measured_depth: ``(M,)`` m.
        slave_speed, slave_heading, slave_depth: ``(S,)`` measured DVL speed (m/s), compass heading
            (rad) of the last sub-step and depth (m).
        mission_progress: ``(S,)`` m along each slave's mission path.
        track_times: ``(K + 1,)`` s. slave_track: ``(K + 1, S, 2)`` m. master_track: ``(K + 1, M, 2)`` m.
    """

    time: float
    slave_motion: Motion
    ranges: Ranges
    ping_log: acoustic.PingLog
    pings: tuple[np.ndarray, np.ndarray, np.ndarray]
    slaves: VehicleState
    masters: VehicleState
    master_nav: np.ndarray
    master_measured_depth: np.ndarray
    slave_speed: np.ndarray
    slave_heading: np.ndarray
    slave_depth: np.ndarray
    mission_progress: np.ndarray
    track_times: np.ndarray
    slave_track: np.ndarray
    master_track: np.ndarray


class Simulator:
    """Masters and slaves of one env; same generator seed -> same episode, bit for bit.

    Parameters:
        config: the environment configuration.

    Attributes:
        state: :class:`SimState`, the truth (``None`` before :meth:`reset`).
        paths: the slaves' mission paths.
    """

    def __init__(self, config: EnvConfig) -> None:
        self.config = config
        self.n_masters, self.n_slaves = config.n_masters, config.n_slaves
        self.substeps = config.substeps
        self.dt = config.decision_interval / self.substeps
        self.paths = MissionPaths.from_config(config)
        self.limits = KinematicLimits.stack([(config.master, self.n_masters), (config.slave, self.n_slaves)], self.dt)
        self.current = np.asarray(config.current, dtype=float)
        self.state: SimState | None = None

    def initial_vehicles(self) -> VehicleState:
        """Slaves at their missions' starts heading along them; masters abreast at ``master_start``."""
        mission, m = self.config.mission, self.n_masters
        slave_pos = self.paths.start[:, 0]
        slave_heading = self.paths.angle[:, 0]
        start = np.mean(slave_pos, 0) if mission.master_start is None else np.asarray(mission.master_start)
        heading = mission.master_start_heading
        if heading is None:
            heading = np.arctan2(np.sin(slave_heading).mean(), np.cos(slave_heading).mean())
        master_speed = 0.5 * (self.config.master.min_speed + self.config.master.max_speed)
        # several masters start abreast, MASTER_SPACING apart across their heading
        across = (np.arange(m) - (m - 1) / 2) * MASTER_SPACING
        masters = np.asarray(start) + across[:, None] * np.array([-np.sin(heading), np.cos(heading)])
        return VehicleState(
            position=np.concatenate([masters, slave_pos]),
            heading=np.concatenate([np.full(m, heading), slave_heading]),
            speed=np.concatenate([np.full(m, master_speed), np.full(self.n_slaves, mission.cruise_speed)]),
            depth=np.concatenate([np.full(m, mission.master_depth), np.full(self.n_slaves, mission.slave_depth)]),
        )

    def reset(self, rng: np.random.Generator) -> None:
        """Start an episode: vehicles at their starts, per-episode biases and sound speed drawn."""
        cfg = self.config
        self.state = SimState(
            steps=0,
            time=0.0,
            vehicles=self.initial_vehicles(),
            segment=np.zeros(self.n_slaves, dtype=int),
            laps=np.zeros(self.n_slaves, dtype=int),
            nav_error=np.zeros((self.n_masters, 2)),
            biases=sensors.SensorBiases.draw(cfg.sensors, self.n_slaves, self.n_masters, rng),
            channel=acoustic.ChannelState.initial(cfg.acoustic, self.n_slaves, self.n_masters, rng),
        )

    def commands(self, master_actions: np.ndarray, slave_actions: np.ndarray) -> tuple[np.ndarray, ...]:
        """Actions in ``[-1, 1]^2`` -> speed commands ``(V,)``, master turn rates ``(M,)``, slave offsets ``(S,)``.

        Master: ``(speed, turn rate)`` mapped linearly onto its limits. Slave: ``(cross-track
        offset, speed change)`` scaled by ``max_cross_track_offset`` and ``max_speed_change``
        around its mission (zero: follow the mission at cruise speed).
        """
        master = np.clip(np.asarray(master_actions, dtype=float).reshape(self.n_masters, 2), -1.0, 1.0)
        slave = np.clip(np.asarray(slave_actions, dtype=float).reshape(self.n_slaves, 2), -1.0, 1.0)
        cfg, mission = self.config, self.config.mission
        lo, hi = cfg.master.min_speed, cfg.master.max_speed
        speed = np.concatenate(
            [lo + 0.5 * (master[:, 0] + 1.0) * (hi - lo), mission.cruise_speed + mission.max_speed_change * slave[:, 1]]
        )
        return speed, master[:, 1] * cfg.master.max_turn_rate, mission.max_cross_track_offset * slave[:, 0]

    def step(self, master_actions: np.ndarray, slave_actions: np.ndarray, rng: np.random.Generator) -> StepResult:
        """Advance one decision step: ``substeps`` Euler sub-steps of eq. (1), sensors, channel."""
        if self.state is None:
            raise RuntimeError("Simulator.step called before reset")
        cfg, state, m, k_sub, dt = self.config, self.state, self.n_masters, self.substeps, self.dt
        speed_command, master_turn, offset = self.commands(master_actions, slave_actions)
        t0 = state.steps * cfg.decision_interval
        t1 = (state.steps + 1) * cfg.decision_interval
        times = t0 + dt * np.arange(k_sub + 1)

        vehicles, segment, laps = state.vehicles, state.segment, state.laps
        positions = np.empty((k_sub + 1, m + self.n_slaves, 2))
        headings = np.empty((k_sub, m + self.n_slaves))
        speeds = np.empty_like(headings)
        turn = np.empty(m + self.n_slaves)
        turn[:m] = master_turn
        positions[0] = vehicles.position
        for k in range(k_sub):
            headings[k], speeds[k] = vehicles.heading, vehicles.speed
            segment, laps, _, cross = self.paths.track(segment, laps, vehicles.position[m:])
            turn[m:] = line_of_sight_turn_rate(
                self.paths, segment, cross, vehicles.heading[m:], offset, cfg.mission, dt
            )
            vehicles = integrate(vehicles, speed_command, turn, self.limits, self.current, dt)
            positions[k + 1] = vehicles.position
        segment, laps, along, _ = self.paths.track(segment, laps, vehicles.position[m:])

        sensor_cfg = cfg.sensors
        measured_speed = sensors.measure_speed(speeds[:, m:], state.biases, sensor_cfg, rng)
        measured_heading = sensors.measure_heading(headings[:, m:], state.biases, sensor_cfg, rng)
        motion, displacement = sensors.dead_reckoning(measured_speed, measured_heading, dt, sensor_cfg)
        slave_depth = sensors.measure_depth(vehicles.depth[m:], sensor_cfg, rng)
        master_depth = sensors.measure_depth(vehicles.depth[:m], sensor_cfg, rng)

        master_positions = positions[:, :m]
        step_length = np.linalg.norm(np.diff(master_positions, axis=0), axis=-1)
        nav_error = sensors.navigation_error(state.nav_error, step_length, state.biases.master_drift)
        send_time, sent = acoustic.send_times(t0, t1, m, cfg.acoustic.slot_duration)
        at_send = np.where(sent, send_time, t0)[:, None]
        source = acoustic.Track(times, master_positions).at(at_send)[:, 0]
        anchor = source + acoustic.Track(times, nav_error).at(at_send)[:, 0]
        receivers = acoustic.ReceiverData(
            acoustic.Track(times, positions[:, m:]), vehicles.depth[m:], slave_depth, displacement
        )
        channel, ranges, log = acoustic.channel_step(
            state.channel,
            cfg.acoustic,
            t0,
            t1,
            (send_time, sent, source, vehicles.depth[:m], anchor, master_depth),
            receivers,
            rng,
        )

        self.state = SimState(state.steps + 1, t1, vehicles, segment, laps, nav_error[-1], state.biases, channel)
        return StepResult(
            time=t1,
            slave_motion=motion,
            ranges=ranges,
            ping_log=log,
            pings=(channel.send_time, channel.source, np.isfinite(channel.send_time)),
            slaves=self.state.slaves,
            masters=self.state.masters,
            master_nav=vehicles.position[:m] + nav_error[-1],
            master_measured_depth=master_depth,
            slave_speed=measured_speed[-1],
            slave_heading=measured_heading[-1],
            slave_depth=slave_depth,
            mission_progress=self.paths.progress(segment, laps, along),
            track_times=times,
            slave_track=positions[:, m:],
            master_track=master_positions,
        )
