"""Moving horizon estimation with an EKF arrival cost, eq. (19)-(22), batched over vehicles."""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from functools import lru_cache

import numpy as np

from estimators import ekf
from estimators.backends import FastBackend, IpoptBackend, make_backend
from estimators.biases import NO_BIASES, BiasModel
from estimators.constraints import Constraints
from estimators.measurements import Fixes, Motion, Ranges
from estimators.problem import RANGE_FIELDS, WindowArrays, WindowData, WindowProblem, range_block


def is_count(value) -> bool:
    """A whole number (int or numpy integer), not a bool or a float."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


@lru_cache(maxsize=256)
def window_problem(
    nodes: int, slots: int, fixes: bool, range_model: str, kinds: tuple, parameters: tuple = (), robust: bool = False
) -> WindowProblem:
    """One shared :class:`WindowProblem` per shape, so its symbolic parts are built once."""
    return WindowProblem(nodes, slots, fixes, range_model, kinds, parameters, robust)


class SolveStatus(IntEnum):
    """Per-vehicle outcome of the last MHE step."""

    OK = 0  #: the window problem converged; the estimate is the MHE's
    NOT_CONVERGED = 1  #: no convergence in the iteration cap; the estimate is the EKF's
    FAILED = 2  #: the solver failed (NaN, evaluation error); the estimate is the EKF's


@dataclass(frozen=True)
class EstimationProblemSpec:
    """What every window problem of an estimator shares.

    Attributes:
        slots: range slots per node ``J`` (0: no ranges).
        fixes: whether nodes may carry position fixes.
        range_model: ``"range"`` or ``"squared"`` (eq. 5).
        constraints: eq. (8) constraints.
        process_floor: m^2 added to each process covariance so that ``Q^-1`` exists.
        biases: the bias parameters shared by the window's nodes (:class:`BiasModel`).
        huber: Huber threshold on the normalized range residuals (``None``: least squares).
    """

    slots: int = 1
    fixes: bool = False
    range_model: str = "range"
    constraints: Constraints = Constraints()
    process_floor: float = 1e-6
    biases: BiasModel = NO_BIASES
    huber: float | None = None

    def __post_init__(self) -> None:
        if not is_count(self.slots) or self.slots < 0:
            raise ValueError(f"slots: must be an integer >= 0, got {self.slots}")
        ekf.check_range_model(self.range_model)
        if not isinstance(self.constraints, Constraints):
            raise ValueError("constraints: must be an estimators.Constraints")
        if not 0 < self.process_floor < np.inf:
            raise ValueError(f"process_floor: must be > 0, got {self.process_floor}")
        if not isinstance(self.biases, BiasModel):
            raise ValueError("biases: must be an estimators.BiasModel")
        if self.huber is not None and not 0 < self.huber < np.inf:
            raise ValueError(f"huber: must be a finite number > 0 or None, got {self.huber}")

    def problem(self, nodes: int) -> WindowProblem:
        kinds, names = self.constraints.kinds, self.biases.names
        return window_problem(nodes, self.slots, self.fixes, self.range_model, kinds, names, self.huber is not None)

    def node_inputs(self, batch: int, ranges: Ranges | None, fixes: Fixes | None):
        """Validated ranges and fixes of one node; absent ones become empty (all masked)."""
        if ranges is None and self.slots:
            ranges = Ranges.empty(batch, self.slots)
        if ranges is not None:
            if not self.slots or ranges.slots != self.slots:
                raise ValueError(f"ranges: expected {self.slots} slots, got {ranges.slots}")
            ekf.check_batch("ranges", ranges.batch, batch)
        if fixes is None and self.fixes:
            fixes = Fixes.empty(batch)
        if fixes is not None:
            if not self.fixes:
                raise ValueError("fixes: this estimator was built with fixes=False")
            ekf.check_batch("fixes", fixes.batch, batch)
        return ranges, fixes


def resolve_backend(backend: str | FastBackend | IpoptBackend) -> FastBackend | IpoptBackend:
    return make_backend(backend) if isinstance(backend, str) else backend


def solve_window(
    spec: EstimationProblemSpec, backend, data: WindowData | WindowArrays, guess: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Solve one window for all vehicles; ``guess`` (any shape with ``B`` rows) and the returned
    ``z`` hold ``2 n + P`` values per row (the nodes' positions, then the parameters); returns
    ``(z (B, 2 n + P), status (B,))``.

    Never raises for a numerical failure, and a failure stays in its row: a vehicle whose
    covariances are not positive definite is not solved, one whose solve fails (NaN, or the
    backend raising for it alone) is not converged, and both are ``FAILED``.
    """
    problem = spec.problem(data.nodes)
    params, ok = problem.pack_rows(data, spec.constraints, spec.process_floor, spec.huber)
    guess = guess.reshape(len(guess), -1)
    if ok.all():
        z, converged = _solve_rows(backend, problem, guess, params)
    else:
        z, converged = np.full(guess.shape, np.nan), np.zeros(len(guess), dtype=bool)
        if ok.any():
            z[ok], converged[ok] = _solve_rows(backend, problem, guess[ok], params[ok])
    failed = ~np.isfinite(z).all(axis=1)
    # plain ints: numpy converts them much faster than IntEnum members
    status = np.where(converged, int(SolveStatus.OK), int(SolveStatus.NOT_CONVERGED))
    status[failed] = SolveStatus.FAILED
    return z, status


