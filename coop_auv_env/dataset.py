"""Recorded episodes for offline estimator research: format, recorder, loader and replay.

``record`` flies ``E`` seeded episodes of the environment and keeps, per episode, the truth and
everything each slave measured; ``save`` writes them to one ``.npz`` file and ``load`` reads it
back. ``run_estimators`` replays the measurements through the pipeline's DR, EKF and MHE (the
same numbers the env produced online, bit for bit) or through any estimator you bring;
``pcrlb`` gives the posterior Cramér-Rao bound along the recorded truths.

Format (``FORMAT_VERSION = 6``), ``numpy.savez_compressed`` arrays, SI units, ``E`` episodes of
``K`` steps, ``S`` slaves, ``M`` masters; node ``k`` is the end of step ``k`` (node 0: the start):

| key | shape | units | meaning |
|---|---|---|---|
| ``format_version`` | () | - | 6 (5 lacked ``travelled``, 4's estimators had no ``readmit_after``, ...) |
| ``config`` | () | - | JSON of the ``EnvConfig`` (``Dataset.config`` rebuilds it) |
| ``seeds`` | (E,) | - | ``env.reset(seed=...)`` of each episode |
| ``time`` | (K+1,) | s | node times |
| ``truth`` | (E, K+1, S, 2) | m | true slave positions at the nodes |
| ``master_truth``, ``master_navigation`` | (E, K+1, M, 2) | m | true and navigated master positions |
| ``prior_mean``, ``prior_cov`` | (E, S, 2), (E, S, 2, 2) | m, m^2 | prior every estimator starts from |
| ``true_parameters`` | (E, S, 3) | rad, -, - | bias parameters ``(beta, kappa, rho)`` undoing the episode's biases |
| ``displacement``, ``process_cov`` | (E, K, S, 2), (E, K, S, 2, 2) | m, m^2 | dead-reckoned step (``Motion``) |
| ``speed``, ``heading``, ``depth`` | (E, K, S) | m/s, rad, m | last DVL speed, compass heading, depth |
| ``range``, ``sigma``, ``depth_difference`` | (E, K, S, M) | m | ranges heard in step ``k`` (``Ranges``) |
| ``anchor``, ``offset`` | (E, K, S, M, 2) | m | broadcast master position, DR from reception to node |
| ``mask`` | (E, K, S, M) | bool | a range was heard (other slots hold placeholders) |
| ``fraction`` | (E, K, S, M) | - | when in step ``k`` it was heard, 0 (start) to 1 (end, also where none) |
| ``travelled`` | (E, K, S, M) | m | the distance the master broadcast it had travelled, 0 where none |
| ``send_time``, ``reception_time`` | (E, K, S, M) | s | of each heard ping, NaN where none |
| ``navigation_sigma`` | (E, K, S, M) | m | the master's navigation sigma broadcast with the ping, 0 where none |
| ``online_dr``, ``online_ekf``, ``online_mhe`` | (E, K+1, S, 2) | m | the env's own estimates |
| ``online_dr_cov``, ``online_ekf_cov``, ``online_mhe_cov`` | (E, K+1, S, 2, 2) | m^2 | their covariances |
| ``mhe_status`` | (E, K, S) | - | ``SolveStatus`` of each online MHE step |

The ranges are one slot per master as heard (never paired): with ``paired`` configured, the
pipeline pairs them itself (eq. 4-5), as online. :data:`SCHEMA` declares the shapes and dtypes
above once; a :class:`Dataset` checks them when built, so a file is checked when loaded.
"""

from __future__ import annotations

import copy
import json
import warnings
import zlib
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any, Protocol
from zipfile import BadZipFile

import numpy as np
from tqdm import tqdm

from coop_auv_env.config import SECTIONS, EnvConfig
from coop_auv_env.env import CoopAUVEnv
from coop_auv_env.logs import measurements_from_infos
from coop_auv_env.pipeline import ESTIMATORS, Estimates, SlavePipeline, sensor_biases
from estimators import Motion, Ranges, SolveStatus, geometry, pcrlb_covariances
from estimators.biases import PARAMETERS
from estimators.pcrlb import BiasParameters

