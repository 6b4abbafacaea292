"""Typed, frozen configuration of the environment, in SI units (m, s, rad, m/s, rad/s).

Knots and degrees appear only in the preset builders below, converted once. Build a configuration
with :func:`make_config`, which takes flat keyword overrides; the dataclass defaults are the
``"realistic"`` preset (values from the AUV navigation literature).
"""

from __future__ import annotations

import math
import numbers
import reprlib
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from estimators import BACKENDS
from estimators.ekf import RANGE_MODELS

KNOT = 1852.0 / 3600.0  #: m/s
DEG = math.pi / 180.0  #: rad

PRESETS = ("paper", "realistic")
PATTERNS = ("lawnmower", "curved")


def knob(default: Any, lo: float | None = None, hi: float | None = None, *, open_lo: bool = False, **meta: Any):
    """A dataclass field whose number must lie in ``[lo, hi]`` (``(lo, hi]`` with ``open_lo``).

    A bound ``None`` is open and the number finite on that side; ``hi=math.inf`` allows ``inf``.
    Other metadata: ``choices`` (allowed values), ``integer``, ``optional`` (``None`` allowed),
    ``pair`` (a 2-tuple of finite numbers), ``boolean``.
    """
    return field(default=default, metadata={"lo": lo, "hi": hi, "open_lo": open_lo, **meta})


def check_value(name: str, value: Any, meta: dict) -> Any:
    """``value`` normalized (float, int, tuple) if ``meta`` allows it; raise ``ValueError`` naming ``name``."""
    if value is None:
        if meta.get("optional"):
            return None
        raise ValueError(f"{name}: must not be None")
    if "choices" in meta:
        matches = [c for c in meta["choices"] if isinstance(value, type(c)) and value == c]
        if not matches:
            raise ValueError(f"{name}: must be one of {meta['choices']}, got {value!r}")
        return matches[0]
    if meta.get("boolean"):
        if not isinstance(value, bool | np.bool_):
            raise ValueError(f"{name}: must be True or False, got {value!r}")
        return bool(value)
    if meta.get("pair"):
        pair = finite_numbers(name, value, "a pair of finite numbers")
        if len(pair) != 2:
            raise ValueError(f"{name}: must be a pair of finite numbers, got {value!r}")
        return pair
    if "parse" in meta:
        return meta["parse"](name, value)
    return check_number(name, value, meta)


def interval(meta: dict) -> str:
    """The allowed range of a numeric :func:`knob`, e.g. ``"an integer in [1, 256]"``, ``"a number in (0.0, inf]"``."""
    lo, hi = meta.get("lo"), meta.get("hi")
    left = "(-inf" if lo is None else f"{'(' if meta.get('open_lo') else '['}{lo}"
    right = "inf)" if hi is None else f"{hi}]"
    kind = "an integer" if meta.get("integer") else "a number"
    return f"{kind} in {left}, {right}" + (" or None" if meta.get("optional") else "")


def check_number(name: str, value: Any, meta: dict) -> int | float:
    """``value`` as the int or float a numeric :func:`knob` allows; ``ValueError`` naming ``name`` and the range."""
    error = ValueError(f"{name}: must be {interval(meta)}, got {reprlib.repr(value)}")
    if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Real):  # numpy scalars too
        raise error
    try:
        number = float(value)
    except OverflowError:  # an int beyond float's range
        raise error from None
    if meta.get("integer") and not number.is_integer():  # NaN and inf included
        raise error
    lo, hi = meta.get("lo"), meta.get("hi")
    above_lo = (number > lo if meta.get("open_lo") else number >= lo) if lo is not None else number > -math.inf
    below_hi = number <= hi if hi is not None else number < math.inf
    if not (above_lo and below_hi):  # NaN fails both
        raise error
    return int(value) if meta.get("integer") else number


