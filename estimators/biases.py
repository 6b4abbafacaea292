"""Constant per-vehicle sensor errors estimated as parameters ``theta`` (the bias-aware model).

A slave's dead reckoning and ranges carry errors that are constant over an episode: a compass
bias, a DVL scale factor and the error of the assumed sound speed. The bias-aware estimators
carry them as parameters ``theta``, in this order, each switched on by a prior sigma:

- ``heading``: the correction ``beta`` (rad) that turns the measured heading into the true one;
- ``dvl_scale``: ``kappa``, the true displacement is ``(1 + kappa)`` times the measured one;
- ``range_scale``: ``rho``, a heard range is ``(1 + rho)`` times the true slant distance.

Process model (eq. 2 with the corrections): ``X_{k+1} = X_k + (1 + kappa) R(beta) Gamma_k + w_k``;
range model (eq. 4): ``z = (1 + rho) |X - (1 + kappa) R(beta) o - a|_slant + v``
(:func:`estimators.models.range_residual`). A compass reading ``phi + b``, a DVL reading
``(1 + s) v`` and an assumed sound speed ``c_a`` for the true ``c`` give ``beta = -b``,
``kappa = 1 / (1 + s) - 1``, ``rho = c_a / c - 1`` (:meth:`BiasModel.true_values`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

PARAMETERS = ("heading", "dvl_scale", "range_scale")


@dataclass(frozen=True)
class BiasModel:
    """Which parameters are estimated and their priors ``theta ~ N(0, diag(sigma^2))``.

    Attributes:
        heading: rad, prior sigma of ``beta`` (``0``: not estimated).
        dvl_scale: prior sigma of ``kappa`` (``0``: not estimated).
        range_scale: prior sigma of ``rho`` (``0``: not estimated).
        random_walk: each parameter's random-walk variance per estimation step, as a fraction of
            its prior variance (``0``: constant). Only the filters use it; inside an MHE window
            the parameters are constant (shared by every node).
    """

    heading: float = 0.0
    dvl_scale: float = 0.0
    range_scale: float = 0.0
    random_walk: float = 0.0

    def __post_init__(self) -> None:
        for name in (*PARAMETERS, "random_walk"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not 0 <= value < math.inf:
                raise ValueError(f"{name}: must be a finite number >= 0, got {value!r}")
            object.__setattr__(self, name, float(value))

    @property
    def names(self) -> tuple[str, ...]:
        """The estimated parameters, in :data:`PARAMETERS` order."""
        return tuple(name for name in PARAMETERS if getattr(self, name) > 0)

    @property
    def size(self) -> int:
        """``P``, the number of estimated parameters."""
        return len(self.names)

    @property
    def index(self) -> tuple[int, int, int]:
        """Position of ``heading``, ``dvl_scale``, ``range_scale`` in ``theta`` (``-1``: not estimated)."""
        names = self.names
        return tuple(names.index(n) if n in names else -1 for n in PARAMETERS)

    @property
    def sigmas(self) -> np.ndarray:
        return np.array([getattr(self, name) for name in self.names])

    def prior_cov(self) -> np.ndarray:
        """``(P, P)`` prior covariance of ``theta``."""
        return np.diag(self.sigmas**2)

    def walk_cov(self) -> np.ndarray:
        """``(P, P)`` random-walk covariance of one estimation step."""
        return self.random_walk * self.prior_cov()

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
