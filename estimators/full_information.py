"""Full-information estimation over the whole history, eq. (18): the reference for the MHE."""

from __future__ import annotations

import numpy as np

from estimators import ekf
from estimators.backends import FastBackend, IpoptBackend
from estimators.biases import NO_BIASES, BiasModel
from estimators.constraints import Constraints
from estimators.measurements import Fixes, Motion, Ranges
from estimators.mhe import EstimationProblemSpec, resolve_backend, solve_window
from estimators.problem import WindowData


class FullInformationEstimator:
    """Batched full-information (MAP) estimate of every node, eq. (18), with constraints (8).

    Nodes are added with :meth:`step` (as for the MHE, node 0 is the prior) and the whole
    history is solved by :meth:`solve`. The cost grows with the history: this is the offline
    reference, not an online estimator.

    Parameters:
        mean, cov: ``(B, 2)``, ``(B, 2, 2)`` prior of node 0 (``X_hat_0``, ``P_0``).
        slots, fixes, range_model, constraints, process_floor, biases, huber: see
            :class:`estimators.mhe.EstimationProblemSpec`.
        backend: ``"casadi"`` (IPOPT, default) or ``"fast"``.

    Attributes:
        parameters: ``(B, P)`` the bias parameters of the last :meth:`solve` (``biases.names`` order).
    """

    def __init__(
        self,
        mean,
        cov,
        *,
        slots: int = 1,
        fixes: bool = False,
        range_model: str = "range",
        constraints: Constraints = Constraints(),
        backend: str | FastBackend | IpoptBackend = "casadi",
        process_floor: float = 1e-6,
        biases: BiasModel = NO_BIASES,
        huber: float | None = None,
    ) -> None:
        self.spec = EstimationProblemSpec(slots, fixes, range_model, constraints, process_floor, biases, huber)
        self.backend = resolve_backend(backend)
        self.mean, self.cov = ekf.check_prior(mean, cov)
        self._prior = ekf.augmented_prior(mean, cov, biases)  # positions and parameters, for the problem
        self.parameters = self._prior[0][:, 2:].copy()
        ranges, node_fixes = self.spec.node_inputs(self.batch, None, None)
        self._motions: list[Motion] = []
        self._ranges: list[Ranges | None] = [ranges]
        self._fixes: list[Fixes | None] = [node_fixes]

    @property
    def batch(self) -> int:
        return self.mean.shape[0]

    @property
    def nodes(self) -> int:
        return len(self._ranges)

    def step(self, motion: Motion, ranges: Ranges | None = None, fixes: Fixes | None = None) -> None:
        """Append the node reached by ``motion`` and its measurements."""
        ekf.check_batch("motion", motion.batch, self.batch)
        ranges, fixes = self.spec.node_inputs(self.batch, ranges, fixes)
        self._motions.append(motion)
        self._ranges.append(ranges)
        self._fixes.append(fixes)

    def solve(self, guess: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Solve eq. (18); returns ``(trajectory (B, n, 2), status (B,))`` and keeps the parameters.

        ``guess``: ``(B, n, 2)`` positions, default dead reckoning from the prior mean; the
        parameters start at their prior mean.
        """
        if guess is None:
            steps = [np.zeros((self.batch, 2))] + [m.displacement for m in self._motions]
            guess = self.mean[:, None] + np.cumsum(np.stack(steps, 1), axis=1)
        guess = np.concatenate([np.asarray(guess, dtype=float).reshape(self.batch, -1), self._prior[0][:, 2:]], 1)
        data = WindowData(
            *self._prior,
            self._motions,
            self._ranges if self.spec.slots else None,
            self._fixes if self.spec.fixes else None,
        )
        z, status, _ = solve_window(self.spec, self.backend, data, guess)
        self.parameters = z[:, 2 * self.nodes :]
        return z[:, : 2 * self.nodes].reshape(self.batch, self.nodes, 2), status