def _solve_rows(backend, problem: WindowProblem, z0: np.ndarray, params: np.ndarray):
    """``backend.solve``'s ``(z, converged)``; if the backend raises for the batch, its halves
    are solved apart, down to single problems, so only a problem that raises alone is lost (NaN)."""
    try:
        result = backend.solve(problem, z0, params)
        return result.z, result.converged
    except (np.linalg.LinAlgError, FloatingPointError, RuntimeError):
        if len(z0) <= 1:
            return np.full(z0.shape, np.nan), np.zeros(len(z0), dtype=bool)
        half = len(z0) // 2
        first, second = (_solve_rows(backend, problem, z0[s], params[s]) for s in (np.s_[:half], np.s_[half:]))
        return np.concatenate([first[0], second[0]]), np.concatenate([first[1], second[1]])


class WindowRing:
    """The newest ``capacity`` nodes of an MHE in preallocated node-major ring buffers: a new
    node overwrites the oldest row, and :meth:`push` returns the window as :class:`WindowArrays`
    (views of the buffers, valid until the next push)."""

    def __init__(self, capacity: int, batch: int, slots: int, fixes: bool, states: int = 2) -> None:
        self.capacity = c = capacity
        f = capacity if fixes else 0
        self.prior_mean, self.prior_cov = np.zeros((c, batch, states)), np.zeros((c, batch, states, states))
        self.displacement, self.process_cov = np.zeros((c, batch, 2)), np.zeros((c, batch, 2, 2))
        self.ranges = np.zeros((c, batch, slots, len(RANGE_FIELDS)))
        self.fix_position, self.fix_cov, self.fix_mask = (
            np.zeros((f, batch, 2)),
            np.zeros((f, batch, 2, 2)),
            np.zeros((f, batch)),
        )
        self.count = 0  #: nodes pushed so far

    def push(
        self,
        prior_mean: np.ndarray,
        prior_cov: np.ndarray,
        motion: Motion | None,
        ranges: Ranges | None,
        used: np.ndarray,
        fixes: Fixes | None,
    ) -> WindowArrays:
        """Add a node: the filter's prediction there (positions and parameters: the arrival cost
        once it is the oldest), the motion that reached it, its ranges with the mask ``used``, its fixes."""
        row = self.count % self.capacity
        self.prior_mean[row], self.prior_cov[row] = prior_mean, prior_cov
        if motion is not None:
            self.displacement[row], self.process_cov[row] = motion.displacement, motion.covariance
        if ranges is not None:
            self.ranges[row] = range_block(ranges, used)
        if fixes is not None:
            self.fix_position[row], self.fix_cov[row], self.fix_mask[row] = fixes.position, fixes.covariance, fixes.mask
        self.count += 1
        nodes = min(self.count, self.capacity)
        first = (self.count - nodes) % self.capacity
        return WindowArrays(
            self.prior_mean[first],
            self.prior_cov[first],
            self.displacement,
            self.process_cov,
            self.ranges,
            self.fix_position,
            self.fix_cov,
            self.fix_mask,
            first,
            nodes,
        )