def finite_numbers(name: str, value: Any, what: str) -> tuple[float, ...]:
    """``value`` as a tuple of finite floats; ``ValueError`` naming ``name`` and ``what`` it must be otherwise."""
    try:
        numbers = tuple(float(v) for v in value)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"{name}: must be {what}, got {reprlib.repr(value)}") from None
    if not all(math.isfinite(v) for v in numbers):
        raise ValueError(f"{name}: must be {what}, got {reprlib.repr(value)}")
    return numbers


def parse_area(name: str, value: Any) -> tuple[float, float, float, float]:
    area = finite_numbers(name, value, "finite (x_min, x_max, y_min, y_max) in m")
    if len(area) != 4 or not (area[0] < area[1] and area[2] < area[3]):
        raise ValueError(f"{name}: must be finite (x_min, x_max, y_min, y_max) with min < max, got {value!r}")
    return area


def parse_waypoints(name: str, value: Any) -> tuple[tuple[tuple[float, float], ...], ...]:
    """One closed polyline per slave: at least 2 finite ``(x, y)`` vertices, consecutive ones distinct."""
    try:
        paths = tuple(tuple((float(x), float(y)) for x, y in path) for path in value)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"{name}: must be one sequence of (x, y) m per slave, got {value!r}") from None
    for path in paths:
        closed = path + path[:1]
        if len(path) < 2 or not all(math.isfinite(c) for p in path for c in p):
            raise ValueError(f"{name}: every path needs >= 2 finite (x, y) vertices")
        if any(a == b for a, b in zip(closed, closed[1:])):
            raise ValueError(f"{name}: consecutive vertices (cyclically) must differ")
    return paths


class Section:
    """Validates every field of a config dataclass against its :func:`knob` metadata."""

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(self, f.name, check_value(f.name, getattr(self, f.name), f.metadata))


@dataclass(frozen=True)
class VehicleLimits(Section):
    """Kinematic limits of one vehicle class (eq. 1 with bounded inputs)."""

    min_speed: float = knob(0.5, 0.0, 10.0)  #: m/s through water
    max_speed: float = knob(2.5, 0.0, 10.0, open_lo=True)  #: m/s
    max_turn_rate: float = knob(6.0 * DEG, 0.0, math.pi, open_lo=True)  #: rad/s
    speed_time_constant: float = knob(10.0, 0.0, 1e4)  #: s, first-order speed response (0: instant)


@dataclass(frozen=True)
class SensorConfig(Section):
    """Slave dead-reckoning sensors and the master's navigation.

    DVL speed noise std is ``dvl_sigma_fraction * speed + dvl_sigma_floor``; the slaves believe
    these nominal values (and ``heading_sigma``), the per-episode biases are unknown to them.
    """

    dvl_sigma_fraction: float = knob(0.007, 0.0, 1.0)  #: fraction of speed
    dvl_sigma_floor: float = knob(0.005, 0.0, 10.0)  #: m/s
    dvl_scale_bias_sigma: float = knob(0.002, 0.0, 1.0)  #: std of the per-episode scale-factor error
    heading_sigma: float = knob(2.0 * DEG, 0.0, math.pi)  #: rad, white compass noise
    heading_bias_sigma: float = knob(1.0 * DEG, 0.0, math.pi)  #: rad, std of the per-episode bias
    depth_sigma: float = knob(0.1, 0.0, 100.0)  #: m
    master_nav_drift: float = knob(0.001, 0.0, 1.0)  #: master nav error, fraction of distance


