"""Flat infos: each agent's infos as float32 arrays with fixed keys and shapes.

``coop_auv_v0.parallel_env(info_format="flat")`` returns these instead of the nested infos, for
libraries that turn every info entry into a tensor (TorchRL's ``PettingZooWrapper`` builds its
specs from the infos of ``reset``). Every key is there at ``reset`` and at every step with the
same shape; what ``reset`` does not know yet (errors, rewards, pings) is NaN, as is a master not
heard. A nested level becomes an array axis in a fixed order:

| role | key | shape | axes |
|---|---|---|---|
| master | ``true_position``, ``navigation`` | (2,) | x, y (m) |
| master | ``mean_errors``, ``mean_nees`` | (3,) | ``dr``, ``ekf``, ``mhe`` |
| master | ``contact_fraction``, ``solver_fallbacks`` | () | |
| master | ``reward_terms`` | (5,) | :data:`coop_auv_env.rewards.REWARD_TERMS` |
| slave | ``true_position`` | (2,) | x, y (m) |
| slave | ``estimates``, ``covariances`` | (3, 2), (3, 2, 2) | ``dr``, ``ekf``, ``mhe`` |
| slave | ``errors``, ``nees`` | (3,) | ``dr``, ``ekf``, ``mhe`` |
| slave | ``nis`` | (2, M) | ``ekf``, ``mhe``; master |
| slave | ``parameters`` | (2, P) | ``ekf``, ``mhe``; the estimated bias parameters |
| slave | ``true_parameters`` | (3 + 2 M,) | :data:`estimators.biases.PARAMETERS`, each master's drift |
| slave | ``solver_status`` | () | :class:`estimators.SolveStatus` value |
| slave | ``ranges_used`` | (J,) | the MHE's range slot (J = M, 2 M with ``paired``): 1 used, 0 not |
| slave | ``mission_progress`` | () | m along its mission path |

The nested infos of the same step stay on ``env.rich_infos`` (with ``measurements``, which has
no fixed shape and is left out of the flat infos).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from coop_auv_env.pipeline import ESTIMATORS
from coop_auv_env.rewards import REWARD_TERMS
from estimators import SolveStatus
from estimators.biases import PARAMETERS, drift_names

FILTERS = ("ekf", "mhe")  #: the estimators with bias parameters and innovations


@dataclass(frozen=True)
class Field:
    """One flat key: the keys of each nested level in axis order, then the innermost value's shape."""

    levels: tuple[tuple[str, ...], ...] = ()
    leaf: tuple[int, ...] = ()
    encode: Callable | None = None  #: applied to a non-numeric value first

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(map(len, self.levels)) + self.leaf


def layout(masters: Sequence[str], bias_names: Sequence[str], slots: int) -> dict[str, dict[str, Field]]:
    """The flat keys of a ``"master"`` and of a ``"slave"``."""
    by_estimator, masters, bias_names = (ESTIMATORS,), tuple(masters), tuple(bias_names)
    master = {
        "true_position": Field(leaf=(2,)),
        "navigation": Field(leaf=(2,)),
        "mean_errors": Field(by_estimator),
        "mean_nees": Field(by_estimator),
        "contact_fraction": Field(),
        "reward_terms": Field((REWARD_TERMS,)),
        "solver_fallbacks": Field(),
    }
    slave = {
        "true_position": Field(leaf=(2,)),
        "estimates": Field(by_estimator, (2,)),
        "covariances": Field(by_estimator, (2, 2)),
        "errors": Field(by_estimator),
        "nees": Field(by_estimator),
        "nis": Field((FILTERS, masters)),
        "parameters": Field((FILTERS, bias_names)),
        "true_parameters": Field((PARAMETERS + drift_names(len(masters)),)),
        "solver_status": Field(encode=lambda name: SolveStatus[name].value),
        "ranges_used": Field(leaf=(slots,)),
        "mission_progress": Field(),
    }
    return {"master": master, "slave": slave}


def flatten(info: Mapping, fields: Mapping[str, Field]) -> dict[str, np.ndarray]:
    """One agent's nested ``info`` as the arrays of ``fields`` (NaN where absent)."""
    return {name: _array(info.get(name), field) for name, field in fields.items()}


def _array(value, field: Field) -> np.ndarray:
    out = np.full(field.shape, np.nan, np.float32)
    if value is not None:
        _fill(out, value if field.encode is None else field.encode(value), field.levels)
    return out


def _fill(out: np.ndarray, value, levels: tuple[tuple[str, ...], ...]) -> None:
    if not levels:
        out[...] = value
        return
    for k, key in enumerate(levels[0]):
        if key in value:
            _fill(out[k, ...], value[key], levels[1:])
