"""Constant per-vehicle sensor errors estimated as parameters ``theta`` (the bias-aware model).

A slave's dead reckoning and ranges carry errors that are constant over an episode: a compass
bias, a DVL scale factor and the error of the assumed sound speed. The bias-aware estimators
carry them as parameters ``theta``, in this order, each switched on by a prior sigma:

- ``heading``: the correction ``beta`` (rad) that turns the measured heading into the true one;
- ``dvl_scale``: ``kappa``, the true displacement is ``(1 + kappa)`` times the measured one;
- ``range_scale``: ``rho``, a heard range is ``(1 + rho)`` times the true slant distance.

A master's navigation error is its own: it grows with the distance it travels, ``d s`` after ``s``
metres for a drift vector ``d`` (m per m, about 0.1 % for a high-grade INS) that is constant over
an episode. With ``master_drift`` the slaves estimate each master's ``d`` as two more parameters,
``drift_x_m``, ``drift_y_m``, from the distance it broadcasts with each ping
(:attr:`estimators.measurements.Ranges.travelled`): the ping was sent from ``a - d s``, not from the
broadcast ``a``. Range slot ``j`` is master ``j % masters``'s (one slot per master, and the paired
model's second set of slots in the same order).

Process model (eq. 2 with the corrections): ``X_{k+1} = X_k + (1 + kappa) R(beta) Gamma_k + w_k``;
range model (eq. 4): ``z = (1 + rho) |X - (1 + kappa) R(beta) o - (a - d s)|_slant + v``
(:func:`estimators.models.range_residual`). A compass reading ``phi + b``, a DVL reading
``(1 + s) v`` and an assumed sound speed ``c_a`` for the true ``c`` give ``beta = -b``,
``kappa = 1 / (1 + s) - 1``, ``rho = c_a / c - 1`` (:meth:`BiasModel.true_values`).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

PARAMETERS = ("heading", "dvl_scale", "range_scale")  #: the slave's own sensor parameters, in order


def slot_master(slot: int, masters: int) -> int:
    """The master whose pings range slot ``slot`` holds: ``slot % masters`` (one slot per master,
    the paired model's second set in the same order)."""
    return slot % masters


def drift_names(masters: int) -> tuple[str, ...]:
    """The names of the masters' drift parameters, ``drift_x_0, drift_y_0, drift_x_1, ...``."""
    return tuple(f"drift_{axis}_{m}" for m in range(masters) for axis in "xy")


def check_names(names: tuple[str, ...]) -> tuple[str, ...]:
    """``names`` if they are estimated parameters in the order a :class:`BiasModel` holds them (some
    of :data:`PARAMETERS`, then the drift of masters ``0 .. M-1``); ``ValueError`` otherwise."""
    names = tuple(names)
    sensors = tuple(n for n in PARAMETERS if n in names)
    masters = (len(names) - len(sensors)) // 2
    if names != sensors + drift_names(masters):
        raise ValueError(
            f"parameters: must be distinct names of {PARAMETERS} in that order, then {drift_names(1)[0]}, "
            f"{drift_names(1)[1]}, ... for each master, got {names}"
        )
    return names


@dataclass(frozen=True)
class BiasModel:
    """Which parameters are estimated and their priors ``theta ~ N(0, diag(sigma^2))``.

    Attributes:
        heading: rad, prior sigma of ``beta`` (``0``: not estimated).
        dvl_scale: prior sigma of ``kappa`` (``0``: not estimated).
        range_scale: prior sigma of ``rho`` (``0``: not estimated).
        random_walk: each parameter's random-walk variance per estimation step, as a fraction of
            its prior variance (``0``: constant); the masters' drift is constant by construction
            and never walks. Only the filters use it; inside an MHE window the parameters are
            constant (shared by every node).
        master_drift: m per m, prior sigma of each axis of each master's drift ``d`` (``0``: not
            estimated).
        masters: the number of masters whose drift is estimated (with ``master_drift``).
    """

    heading: float = 0.0
    dvl_scale: float = 0.0
    range_scale: float = 0.0
    random_walk: float = 0.0
    master_drift: float = 0.0
    masters: int = 1

    def __post_init__(self) -> None:
        for name in (*PARAMETERS, "random_walk", "master_drift"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not 0 <= value < math.inf:
                raise ValueError(f"{name}: must be a finite number >= 0, got {value!r}")
            object.__setattr__(self, name, float(value))
        if isinstance(self.masters, bool) or not isinstance(self.masters, int | np.integer) or self.masters < 1:
            raise ValueError(f"masters: must be an integer >= 1, got {self.masters!r}")
        object.__setattr__(self, "masters", int(self.masters))

    @property
    def sensor_names(self) -> tuple[str, ...]:
        """The slave's own estimated sensor parameters, in :data:`PARAMETERS` order."""
        return tuple(name for name in PARAMETERS if getattr(self, name) > 0)

    @property
    def names(self) -> tuple[str, ...]:
        """The estimated parameters: :attr:`sensor_names`, then the masters' drift (:func:`drift_names`)."""
        return self.sensor_names + (drift_names(self.masters) if self.master_drift > 0 else ())

    @property
    def size(self) -> int:
        """``P``, the number of estimated parameters."""
        return len(self.names)

    @property
    def index(self) -> tuple[int, int, int]:
        """Position of ``heading``, ``dvl_scale``, ``range_scale`` in ``theta`` (``-1``: not estimated)."""
        names = self.names
        return tuple(names.index(n) if n in names else -1 for n in PARAMETERS)

    def drift_column(self, slot: int) -> int:
        """Position in ``theta`` of ``drift_x`` of range slot ``slot``'s master (``drift_y`` follows;
        ``-1``: the drift is not estimated)."""
        if not self.master_drift:
            return -1
        return len(self.sensor_names) + 2 * slot_master(slot, self.masters)

    @functools.cache  # noqa: B019 (a frozen, hashable model: one array per layout, built once)
    def drift_columns(self, slots: int) -> np.ndarray:
        """``(slots,)`` int, :meth:`drift_column` of each slot (read-only); ``ValueError`` if the
        slots are not a whole number of sets of one per master."""
        if self.master_drift and slots % self.masters:
            raise ValueError(f"ranges: {slots} slots are not one (or two, paired) for each of {self.masters} masters")
        columns = np.array([self.drift_column(j) for j in range(slots)], dtype=np.int64)
        columns.flags.writeable = False
        return columns

    @property
    def sigmas(self) -> np.ndarray:
        sensors = [getattr(self, name) for name in self.sensor_names]
        return np.array(sensors + [self.master_drift] * (self.size - len(sensors)))

    def prior_cov(self) -> np.ndarray:
        """``(P, P)`` prior covariance of ``theta``."""
        return np.diag(self.sigmas**2)

    def walk_cov(self) -> np.ndarray:
        """``(P, P)`` random-walk covariance of one estimation step (zero for the masters' drift)."""
        sensors = len(self.sensor_names)
        variance = np.square(self.sigmas)
        variance[sensors:] = 0.0
        return self.random_walk * np.diag(variance)

    @staticmethod
    def true_values(heading_bias, dvl_scale_error, range_scale_error) -> dict[str, np.ndarray]:
        """The parameters that undo a compass bias ``b`` (rad), a DVL scale error ``s`` and a
        sound-speed ratio error ``c_a / c - 1``: ``beta = -b``, ``kappa = 1/(1+s) - 1``, ``rho``."""
        return {
            "heading": -np.asarray(heading_bias, dtype=float),
            "dvl_scale": 1.0 / (1.0 + np.asarray(dvl_scale_error, dtype=float)) - 1.0,
            "range_scale": np.asarray(range_scale_error, dtype=float),
        }

    def select(self, values: dict[str, np.ndarray]) -> np.ndarray:
        """``(..., P)`` of the estimated parameters from a dict of all of them."""
        return np.stack([np.asarray(values[name], dtype=float) for name in self.names], -1)


NO_BIASES = BiasModel()