FORMAT_VERSION = 6
RANGE_FIELDS = ("range", "sigma", "anchor", "depth_difference", "offset", "mask", "fraction", "travelled")

_NODES, _STEPS, _SLOTS = ("E", "K+1", "S"), ("E", "K", "S"), ("E", "K", "S", "M")
#: Every array of the format: its axes (``E`` episodes, ``K`` steps, ``K+1`` nodes, ``S`` slaves,
#: ``M`` masters, or a fixed length) and the numpy dtype it must be a kind of.
SCHEMA: dict[str, tuple[tuple[str | int, ...], type]] = {
    "seeds": (("E",), np.integer),
    "time": (("K+1",), np.floating),
    "truth": ((*_NODES, 2), np.floating),
    "master_truth": (("E", "K+1", "M", 2), np.floating),
    "master_navigation": (("E", "K+1", "M", 2), np.floating),
    "prior_mean": (("E", "S", 2), np.floating),
    "prior_cov": (("E", "S", 2, 2), np.floating),
    "true_parameters": (("E", "S", len(PARAMETERS)), np.floating),
    "displacement": ((*_STEPS, 2), np.floating),
    "process_cov": ((*_STEPS, 2, 2), np.floating),
    **{name: (_STEPS, np.floating) for name in ("speed", "heading", "depth")},
    **{name: (_SLOTS, np.floating) for name in ("range", "sigma", "depth_difference")},
    **{name: ((*_SLOTS, 2), np.floating) for name in ("anchor", "offset")},
    "mask": (_SLOTS, np.bool_),
    **{
        name: (_SLOTS, np.floating)
        for name in ("fraction", "travelled", "send_time", "reception_time", "navigation_sigma")
    },
    **{f"online_{name}": ((*_NODES, 2), np.floating) for name in ESTIMATORS},
    **{f"online_{name}_cov": ((*_NODES, 2, 2), np.floating) for name in ESTIMATORS},
    "mhe_status": (_STEPS, np.integer),
}


def _axis(axis: str | int) -> tuple[str | None, int]:
    """``"K+1"`` -> ``("K", 1)``, ``2`` -> ``(None, 2)``: a named dimension and an offset."""
    if isinstance(axis, int):
        return None, axis
    name, _, offset = axis.partition("+")
    return name, int(offset or 0)


def _free_lengths(arrays: dict[str, np.ndarray]) -> dict[str, int]:
    """``E`` and ``K`` as most arrays have them (so that the odd one out is the one named)."""
    votes: dict[str, Counter] = {"E": Counter(), "K": Counter()}
    for name, (axes, _) in SCHEMA.items():
        shape = arrays[name].shape
        if len(shape) != len(axes):
            continue
        for axis, n in zip(axes, shape):
            dim, offset = _axis(axis)
            if dim in votes:
                votes[dim][n - offset] += 1
    return {dim: count.most_common(1)[0][0] if count else 0 for dim, count in votes.items()}


def check_arrays(arrays: dict[str, np.ndarray], config: EnvConfig) -> None:
    """Raise ``ValueError`` naming the first array of ``arrays`` whose shape or dtype is not its
    :data:`SCHEMA` entry's (``S``, ``M`` from ``config``; ``E``, ``K`` as most arrays have them)."""
    lengths = {"S": config.n_slaves, "M": config.n_masters, **_free_lengths(arrays)}
    for name, (axes, kind) in SCHEMA.items():
        array = arrays[name]
        expected = tuple(lengths.get(dim, 0) + offset for dim, offset in map(_axis, axes))
        if array.shape != expected:
            symbols = ", ".join(map(str, axes))
            raise ValueError(f"{name}: expected shape ({symbols}) = {expected}, got {array.shape}")
        if not np.issubdtype(array.dtype, kind):
            raise ValueError(f"{name}: expected dtype {kind.__name__}, got {array.dtype}")