@dataclass(frozen=True)
class AcousticConfig(Section):
    """One-way-travel-time acoustic channel and TDMA schedule."""

    sound_speed: float = knob(1500.0, 1000.0, 2000.0, open_lo=True)  #: m/s, true
    sound_speed_error: float = knob(0.01, 0.0, 0.2)  #: assumed speed = true (1 + U(-e, e)) per episode
    range_sigma: float = knob(1.0, 0.0, 1e4)  #: m, Gaussian range noise
    range_resolution: float = knob(0.1, 0.0, 1e3)  #: m, quantization step (0: none)
    max_range: float = knob(2000.0, 0.0, math.inf, open_lo=True)  #: m, modem range (inf: none)
    slot_duration: float = knob(15.0, 0.0, 1e4, open_lo=True)  #: s, TDMA slot of one master
    loss_near: float = knob(0.1, 0.0, 1.0)  #: packet-loss probability at zero range
    loss_far: float = knob(0.5, 0.0, 1.0)  #: packet-loss probability at max_range (quadratic between)
    multipath_rate: float = knob(0.05, 0.0, 1.0)  #: probability a reception is a multipath outlier
    multipath_bias: float = knob(30.0, 0.0, 1e4)  #: m, mean positive bias, drawn in [0.5, 1.5] x this
    burst_rate: float = knob(1.0 / 900.0, 0.0, 1.0)  #: 1/s, rate of interference bursts per slave
    burst_duration: float = knob(60.0, 0.0, 1e5)  #: s; receptions in a burst are false early detections


@dataclass(frozen=True)
class MissionConfig(Section):
    """Slave missions, autopilot and start/depth geometry.

    Every mission lies in ``area``, to which the MHE constrains every estimate (``constrain_area``):
    a ``waypoints`` vertex outside it is an error naming the slave and the point (to fly there,
    give an ``area`` that holds it). The generated patterns fit in it for any number of slaves:
    ``lawnmower`` lanes in one horizontal strip of the area per slave, ``curved`` concentric
    ellipses ``lane_spacing`` apart, closer where that many would reach the area's edge
    (:func:`coop_auv_env.world.curved_paths`).
    """

    area: tuple[float, float, float, float] = knob((0.0, 2000.0, 0.0, 2000.0), parse=parse_area)  #: m
    pattern: str = knob("lawnmower", choices=PATTERNS)  #: the slaves' survey pattern (without waypoints)
    waypoints: tuple | None = knob(None, parse=parse_waypoints, optional=True)  #: m, overrides pattern
    lane_spacing: float = knob(100.0, 1.0, 1e4)  #: m, between lanes (and slaves' curves, closer if they must)
    cruise_speed: float = knob(1.5, 0.0, 10.0, open_lo=True)  #: m/s, slave mission speed
    lookahead: float = knob(50.0, 1.0, 1e4)  #: m, line-of-sight guidance
    heading_time_constant: float = knob(5.0, 0.0, 1e4)  #: s, autopilot heading loop
    max_cross_track_offset: float = knob(50.0, 0.0, 1e4)  #: m, slave action 0 at full scale
    max_speed_change: float = knob(0.5, 0.0, 10.0)  #: m/s, slave action 1 at full scale
    slave_depth: float = knob(50.0, 0.0, 1e4)  #: m
    master_depth: float = knob(20.0, 0.0, 1e4)  #: m
    master_start: tuple[float, float] | None = knob(None, pair=True, optional=True)  #: m (None: slaves' mean)
    master_start_heading: float | None = knob(None, -math.pi, math.pi, optional=True)  #: rad (None: slaves')

    def __post_init__(self) -> None:
        super().__post_init__()
        x_min, x_max, y_min, y_max = self.area
        for slave, path in enumerate(self.waypoints or ()):
            for x, y in path:
                if not (x_min <= x <= x_max and y_min <= y <= y_max):
                    raise ValueError(
                        f"waypoints: slave {slave}'s point ({x:g}, {y:g}) m lies outside the area {self.area}; "
                        "move it, or give an area that holds it"
                    )