class MovingHorizonEstimator(ekf.AugmentedState):
    """Batched MHE with EKF arrival cost for slave positions, eq. (19)-(22).

    At step ``k`` the window holds nodes ``T_N = max(0, k - N + 1) ... k`` and the estimator
    solves eq. (20): the process and measurement terms of the window, subject to the
    constraints (eq. 8), plus the arrival cost (eq. 21) ``||X_T - X_bar_T||^2_{P_T^-1}``. While
    ``k < N`` the window starts at node 0 with the initial prior, which is the full-information
    problem (eq. 18).

    With ``biases`` the window also estimates the constant sensor errors ``theta`` of
    :class:`estimators.biases.BiasModel`, one set shared by every node of the window: each range
    and each motion of the window then informs all of them, which is what lets a window beat a
    filter that linearizes once. The arrival cost covers ``(X_T, theta)`` jointly, cross terms
    included.

    The arrival cost comes from an (augmented) EKF run alongside as a filter: at each node ``k``
    it predicts from the MHE's estimate of node ``k - 1`` and ``theta`` (eq. 9-10) and updates
    with node ``k``'s measurements (eq. 13-17). ``X_bar_T, P_T`` are that filter's *prediction*
    at ``T_N`` (``P_{T_N, T_N - 1}``), so node ``T_N``'s measurements, which are in the window,
    count once; the paper's eq. (22) takes the updated ``P_{T_N}``, which would count them twice.
    With a linear model and Kalman arrival cost the newest node equals the Kalman filter's estimate.

    Outliers: the filter's update gates them (``gate``). The window either keeps the filter's
    verdict (``huber=None``) or judges every heard range itself with a Huber loss at its own
    iterate (``huber``: the threshold on the normalized residual), so a range rejected against a
    poor prediction counts again once the window has moved, and a vehicle locked out by its gate
    comes back. The filter is also the fallback: a vehicle whose window does not converge gets the
    filter's updated estimate, and ``status`` says so.

    Parameters:
        mean: ``(B, 2)`` m, prior mean of node 0.
        cov: ``(B, 2, 2)`` m^2, prior covariance of node 0.
        window: ``N >= 1``, nodes in the window (the paper's 6).
        slots, fixes, range_model, constraints, process_floor, biases, huber: see
            :class:`EstimationProblemSpec`.
        backend: ``"fast"`` (compiled batched solver, default), ``"casadi"`` (IPOPT), or a
            backend instance.
        gate: optional chi-square gate (1 dof) on range innovations.

    Attributes:
        state, mean, parameters: ``(B, 2 + P)`` the newest node's positions and ``theta``, and their views.
        state_cov, cov, parameter_cov: the arrival filter's covariance at the newest node, and its blocks.
        status: ``(B,)`` :class:`SolveStatus` of the last step.
        trajectory: ``(B, n, 2)`` estimates of the nodes in the window (smoothed).
        used: ``(B, J)`` range slots of the newest node that passed the filter's gate.
        nis: ``(B, J)`` the filter's normalized innovations squared of the newest node's slots.
    """

    def __init__(
        self,
        mean,
        cov,
        *,
        window: int = 6,
        slots: int = 1,
        fixes: bool = False,
        range_model: str = "range",
        constraints: Constraints = Constraints(),
        backend: str | FastBackend | IpoptBackend = "fast",
        gate: float | None = None,
        process_floor: float = 1e-6,
        biases: BiasModel = NO_BIASES,
        huber: float | None = None,
    ) -> None:
        if not is_count(window) or window < 1:
            raise ValueError(f"window: must be an integer >= 1, got {window}")
        self.spec = EstimationProblemSpec(slots, fixes, range_model, constraints, process_floor, biases, huber)
        self.window, self.gate = int(window), ekf.check_gate(gate)
        self.backend = resolve_backend(backend)
        self.state, self.state_cov = ekf.augmented_prior(mean, cov, biases)
        b, n = self.batch, self.state.shape[1]
        self.status = np.full(b, SolveStatus.OK)
        self.used = np.zeros((b, self.spec.slots), dtype=bool)
        self.nis = np.full((b, self.spec.slots), np.nan)
        self._floor = np.zeros((n, n))
        self._floor[:2, :2] = self.spec.process_floor * np.eye(2)
        self._ring = WindowRing(self.window, b, self.spec.slots, self.spec.fixes, n)
        ranges, fixes = self.spec.node_inputs(b, None, None)
        self._ring.push(self.state, self.state_cov, None, ranges, self.used, fixes)  # node 0: the prior
        self.trajectory = self.mean[:, None, :].copy()

    def step(self, motion: Motion, ranges: Ranges | None = None, fixes: Fixes | None = None) -> np.ndarray:
        """Add node ``k`` reached by ``motion`` with its measurements; return ``(B, 2)`` estimates."""
        ekf.check_batch("motion", motion.batch, self.batch)
        ranges, fixes = self.spec.node_inputs(self.batch, ranges, fixes)
        spec = self.spec
        # the filter predicts from the MHE estimate, with the same process covariance as the window
        prior_mean, prior_cov = ekf.predict(self.state, self.state_cov, motion, spec.biases)
        prior_cov = prior_cov + self._floor
        post_mean, post_cov = prior_mean, prior_cov
        if ranges is not None:
            post_mean, post_cov, self.used, self.nis = ekf.update_ranges(
                post_mean, post_cov, ranges, spec.range_model, self.gate, spec.biases
            )
        if fixes is not None:
            post_mean, post_cov = ekf.update_fixes(post_mean, post_cov, fixes)
        window_mask = self.used if spec.huber is None or ranges is None else ranges.mask
        data = self._ring.push(prior_mean, prior_cov, motion, ranges, window_mask, fixes)
        nodes = data.nodes
        # warm start: the previous window's estimates of the nodes still in it, then the prediction
        kept = self.trajectory[:, self.trajectory.shape[1] - (nodes - 1) :]
        guess = np.concatenate([kept.reshape(self.batch, -1), prior_mean], 1)
        z, self.status = solve_window(spec, self.backend, data, guess)
        ok = self.status == int(SolveStatus.OK)
        self.state = np.where(ok[:, None], z[:, 2 * (nodes - 1) :], post_mean)
        positions = np.where(ok[:, None], z[:, : 2 * nodes], guess[:, : 2 * nodes]).reshape(self.batch, nodes, 2)
        positions[:, -1] = self.mean
        self.trajectory, self.state_cov = positions, post_cov
        return self.mean.copy()