class MasterController(Protocol):
    """What :func:`record` needs of a master policy (``agents.policies`` provides several)."""

    def reset(self, config: EnvConfig, seed: int | None = None) -> None: ...

    def act(self, observation: np.ndarray) -> np.ndarray: ...


class Estimator(Protocol):
    """An estimator :func:`run_estimators` can replay: ``step`` one node, return ``(S, 2)`` m."""

    def step(self, motion: Motion, ranges: Ranges) -> np.ndarray: ...


#: ``factory(prior_mean (S, 2), prior_cov (S, 2, 2), config) -> Estimator``
EstimatorFactory = Callable[[np.ndarray, np.ndarray, EnvConfig], Estimator]


def config_to_json(config: EnvConfig) -> str:
    return json.dumps(asdict(config))


def config_from_json(text: str) -> EnvConfig:
    """The configuration :func:`config_to_json` wrote; ``ValueError`` naming the bad key."""
    try:
        values = json.loads(text)
    except json.JSONDecodeError as error:
        raise ValueError(f"not JSON ({error})") from None
    values = dict(_json_object("the configuration", values))
    sections = {name: _section(f"{name}.", values.pop(name, None), kind) for name, kind in SECTIONS.items()}
    return _section("", values, EnvConfig, **sections)


def _json_object(name: str, value: Any) -> dict:
    if not isinstance(value, dict):
        raise ValueError(f"{name}: expected a JSON object, got {value!r}")
    return value


def _section(prefix: str, values: Any, kind: type, **parts: Any) -> Any:
    """``kind(**values, **parts)`` of a JSON object, its unknown keys named (``prefix`` + key)."""
    values = _json_object(prefix.rstrip("."), values)
    unknown = sorted(set(values) - {f.name for f in fields(kind)})
    if unknown:
        raise ValueError(f"{prefix}{unknown[0]}: unknown configuration key")
    return kind(**values, **parts)


@dataclass(frozen=True)
class Dataset:
    """Recorded episodes; the attributes are the arrays of the module's format table."""

    config: EnvConfig
    seeds: np.ndarray
    time: np.ndarray
    truth: np.ndarray
    master_truth: np.ndarray
    master_navigation: np.ndarray
    prior_mean: np.ndarray
    prior_cov: np.ndarray
    true_parameters: np.ndarray
    displacement: np.ndarray
    process_cov: np.ndarray
    speed: np.ndarray
    heading: np.ndarray
    depth: np.ndarray
    range: np.ndarray
    sigma: np.ndarray
    depth_difference: np.ndarray
    anchor: np.ndarray
    offset: np.ndarray
    mask: np.ndarray
    fraction: np.ndarray
    travelled: np.ndarray
    send_time: np.ndarray
    reception_time: np.ndarray
    navigation_sigma: np.ndarray
    online_dr: np.ndarray
    online_ekf: np.ndarray
    online_mhe: np.ndarray
    online_dr_cov: np.ndarray
    online_ekf_cov: np.ndarray
    online_mhe_cov: np.ndarray
    mhe_status: np.ndarray

    def __post_init__(self) -> None:
        if not isinstance(self.config, EnvConfig):
            raise ValueError(f"config: expected an EnvConfig, got {type(self.config).__name__}")
        arrays = {name: np.asarray(getattr(self, name)) for name in SCHEMA}
        check_arrays(arrays, self.config)
        for name, array in arrays.items():
            object.__setattr__(self, name, array)

    @property
    def episodes(self) -> int:
        return self.truth.shape[0]

    @property
    def steps(self) -> int:
        return self.truth.shape[1] - 1

    def motion(self, episode: int, step: int) -> Motion:
        """The slaves' ``Motion`` of step ``step`` (0-based: node ``step`` to ``step + 1``)."""
        return Motion(self.displacement[episode, step], self.process_cov[episode, step])

    def ranges(self, episode: int, step: int) -> Ranges:
        """The ``Ranges`` the slaves heard in step ``step`` (one slot per master)."""
        return Ranges(**{name: getattr(self, name)[episode, step] for name in RANGE_FIELDS})

    def online(self, name: str) -> np.ndarray:
        """``(E, K + 1, S, 2)`` m, the env's online estimates of ``"dr"``, ``"ekf"`` or ``"mhe"``."""
        return getattr(self, f"online_{name}")

    def online_cov(self, name: str) -> np.ndarray:
        """``(E, K + 1, S, 2, 2)`` m^2, the covariances the env reported with :meth:`online`."""
        return getattr(self, f"online_{name}_cov")

    def save(self, path: str | Path) -> None:
        arrays = {name: getattr(self, name) for name in SCHEMA}
        np.savez_compressed(path, format_version=FORMAT_VERSION, config=config_to_json(self.config), **arrays)