@dataclass(frozen=True)
class EstimatorConfig(Section):
    """Settings the slave estimator pipeline uses (DR, EKF, MHE of eq. 9-22)."""

    window: int = knob(6, 1, 1000, integer=True)  #: MHE window N
    backend: str = knob("fast", choices=BACKENDS)  #: MHE solver: compiled batched kernel, or CasADi/IPOPT
    range_model: str = knob("range", choices=RANGE_MODELS)  #: "squared": squared ranges, eq. (5)
    paired: bool = knob(False, boolean=True)  #: eq. (4)-(5): each node also reuses the previous ping
    gate: float | None = knob(9.0, 0.0, math.inf, open_lo=True, optional=True)  #: chi2 (1 dof) gate
    readmit_after: int | None = knob(5, 3, 10**6, integer=True, optional=True)  #: agreeing rejections to re-admit
    constrain_area: bool = knob(True, boolean=True)  #: eq. (8): estimates stay in the area
    noise_bound: float | None = knob(None, 0.0, None, open_lo=True, optional=True)  #: sigma
    constrain_max_range: bool = knob(True, boolean=True)  #: eq. (8): heard ranges within max_range
    initial_sigma: float = knob(5.0, 0.0, 1e5, open_lo=True)  #: m, initial position std
    estimate_heading_bias: bool = knob(True, boolean=True)  #: EKF/MHE estimate the compass bias
    estimate_dvl_scale: bool = knob(True, boolean=True)  #: ... the DVL scale factor
    estimate_range_scale: bool = knob(True, boolean=True)  #: ... the sound-speed (range scale) error
    estimate_master_drift: bool = knob(True, boolean=True)  #: ... each master's navigation drift rate
    bias_random_walk: float = knob(0.0, 0.0, 1.0)  #: per step, fraction of each parameter's prior variance
    huber: float | None = knob(None, 0.0, None, open_lo=True, optional=True)  #: MHE Huber loss (None: gate)


@dataclass(frozen=True)
class RewardConfig(Section):
    """Reward weights; the error term is ``-error_weight * min(error / error_scale, 1)``."""

    error_scale: float = knob(50.0, 0.0, 1e6, open_lo=True)  #: m
    error_weight: float = knob(1.0, 0.0, 1e3)  #: per step, of the capped MHE error term
    area_exit_penalty: float = knob(1.0, 0.0, 1e3)  #: per step outside the area (ramped)
    contact_loss_penalty: float = knob(0.1, 0.0, 1e3)  #: per step, times the fraction of slaves out of range
    safety_distance: float = knob(20.0, 0.0, 1e4)  #: m
    safety_penalty: float = knob(1.0, 0.0, 1e3)  #: per step closer than safety_distance to a slave
    effort_weight: float = knob(0.01, 0.0, 1e3)  #: times |action|^2 / 2, per step
    progress_weight: float = knob(0.1, 0.0, 1e3)  #: slave reward per step of mission progress at cruise


