"""The batched simulation core: actions -> true motion -> sensors -> acoustic channel.

One :class:`Simulator` holds ``E`` envs of ``M`` masters and ``S`` slaves each, as one vehicle
array per env (masters first), with the env axis first everywhere: a single env is ``E = 1``.
The envs run in lockstep (episodes only end by truncation, so they all end together); each has
its own generator, so env ``e`` of a batch is the episode a single env with its seed would run.
Observations, estimators and rewards are built on its :class:`StepResult`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from coop_auv_env import acoustic, sensors
from coop_auv_env.config import EnvConfig
from coop_auv_env.noise import StepNoise
from coop_auv_env.world import KinematicLimits, MissionPaths, VehicleState, fly
from estimators import BiasModel, Motion, Ranges
from estimators.biases import PARAMETERS

MASTER_SPACING = 100.0  # m, between masters at the start


@dataclass(frozen=True)
class SimState:
    """Everything true about an episode (for ``state()``; observations must not use it).

    Attributes:
        steps: decision steps taken (the same in every env). time: s.
        vehicles: ``(E, M + S)`` vehicles, masters first (see :attr:`masters`, :attr:`slaves`).
        segment: ``(E, S)`` current mission segment. laps: ``(E, S)`` completed mission laps.
        nav_error: ``(E, M, 2)`` m, master navigation estimate minus truth.
        odometer: ``(E, M)`` m, distance each master has travelled (it knows this: its INS
            uncertainty grows with it).
        biases: per-episode sensor errors.
        channel: pings in flight, bursts, assumed sound speed.
    """

    steps: int
    time: float
    vehicles: VehicleState
    segment: np.ndarray
    laps: np.ndarray
    nav_error: np.ndarray
    odometer: np.ndarray
    biases: sensors.SensorBiases
    channel: acoustic.ChannelState

    @property
    def n_masters(self) -> int:
        return self.nav_error.shape[1]

    @property
    def masters(self) -> VehicleState:
        return self.vehicles.select(slice(None, self.n_masters))

    @property
    def slaves(self) -> VehicleState:
        return self.vehicles.select(slice(self.n_masters, None))


@dataclass(frozen=True)
class StepResult:
    """Outcome of one decision step (``E`` envs, ``S`` slaves, ``M`` masters, ``K`` sub-steps).

    Attributes:
        time: s at the step's end (the estimation node).
        slave_motion: ``Motion`` of ``E * S`` rows (env-major: row ``e * S + i`` is slave ``i`` of
            env ``e``), dead-reckoned from the measured DVL and compass.
        ranges: ``Ranges`` ``(E * S, M)`` heard in the step, rows as ``slave_motion``'s.
        ping_log: reception events ``(E, S, M)`` (send/reception times, true ranges, outliers).
        pings: ``(send_time (E, M) s, source (E, M, 2) m, valid (E, M))``, each master's latest
            ping for rendering its wavefront ``sound_speed * (t - send_time)``.
        slaves, masters: true vehicle states ``(E, S)``, ``(E, M)`` at the step's end.
        master_nav: ``(E, M, 2)`` m, the masters' navigation estimate at the step's end.
        master_measured_depth: ``(E, M)`` m.
        slave_speed, slave_heading, slave_depth: ``(E, S)`` measured DVL speed (m/s), compass
            heading (rad) of the last sub-step and depth (m).
        mission_progress: ``(E, S)`` m along each slave's mission path.
        track_times: ``(K + 1,)`` s. slave_track: ``(E, K + 1, S, 2)`` m. master_track: ``(E, K + 1, M, 2)`` m.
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
    """Masters and slaves of ``n_envs`` envs; same generator seed -> same episode, bit for bit.

    Parameters:
        config: the environment configuration (shared by the envs).
        n_envs: ``E``, the number of envs stepped together.

    Attributes:
        state: :class:`SimState`, the truth (``None`` before :meth:`reset`).
        paths: the slaves' mission paths.
    """

    def __init__(self, config: EnvConfig, n_envs: int = 1) -> None:
        if n_envs < 1:
            raise ValueError(f"n_envs: must be >= 1, got {n_envs}")
        self.config, self.n_envs = config, n_envs
        self.n_masters, self.n_slaves = config.n_masters, config.n_slaves
        self.substeps = config.substeps
        self.dt = config.decision_interval / self.substeps
        self.paths = MissionPaths.from_config(config)
        self.limits = KinematicLimits.stack([(config.master, self.n_masters), (config.slave, self.n_slaves)], self.dt)
        self.current = np.asarray(config.current, dtype=float)
        self.state: SimState | None = None

    def initial_vehicles(self) -> VehicleState:
        """Slaves at their missions' starts heading along them; masters abreast at ``master_start``
        (the same in every env)."""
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
        s, e = self.n_slaves, self.n_envs

        def tile_envs(masters: np.ndarray, slaves: np.ndarray) -> np.ndarray:
            return np.repeat(np.concatenate([masters, slaves])[None], e, axis=0)

        return VehicleState(
            position=tile_envs(masters, slave_pos),
            heading=tile_envs(np.full(m, heading), slave_heading),
            speed=tile_envs(np.full(m, master_speed), np.full(s, mission.cruise_speed)),
            depth=tile_envs(np.full(m, mission.master_depth), np.full(s, mission.slave_depth)),
        )

    def reset(self, rngs: list[np.random.Generator]) -> None:
        """Start an episode in every env: vehicles at their starts, per-episode biases and sound
        speed drawn from each env's generator (``rngs``, one per env)."""
        if len(rngs) != self.n_envs:
            raise ValueError(f"rngs: expected one generator per env ({self.n_envs}), got {len(rngs)}")
        cfg, e = self.config, self.n_envs
        self.state = SimState(
            steps=0,
            time=0.0,
            vehicles=self.initial_vehicles(),
            segment=np.zeros((e, self.n_slaves), dtype=int),
            laps=np.zeros((e, self.n_slaves), dtype=int),
            nav_error=np.zeros((e, self.n_masters, 2)),
            odometer=np.zeros((e, self.n_masters)),
            biases=sensors.SensorBiases.draw(cfg.sensors, self.n_slaves, self.n_masters, rngs),
            channel=acoustic.ChannelState.initial(cfg.acoustic, self.n_slaves, self.n_masters, rngs),
        )

    def true_parameters(self) -> np.ndarray:
        """``(E, S, 3)`` the bias parameters, in :data:`estimators.biases.PARAMETERS` order, that
        undo this episode's compass bias, DVL scale error and sound-speed error
        (:meth:`estimators.BiasModel.true_values`): what the slaves' EKF and MHE estimate."""
        biases, channel = self.state.biases, self.state.channel
        range_scale = channel.assumed_sound_speed / self.config.acoustic.sound_speed - 1.0
        truth = BiasModel.true_values(
            biases.heading, biases.dvl_scale, np.broadcast_to(range_scale[:, None], biases.heading.shape)
        )
        return np.stack([truth[name] for name in PARAMETERS], -1)

    def commands(self, master_actions: np.ndarray, slave_actions: np.ndarray) -> tuple[np.ndarray, ...]:
        """Actions in ``[-1, 1]^2`` -> speed commands ``(E, V)``, master turn rates ``(E, M)``, slave
        offsets ``(E, S)``.

        Master: ``(speed, turn rate)`` mapped linearly onto its limits. Slave: ``(cross-track
        offset, speed change)`` scaled by ``max_cross_track_offset`` and ``max_speed_change``
        around its mission (zero: follow the mission at cruise speed).
        """
        e = self.n_envs
        master = np.clip(np.asarray(master_actions, dtype=float).reshape(e, self.n_masters, 2), -1.0, 1.0)
        slave = np.clip(np.asarray(slave_actions, dtype=float).reshape(e, self.n_slaves, 2), -1.0, 1.0)
        cfg, mission = self.config, self.config.mission
        lo, hi = cfg.master.min_speed, cfg.master.max_speed
        master_speed = lo + 0.5 * (master[..., 0] + 1.0) * (hi - lo)
        speed = np.concatenate([master_speed, mission.cruise_speed + mission.max_speed_change * slave[..., 1]], 1)
        return speed, master[..., 1] * cfg.master.max_turn_rate, mission.max_cross_track_offset * slave[..., 0]

    def step(
        self, master_actions: np.ndarray, slave_actions: np.ndarray, rngs: list[np.random.Generator]
    ) -> StepResult:
        """Advance every env one decision step: ``substeps`` Euler sub-steps of eq. (1), sensors,
        channel. Actions are ``(E, M, 2)`` and ``(E, S, 2)``; ``rngs`` one generator per env."""
        if self.state is None:
            raise RuntimeError("Simulator.step called before reset")
        cfg, state, m, k_sub, dt = self.config, self.state, self.n_masters, self.substeps, self.dt
        speed_command, master_turn, offset = self.commands(master_actions, slave_actions)
        noise = StepNoise.draw(rngs, k_sub, self.n_slaves, m)
        t0 = state.steps * cfg.decision_interval
        t1 = (state.steps + 1) * cfg.decision_interval
        times = t0 + dt * np.arange(k_sub + 1)

        flight = fly(
            state.vehicles, state.segment, state.laps, (speed_command, master_turn, offset),
            self.limits, self.paths, cfg.mission, self.current, dt, k_sub,
        )  # fmt: skip
        vehicles, positions, headings, speeds = flight.end, flight.positions, flight.headings, flight.speeds
        segment, laps, along = flight.segment, flight.laps, flight.along

        sensor_cfg = cfg.sensors
        measured_speed = sensors.measure_speed(speeds[..., m:], state.biases, sensor_cfg, noise.speed)
        measured_heading = sensors.measure_heading(headings[..., m:], state.biases, sensor_cfg, noise.heading)
        motion, displacement = sensors.dead_reckoning(measured_speed, measured_heading, dt, sensor_cfg)
        slave_depth = sensors.measure_depth(vehicles.depth[:, m:], sensor_cfg, noise.slave_depth)
        master_depth = sensors.measure_depth(vehicles.depth[:, :m], sensor_cfg, noise.master_depth)

        master_positions = positions[:, :, :m]
        step_length = np.linalg.norm(np.diff(master_positions, axis=1), axis=-1)
        nav_error = sensors.navigation_error(state.nav_error, step_length, state.biases.master_drift)
        send_time, sent = acoustic.send_times(t0, t1, m, cfg.acoustic.slot_duration)
        at_send = np.where(sent, send_time, t0)
        source = acoustic.Track(times, master_positions).at(at_send)
        anchor = source + acoustic.Track(times, nav_error).at(at_send)
        odometer = state.odometer[:, None] + np.cumsum(
            np.concatenate([np.zeros_like(step_length[:, :1]), step_length], 1), axis=1
        )  # (E, K + 1, M) at the sub-step boundaries
        travelled = acoustic.Track(times, np.stack([odometer, np.zeros_like(odometer)], -1)).at(at_send)[..., 0]
        anchor_sigma = sensors.navigation_sigma(travelled, sensor_cfg)
        receivers = acoustic.ReceiverData(
            acoustic.Track(times, positions[:, :, m:]), vehicles.depth[:, m:], slave_depth, displacement
        )
        channel, ranges, log = acoustic.channel_step(
            state.channel,
            cfg.acoustic,
            t0,
            t1,
            (send_time, sent, source, vehicles.depth[:, :m], anchor, master_depth, anchor_sigma, travelled),
            receivers,
            noise,
        )

        final_nav_error = nav_error[:, -1]
        self.state = SimState(
            state.steps + 1, t1, vehicles, segment, laps, final_nav_error, odometer[:, -1], state.biases, channel
        )
        return StepResult(
            time=t1,
            slave_motion=motion,
            ranges=ranges,
            ping_log=log,
            pings=(channel.send_time, channel.source, np.isfinite(channel.send_time)),
            slaves=self.state.slaves,
            masters=self.state.masters,
            master_nav=vehicles.position[:, :m] + final_nav_error,
            master_measured_depth=master_depth,
            slave_speed=measured_speed[:, -1],
            slave_heading=measured_heading[:, -1],
            slave_depth=slave_depth,
            mission_progress=self.paths.progress(segment, laps, along),
            track_times=times,
            slave_track=positions[:, :, m:],
            master_track=master_positions,
        )