def load(path: str | Path) -> Dataset:
    """Read a file written by :meth:`Dataset.save`. Every fault (not an ``.npz``, another format
    version, a field missing, unreadable or not as :data:`SCHEMA` declares, a bad configuration)
    is a ``ValueError`` naming the file and the field."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such dataset file")
    try:
        data = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError, BadZipFile) as error:
        raise ValueError(f"{path}: not a coop-auv dataset (.npz): {error}") from None
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise ValueError(f"{path}: not a coop-auv dataset (.npz): one bare array")
    try:
        with data:
            return _dataset(data)
    except ValueError as error:
        raise ValueError(f"{path}: {error}") from None


def _dataset(data: np.lib.npyio.NpzFile) -> Dataset:
    """The :class:`Dataset` of an open ``.npz`` file; errors name the field."""
    if "format_version" not in data:
        raise ValueError("not a coop-auv dataset (no format_version)")
    version = _member(data, "format_version")
    if version.shape != () or not np.issubdtype(version.dtype, np.integer):
        raise ValueError(f"format_version: expected an integer, got {version!r}")
    if version != FORMAT_VERSION:
        raise ValueError(f"format_version {version} is not supported (this version reads {FORMAT_VERSION})")
    missing = [name for name in ("config", *SCHEMA) if name not in data]
    if missing:
        raise ValueError(f"format_version {version} file lacks {missing}")
    text = _member(data, "config")
    if text.shape != () or not np.issubdtype(text.dtype, np.str_):
        raise ValueError(f"config: expected a JSON string, got {text.dtype} {text.shape}")
    try:
        config = config_from_json(str(text))
    except ValueError as error:
        raise ValueError(f"config: {error}") from None
    return Dataset(config=config, **{name: _member(data, name) for name in SCHEMA})


def _member(data: np.lib.npyio.NpzFile, name: str) -> np.ndarray:
    """One array of the file; a damaged one (bad CRC, truncated, pickled) is a ``ValueError`` naming it."""
    try:
        return data[name]
    except (OSError, ValueError, EOFError, BadZipFile, zlib.error) as error:
        raise ValueError(f"{name}: unreadable ({error})") from None


def own_copies(policy: MasterController, masters: list[str]) -> dict[str, MasterController]:
    """One copy of ``policy`` per master, in order: scripted policies keep a clock and tracks, which
    several masters must not share; a copy with a ``master`` attribute is told its master's index
    (its TDMA slot)."""
    pilots = {agent: copy.deepcopy(policy) for agent in masters}
    for index, pilot in enumerate(pilots.values()):
        if hasattr(pilot, "master"):
            pilot.master = index
    return pilots


def record_episode(env: CoopAUVEnv, policy: MasterController, seed: int) -> dict[str, np.ndarray]:
    """One episode's arrays (without the episode axis), every master flying its own copy of
    ``policy`` (a scripted policy's clock and tracks are per master)."""
    observations, infos = env.reset(seed=seed)
    slaves, masters = env.slaves, env.masters
    pilots = own_copies(policy, masters)
    for pilot in pilots.values():
        pilot.reset(env.config, seed)

    def node(infos: dict) -> dict[str, np.ndarray]:
        out = {
            "truth": [infos[a]["true_position"] for a in slaves],
            "master_truth": [infos[a]["true_position"] for a in masters],
            "master_navigation": [infos[a]["navigation"] for a in masters],
        }
        out |= {f"online_{k}": [infos[a]["estimates"][k] for a in slaves] for k in ESTIMATORS}
        out |= {f"online_{k}_cov": [infos[a]["covariances"][k] for a in slaves] for k in ESTIMATORS}
        return out

    nodes, steps = [node(infos)], []
    prior = {
        "prior_mean": nodes[0]["online_dr"],
        "prior_cov": [infos[a]["covariances"]["dr"] for a in slaves],
        "true_parameters": [[infos[a]["true_parameters"][name] for name in PARAMETERS] for a in slaves],
    }
    while env.agents:
        observations, _, _, _, infos = env.step({a: pilot.act(observations[a]) for a, pilot in pilots.items()})
        motion, ranges = measurements_from_infos(infos, slaves)
        logged = [infos[a]["measurements"] for a in slaves]
        none = {"send_time": np.nan, "reception_time": np.nan, "navigation_sigma": 0.0}
        pings = [[p or none for p in m["ranges"]] for m in logged]
        step = {"displacement": motion.displacement, "process_cov": motion.covariance}
        step |= {name: getattr(ranges, name) for name in RANGE_FIELDS}
        step |= {k: [m[k] for m in logged] for k in ("speed", "heading", "depth")}
        step |= {k: [[p[k] for p in row] for row in pings] for k in ("send_time", "reception_time", "navigation_sigma")}
        step["mhe_status"] = [SolveStatus[infos[a]["solver_status"]] for a in slaves]
        steps.append(step)
        nodes.append(node(infos))
    stacked = {k: np.array([n[k] for n in nodes]) for k in nodes[0]}
    stacked |= {k: np.array([s[k] for s in steps]) for k in steps[0]}
    return stacked | {k: np.array(v) for k, v in prior.items()}


def record(
    config: EnvConfig,
    policy: MasterController,
    episodes: int,
    seed: int = 0,
    progress: str | None = None,
) -> Dataset:
    """Fly ``episodes`` episodes (seeds ``seed, seed + 1, ...``) of ``config`` with ``policy``.

    ``progress``: a description for a tqdm progress bar over the episodes (``None``: no bar).
    """
    if episodes < 1:
        raise ValueError(f"episodes: must be >= 1, got {episodes}")
    env = CoopAUVEnv(config=config)
    seeds = np.arange(seed, seed + episodes)
    runs = tqdm(seeds, desc=progress, unit="run", disable=progress is None)
    recorded = [record_episode(env, policy, int(s)) for s in runs]
    arrays = {k: np.stack([r[k] for r in recorded]) for k in recorded[0]}
    time = config.decision_interval * np.arange(arrays["truth"].shape[1])
    return Dataset(config=config, seeds=seeds, time=time, **arrays)


@dataclass(frozen=True)
class Replay:
    """An estimator's replay: ``estimates (E, K + 1, S, 2)`` m and ``errors (E, K + 1, S)`` m
    (horizontal distance to the truth; node 0 is the prior)."""

    estimates: np.ndarray
    errors: np.ndarray


def replayed(dataset: Dataset, episode: int) -> Iterator[Estimates]:
    """The env's own pipeline on one episode: its :class:`Estimates` at the prior, then after each step."""
    pipeline = SlavePipeline(dataset.config)
    yield pipeline.reset(dataset.prior_mean[episode], dataset.prior_cov[episode])
    for k in range(dataset.steps):
        yield pipeline.step(dataset.motion(episode, k), dataset.ranges(episode, k))


def replay_pipeline(dataset: Dataset, episode: int) -> dict[str, np.ndarray]:
    """``(K + 1, S, 2)`` DR, EKF and MHE estimates of the env's own pipeline on one episode."""
    out = [estimates.mean for estimates in replayed(dataset, episode)]
    return {name: np.stack([o[name] for o in out]) for name in ESTIMATORS}


def replay_factory(dataset: Dataset, episode: int, factory: EstimatorFactory) -> np.ndarray:
    """``(K + 1, S, 2)`` estimates of the estimator ``factory`` builds, fed the raw ranges."""
    estimator = factory(dataset.prior_mean[episode], dataset.prior_cov[episode], dataset.config)
    out = [dataset.prior_mean[episode]]
    for k in range(dataset.steps):
        out.append(np.array(estimator.step(dataset.motion(episode, k), dataset.ranges(episode, k)), dtype=float))
    return np.stack(out)


def run_estimators(
    dataset: Dataset | str | Path,
    estimators: Sequence[str] = ESTIMATORS,
    factories: dict[str, EstimatorFactory] | None = None,
) -> dict[str, Replay]:
    """Replay recorded measurements through estimators; return each one's :class:`Replay`.

    ``estimators``: names of the env pipeline's own (``"dr"``, ``"ekf"``, ``"mhe"``, built by
    :class:`coop_auv_env.pipeline.SlavePipeline` from the recorded configuration: the online
    estimates, bit for bit). ``factories``: your estimators by name, each built per episode by
    ``factory(prior_mean, prior_cov, config)`` and stepped with ``step(motion, ranges)``, where
    ``ranges`` are the raw heard ranges (one slot per master; pair them with
    :func:`estimators.paired_ranges` for eq. 4-5), e.g.
    ``{"ekf_range": lambda m, c, cfg: ExtendedKalmanFilter(m, c, range_model="range")}``.
    """
    data = dataset if isinstance(dataset, Dataset) else load(dataset)
    unknown = sorted(set(estimators) - set(ESTIMATORS))
    if unknown:
        raise ValueError(f"estimators: unknown name {unknown[0]!r}; allowed: {ESTIMATORS} (or pass factories)")
    estimates: dict[str, list[np.ndarray]] = {name: [] for name in [*estimators, *(factories or {})]}
    for e in range(data.episodes):
        if estimators:
            own = replay_pipeline(data, e)
            for name in estimators:
                estimates[name].append(own[name])
        for name, factory in (factories or {}).items():
            estimates[name].append(replay_factory(data, e, factory))
    out = {}
    for name, values in estimates.items():
        est = np.stack(values)
        out[name] = Replay(est, np.linalg.norm(est - data.truth, axis=-1))
    return out


def bound_assumptions_broken(config: EnvConfig) -> list[str]:
    """The settings of ``config`` that make :func:`pcrlb` approximate rather than a strict bound."""
    sensors, acoustic = config.sensors, config.acoustic
    settings = {
        "physics sub-steps": config.substeps > 1,
        "master navigation drift (its Jacobians at the broadcast positions)": sensors.master_nav_drift > 0,
        "sound-speed error (its uniform prior taken as Gaussian)": acoustic.sound_speed_error > 0,
        "range outliers": acoustic.multipath_rate > 0 or acoustic.burst_rate > 0,
    }
    return [name for name, broken in settings.items() if broken]


def pcrlb(dataset: Dataset) -> np.ndarray:
    """``(E, K + 1, S)`` m, the posterior Cramér-Rao bound ``sqrt(trace(J_k^-1))`` of every slave
    along its recorded truth, each heard range counted once, as a measurement of the slave where
    it was received between two nodes (:mod:`estimators.pcrlb`).

    The episode's compass bias, DVL scale error and sound-speed error and each master's drift are
    unknown constants of the bound's state (:class:`estimators.pcrlb.BiasParameters` with the
    configured prior sigmas, its Jacobians at the recorded ``true_parameters``, the drift's at the
    broadcast positions), whether or not the estimators estimate them: the bound of the world, not
    of one estimator's model. A bias whose sigma is 0 is known, so the paper preset's bound is the
    white-noise one.

    It is a strict bound only for data that meet its assumptions: one physics sub-step per step,
    no master navigation drift (its Jacobians are taken at the broadcast, not the true, master
    positions) or outliers, and a Gaussian prior (the sound-speed error's is uniform). Otherwise it
    warns: the models, which the bound uses, are then approximate.
    """
    d = dataset
    approximate = bound_assumptions_broken(d.config)
    if approximate:
        warnings.warn(
            f"pcrlb: an approximate bound ({', '.join(approximate)} in the recorded configuration)", stacklevel=2
        )
    e, n, s = d.truth.shape[:3]

    def batch(a: np.ndarray, k: int) -> np.ndarray:  # (E, K, S, ...) step k -> (E * S, ...)
        return a[:, k].reshape(e * s, *a.shape[3:])

    motions = [Motion(batch(d.displacement, k), batch(d.process_cov, k)) for k in range(n - 1)]
    ranges = [Ranges(**{f: batch(getattr(d, f), k) for f in RANGE_FIELDS}) for k in range(n - 1)]
    truth = np.swapaxes(d.truth, 1, 2).reshape(e * s, n, 2)
    bound = bound_along(d.config, d.prior_cov.reshape(e * s, 2, 2), motions, ranges, truth, d.true_parameters)
    return np.swapaxes(bound.reshape(e, s, n), 1, 2)


def bound_along(
    config: EnvConfig,
    prior_cov: np.ndarray,
    motions: Sequence[Motion],
    ranges: Sequence[Ranges],
    truth: np.ndarray,
    true_parameters: np.ndarray,
) -> np.ndarray:
    """``(B, K + 1)`` m, :func:`pcrlb`'s bound of ``B`` slaves from their arrays: ``prior_cov``
    ``(B, 2, 2)``, the ``K`` steps' motions and raw (unpaired) ranges, ``truth`` ``(B, K + 1, 2)``,
    ``true_parameters`` ``(B, 3)`` (or ``(..., 3)`` of ``B`` rows). No warning: see :func:`pcrlb`
    and :func:`bound_assumptions_broken` for when it is approximate."""
    sigmas = sensor_biases(config)
    parameters = BiasParameters(
        PARAMETERS,
        tuple(getattr(sigmas, name) for name in PARAMETERS),
        true_parameters.reshape(len(truth), -1),
        drift_sigma=sigmas.master_drift,
        masters=config.n_masters,
    )
    cov = pcrlb_covariances(prior_cov, list(motions), truth, list(ranges), parameters)[..., :2, :2]
    return np.sqrt(np.trace(cov, axis1=2, axis2=3))


def diagnostics(dataset: Dataset | str | Path) -> dict[str, np.ndarray]:
    """The ping geometry and information of every slave and step of a recorded dataset
    (:mod:`estimators.geometry`; what ``coop-auv evaluate`` reports of its episodes).

    Returns ``(E, K, S, M)`` ``bearing`` (rad, from the slave's online MHE estimate at the step's
    node to the broadcast anchor) and ``range`` (m, NaN where not heard); ``(E, K, S)``
    ``window_min_eigenvalue`` (m^-2) and ``window_circular_spread`` over the configured MHE
    window, ``information`` (the EKF's ``log det P^- - log det P^+`` over the step, the pipeline
    replayed), ``pcrlb`` (m, :func:`pcrlb` at the step's node; it warns when approximate) and
    ``error`` (m, the online MHE's distance to the truth).
    """
    d = dataset if isinstance(dataset, Dataset) else load(dataset)
    window = d.config.estimator.window
    parts = [
        geometry.step_diagnostics(d.online_mhe[e, 1:], d.anchor[e], d.mask[e], d.range[e], d.sigma[e], window)
        for e in range(d.episodes)
    ]
    out = {name: np.stack([p[name] for p in parts]) for name in parts[0]}
    out["information"] = np.stack([replay_information(d, e) for e in range(d.episodes)])
    out["pcrlb"] = pcrlb(d)[:, 1:]
    out["error"] = np.linalg.norm(d.online_mhe - d.truth, axis=-1)[:, 1:]
    return out


def replay_information(dataset: Dataset, episode: int) -> np.ndarray:
    """``(K, S)``: the information each step's ranges added to the pipeline's EKF, replayed."""
    return np.stack([estimates.information for estimates in replayed(dataset, episode)][1:])