@dataclass(frozen=True)
class EnvConfig(Section):
    """The whole configuration; ``decision_interval`` is one env step, integrated in sub-steps."""

    n_masters: int = knob(1, 1, 16, integer=True)  #: masters, pinging in TDMA slots
    n_slaves: int = knob(3, 1, 256, integer=True)  #: slaves, each running DR, EKF and MHE
    max_cycles: int = knob(200, 1, 10**7, integer=True)  #: episode length, decision steps
    decision_interval: float = knob(15.0, 0.0, 1e4, open_lo=True)  #: s
    physics_dt: float = knob(2.5, 0.0, 1e4, open_lo=True)  #: s, longest sub-step
    current: tuple[float, float] = knob((0.0, 0.0), pair=True)  #: m/s, constant ocean current
    master: VehicleLimits = field(default_factory=VehicleLimits, metadata={"prefix": "master_"})
    slave: VehicleLimits = field(default_factory=lambda: VehicleLimits(max_speed=2.0), metadata={"prefix": "slave_"})
    sensors: SensorConfig = field(default_factory=SensorConfig, metadata={"prefix": ""})
    acoustic: AcousticConfig = field(default_factory=AcousticConfig, metadata={"prefix": ""})
    mission: MissionConfig = field(default_factory=MissionConfig, metadata={"prefix": ""})
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig, metadata={"prefix": ""})
    reward: RewardConfig = field(default_factory=RewardConfig, metadata={"prefix": ""})

    def __post_init__(self) -> None:
        for f in fields(self):
            if "prefix" not in f.metadata:
                object.__setattr__(self, f.name, check_value(f.name, getattr(self, f.name), f.metadata))
        for prefix, limits in (("master_", self.master), ("slave_", self.slave)):
            if limits.min_speed > limits.max_speed:
                raise ValueError(f"{prefix}min_speed: must be <= {prefix}max_speed ({limits.max_speed})")
        if not self.slave.min_speed <= self.mission.cruise_speed <= self.slave.max_speed:
            raise ValueError(
                f"cruise_speed: must be in [slave_min_speed, slave_max_speed], got {self.mission.cruise_speed}"
            )
        if self.decision_interval > self.cycle_duration * (1 + 1e-9):
            raise ValueError(
                f"decision_interval: must be in (0, n_masters * slot_duration = {self.cycle_duration}], "
                f"got {self.decision_interval}"
            )
        acoustic = self.acoustic
        if math.isfinite(acoustic.max_range) and acoustic.max_range / acoustic.sound_speed >= acoustic.slot_duration:
            raise ValueError("max_range: must be < sound_speed * slot_duration so TDMA receptions stay in their slot")
        paths = self.mission.waypoints
        if paths is not None and len(paths) != self.n_slaves:
            raise ValueError(f"waypoints: need one path per slave ({self.n_slaves}), got {len(paths)}")

    @property
    def cycle_duration(self) -> float:
        """s, one acoustic cycle: every master pings once, in its TDMA slot."""
        return self.n_masters * self.acoustic.slot_duration

    @property
    def substeps(self) -> int:
        """Physics sub-steps per decision step (each ``decision_interval / substeps <= physics_dt``)."""
        return max(1, math.ceil(self.decision_interval / self.physics_dt - 1e-9))


SECTIONS: dict[str, type] = {
    f.name: type(f.default_factory()) for f in fields(EnvConfig) if "prefix" in f.metadata
}  #: section attribute -> its dataclass


def override_keys() -> dict[str, tuple[str | None, str]]:
    """Flat override key -> ``(section attribute or None for top level, field name)``."""
    keys: dict[str, tuple[str | None, str]] = {}
    for f in fields(EnvConfig):
        if "prefix" in f.metadata:
            keys.update({f.metadata["prefix"] + g.name: (f.name, g.name) for g in fields(SECTIONS[f.name])})
        else:
            keys[f.name] = (None, f.name)
    return keys


OVERRIDE_KEYS = override_keys()


def paper_preset() -> dict[str, Any]:
    """Section IV of the paper: sigma_v = 0.5 kn, sigma_phi = 0.3 deg, 10 m ranges, N = 6, the
    squared-range model of eq. (5) with each ping used once (``paired=True``: eq. 4-5 literally)."""
    return {
        "dvl_sigma_fraction": 0.0,
        "dvl_sigma_floor": 0.5 * KNOT,
        "dvl_scale_bias_sigma": 0.0,
        "heading_sigma": 0.3 * DEG,
        "heading_bias_sigma": 0.0,
        "master_nav_drift": 0.0,
        "sound_speed_error": 0.0,
        "range_sigma": 10.0,
        "range_resolution": 0.0,
        "max_range": math.inf,
        "slot_duration": 10.0,
        "loss_near": 0.0,
        "loss_far": 0.0,
        "multipath_rate": 0.0,
        "burst_rate": 0.0,
        "area": (0.0, 3000.0, 0.0, 3000.0),
        "pattern": "curved",
        "lane_spacing": 150.0,
        "physics_dt": 10.0,
        "master_speed_time_constant": 0.0,
        "slave_speed_time_constant": 0.0,
        "heading_time_constant": 10.0,
        "window": 6,
        "range_model": "squared",
        # each ping once: the paired model (eq. 4-5) reuses it at the next node with the same noise
        # draw, which counts it twice (overconfident filters, the MHE worse than the EKF); opt in
        # with paired=True
        "paired": False,
        "gate": None,
        "constrain_max_range": False,
        "initial_sigma": 30.0,
    }


