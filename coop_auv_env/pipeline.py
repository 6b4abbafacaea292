"""Each slave's observation pipeline: dead reckoning, EKF and MHE, all slaves in one batched call.

One estimation node per env step, at the step's end. The MHE window therefore spans ``window``
env steps (decision intervals; in the realistic preset one acoustic cycle each); the sub-steps
of a decision interval are dead-reckoned into that step's :class:`estimators.Motion`, and every
range heard during the interval is moved to the node by the slave's own dead reckoning from its
reception time (the ``offset`` of :class:`estimators.Ranges`). With ``paired`` (the paper's
model, eq. 4-5) every node also carries the previous node's ranges moved forward by the step's
dead reckoning, so each ping is used twice (at its own node and the next), as the paper does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from coop_auv_env.config import EnvConfig
from estimators import (
    Constraints,
    DeadReckoning,
    ExtendedKalmanFilter,
    Motion,
    MovingHorizonEstimator,
    Ranges,
    make_backend,
    paired_ranges,
)

ESTIMATORS = ("dr", "ekf", "mhe")


def estimator_constraints(config: EnvConfig) -> Constraints:
    """The eq. (8) constraints the configuration switches on."""
    est, max_range = config.estimator, config.acoustic.max_range
    return Constraints(
        area=config.mission.area if est.constrain_area else None,
        noise_bound=est.noise_bound,
        max_range=max_range if est.constrain_max_range and np.isfinite(max_range) else None,
    )


@dataclass(frozen=True)
class Estimates:
    """Position estimates ``(S, 2)`` and covariances ``(S, 2, 2)`` by estimator name, per slave
    MHE ``status`` ``(S,)`` (:class:`estimators.SolveStatus`) and gated range slots ``used``."""

    mean: dict[str, np.ndarray]
    cov: dict[str, np.ndarray]
    status: np.ndarray
    used: np.ndarray


class SlavePipeline:
    """DR, EKF and MHE of every slave, fed the same motions and ranges.

    Parameters:
        config: the environment configuration (its ``estimator`` section and the modem range).
    """

    def __init__(self, config: EnvConfig) -> None:
        self.config = config
        self.constraints = estimator_constraints(config)
        self.backend = make_backend(config.estimator.backend)
        self.filters: dict[str, DeadReckoning | ExtendedKalmanFilter | MovingHorizonEstimator] = {}
        self.previous: Ranges | None = None

    def reset(self, mean: np.ndarray, cov: np.ndarray) -> Estimates:
        """Start every estimator from the same prior (the GPS fix before diving)."""
        est = self.config.estimator
        self.filters = {
            "dr": DeadReckoning(mean, cov),
            "ekf": ExtendedKalmanFilter(mean, cov, range_model=est.range_model, gate=est.gate),
            "mhe": MovingHorizonEstimator(
                mean,
                cov,
                window=est.window,
                slots=self.config.n_masters * (2 if est.paired else 1),
                range_model=est.range_model,
                constraints=self.constraints,
                backend=self.backend,
                gate=est.gate,
            ),
        }
        self.previous = Ranges.empty(len(mean), self.config.n_masters)
        return self.estimates()

    def step(self, motion: Motion, ranges: Ranges) -> Estimates:
        """Feed one step's motion and the ranges heard in it to every estimator."""
        if self.config.estimator.paired:
            ranges, self.previous = paired_ranges(ranges, self.previous, motion), ranges
        self.filters["dr"].step(motion)
        self.filters["ekf"].step(motion, ranges)
        self.filters["mhe"].step(motion, ranges)
        return self.estimates()

    def estimates(self) -> Estimates:
        mhe = self.filters["mhe"]
        return Estimates(
            mean={name: f.mean.copy() for name, f in self.filters.items()},
            cov={name: f.cov.copy() for name, f in self.filters.items()},
            status=mhe.status.copy(),
            used=mhe.used.copy(),
        )
