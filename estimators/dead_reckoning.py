"""Dead reckoning: integrate DVL speed and compass heading, eq. (1)-(2), (10)."""

from __future__ import annotations

import numpy as np

from estimators import ekf
from estimators.measurements import Motion


class DeadReckoning:
    """Batched dead reckoning with its (growing) covariance.

    Parameters:
        mean: ``(B, 2)`` m, initial positions.
        cov: ``(B, 2, 2)`` m^2, initial covariances, positive definite.

    Attributes:
        mean: ``(B, 2)`` ``X_{k+1} = X_k + Gamma(u_k)`` (eq. 2).
        cov: ``(B, 2, 2)`` ``P_{k+1} = P_k + F_u Q F_u^T`` (eq. 10 with ``F_x = I``).
    """

    def __init__(self, mean, cov) -> None:
        self.mean, self.cov = ekf.check_prior(mean, cov)

    @property
    def batch(self) -> int:
        return self.mean.shape[0]

    def step(self, motion: Motion) -> np.ndarray:
        ekf.check_batch("motion", motion.batch, self.batch)
        self.mean, self.cov = ekf.predict(self.mean, self.cov, motion)
        return self.mean