def make_config(preset: str = "realistic", **overrides: Any) -> EnvConfig:
    """Build an :class:`EnvConfig` from a preset and flat keyword overrides (SI units).

    ``decision_interval`` defaults to one acoustic cycle (``n_masters * slot_duration``): every
    master pings once per step. Unknown keys and out-of-range values raise ``ValueError`` naming
    the key. Keys (section: keys), realistic / paper defaults in the module's dataclasses and
    :func:`paper_preset`:

    - top level: ``n_masters``, ``n_slaves``, ``max_cycles``, ``decision_interval``, ``physics_dt``,
      ``current`` (m/s pair).
    - vehicles: ``master_`` / ``slave_`` + ``min_speed``, ``max_speed`` (m/s), ``max_turn_rate``
      (rad/s), ``speed_time_constant`` (s).
    - sensors: ``dvl_sigma_fraction``, ``dvl_sigma_floor`` (m/s), ``dvl_scale_bias_sigma``,
      ``heading_sigma``, ``heading_bias_sigma`` (rad), ``depth_sigma`` (m), ``master_nav_drift``.
    - acoustic: ``sound_speed`` (m/s), ``sound_speed_error``, ``range_sigma``, ``range_resolution``,
      ``max_range`` (m), ``slot_duration`` (s), ``loss_near``, ``loss_far``, ``multipath_rate``,
      ``multipath_bias`` (m), ``burst_rate`` (1/s), ``burst_duration`` (s).
    - mission: ``area``, ``pattern`` ("lawnmower" | "curved"), ``waypoints``, ``lane_spacing``,
      ``cruise_speed``, ``lookahead``, ``heading_time_constant``, ``max_cross_track_offset``,
      ``max_speed_change``, ``slave_depth``, ``master_depth``, ``master_start``,
      ``master_start_heading``.
    - estimator: ``window``, ``backend`` ("fast" | "casadi"), ``range_model`` ("range" |
      "squared"), ``paired``, ``gate``, ``readmit_after``, ``constrain_area``, ``noise_bound``,
      ``constrain_max_range``, ``initial_sigma`` (m), ``estimate_heading_bias``, ``estimate_dvl_scale``,
      ``estimate_range_scale``, ``estimate_master_drift``, ``bias_random_walk``, ``huber``.
    - reward: ``error_scale`` (m), ``error_weight``, ``area_exit_penalty``,
      ``contact_loss_penalty``, ``safety_distance`` (m), ``safety_penalty``, ``effort_weight``,
      ``progress_weight``.
    """
    if preset not in PRESETS:
        raise ValueError(f"preset: must be one of {PRESETS}, got {preset!r}")
    unknown = sorted(set(overrides) - set(OVERRIDE_KEYS))
    if unknown:
        raise ValueError(f"{unknown[0]}: unknown configuration key; allowed keys: {sorted(OVERRIDE_KEYS)}")
    values = {**(paper_preset() if preset == "paper" else {}), **overrides}
    sections: dict[str, dict[str, Any]] = {}
    top: dict[str, Any] = {}
    for key, value in values.items():
        section, name = OVERRIDE_KEYS[key]
        owner = EnvConfig if section is None else SECTIONS[section]
        checked = check_value(key, value, {f.name: f for f in fields(owner)}[name].metadata)
        (top if section is None else sections.setdefault(section, {}))[name] = checked
    default = EnvConfig()
    built = {name: replace(getattr(default, name), **changes) for name, changes in sections.items()}
    if "decision_interval" not in top:
        n_masters = top.get("n_masters", default.n_masters)
        slot = built.get("acoustic", default.acoustic).slot_duration
        top["decision_interval"] = n_masters * slot
    return replace(default, **built, **top)
