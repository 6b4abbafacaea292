"""Moving horizon estimation with an EKF arrival cost, eq. (19)-(22), batched over vehicles."""

from __future__ import annotations

from dataclasses import dataclass, replace
from enum import IntEnum
from functools import lru_cache

import numpy as np
from scipy.stats import chi2

from estimators import ekf
from estimators.backends import FastBackend, IpoptBackend, make_backend
from estimators.biases import NO_BIASES, BiasModel
from estimators.constraints import Constraints
from estimators.measurements import Fixes, Motion, Ranges, is_count
from estimators.problem import RANGE_FIELDS, WindowArrays, WindowData, WindowProblem, range_block


@lru_cache(maxsize=256)
def window_problem(
    nodes: int, slots: int, fixes: bool, range_model: str, kinds: tuple, parameters: tuple = (), robust: bool = False
) -> WindowProblem:
    """One shared :class:`WindowProblem` per shape, so its symbolic parts are built once."""
    return WindowProblem(nodes, slots, fixes, range_model, kinds, parameters, robust)


class SolveStatus(IntEnum):
    """Per-vehicle outcome of the last MHE step."""

    OK = 0  #: the window problem converged; the estimate is the MHE's
    NOT_CONVERGED = 1  #: no convergence in the iteration cap; the estimate is the newest node's filter's
    FAILED = 2  #: the solver failed (NaN, evaluation error); the estimate is the newest node's filter's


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
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Solve one window for all vehicles; ``guess`` (any shape with ``B`` rows) and the returned
    ``z`` hold ``2 n + P`` values per row (the nodes' positions, then the parameters); returns
    ``(z (B, 2 n + P), status (B,), cost (B,))``, ``cost`` the window's ``r^T r / 2`` at ``z``.

    Never raises for a numerical failure, and a failure stays in its row: a vehicle whose
    covariances are not positive definite is not solved, one whose solve fails (NaN, or the
    backend raising for it alone) is not converged, and both are ``FAILED``.
    """
    problem = spec.problem(data.nodes)
    params, ok = problem.pack_rows(data, spec.constraints, spec.process_floor, spec.huber)
    guess = guess.reshape(len(guess), -1)
    if ok.all():
        z, converged, cost = _solve_rows(backend, problem, guess, params)
    else:
        z, converged, cost = np.full(guess.shape, np.nan), np.zeros(len(guess), dtype=bool), np.full(len(guess), np.nan)
        if ok.any():
            z[ok], converged[ok], cost[ok] = _solve_rows(backend, problem, guess[ok], params[ok])
    failed = ~np.isfinite(z).all(axis=1)
    # plain ints: numpy converts them much faster than IntEnum members
    status = np.where(converged, int(SolveStatus.OK), int(SolveStatus.NOT_CONVERGED))
    status[failed] = SolveStatus.FAILED
    return z, status, cost


def _solve_rows(backend, problem: WindowProblem, z0: np.ndarray, params: np.ndarray):
    """``backend.solve``'s ``(z, converged, cost)``; if the backend raises for the batch, its
    halves are solved apart, down to single problems, so only a problem that raises alone is lost (NaN)."""
    try:
        result = backend.solve(problem, z0, params)
        return result.z, result.converged, result.cost
    except (np.linalg.LinAlgError, FloatingPointError, RuntimeError):
        if len(z0) <= 1:
            return np.full(z0.shape, np.nan), np.zeros(len(z0), dtype=bool), np.full(len(z0), np.nan)
        half = len(z0) // 2
        parts = [_solve_rows(backend, problem, z0[s], params[s]) for s in (np.s_[:half], np.s_[half:])]
        return tuple(np.concatenate([a, b]) for a, b in zip(*parts))


_QUANTILES = chi2.isf(1e-3, np.arange(1, 1025))  #: chi-square 99.9 % quantiles for 1 ... 1024 dof
_TRUST_QUANTILE = _QUANTILES[1]  #: 2 dof


def plausible_cost(measurements: np.ndarray) -> np.ndarray:
    """Half the 99.9 % quantile of ``2 cost`` of windows with ``measurements`` scalar
    measurements: chi-square with that many degrees of freedom (the arrival and process residuals
    are as many as the unknowns, so the measurements are the redundancy)."""
    dof = np.maximum(np.asarray(measurements, dtype=int), 1)
    tabulated = dof <= len(_QUANTILES)
    if tabulated.all():
        return _QUANTILES[dof - 1] / 2
    return np.where(tabulated, _QUANTILES[np.minimum(dof, len(_QUANTILES)) - 1], chi2.isf(1e-3, dof)) / 2


class WindowRing:
    """The newest ``window`` nodes of an MHE in preallocated node-major ring buffers: a new node
    overwrites the oldest row; :meth:`window_arrays` gives the window as :class:`WindowArrays`
    (views of the buffers, valid until the next push)."""

    def __init__(self, window: int, batch: int, slots: int, fixes: bool) -> None:
        self.capacity = c = window
        f = c if fixes else 0
        self.displacement, self.process_cov = np.zeros((c, batch, 2)), np.zeros((c, batch, 2, 2))
        self.ranges = np.zeros((c, batch, slots, len(RANGE_FIELDS)))
        self.fix_position, self.fix_cov, self.fix_mask = (
            np.zeros((f, batch, 2)),
            np.zeros((f, batch, 2, 2)),
            np.zeros((f, batch)),
        )
        self.measurements: list = [(None, None)] * c  #: each node's ``(Ranges with the window's mask, Fixes)``
        self.count = 0  #: nodes pushed so far

    def row(self, node: int) -> int:
        """The buffer row of node ``node`` (one of the newest ``window``)."""
        return node % self.capacity

    def push(self, motion: Motion | None, ranges: Ranges | None, used: np.ndarray, fixes: Fixes | None) -> None:
        """Add a node: the motion that reached it, its ranges with the mask ``used``, its fixes."""
        row = self.row(self.count)
        if motion is not None:
            self.displacement[row], self.process_cov[row] = motion.displacement, motion.covariance
        if ranges is not None:
            self.ranges[row] = range_block(ranges, used)
            ranges = ranges.with_mask(used)
        if fixes is not None:
            self.fix_position[row], self.fix_cov[row], self.fix_mask[row] = fixes.position, fixes.covariance, fixes.mask
        self.measurements[row] = ranges, fixes
        self.count += 1

    def absorb(self, node: int) -> None:
        """Take node ``node``'s measurements out of the window (the arrival cost now holds them)."""
        row = self.row(node)
        self.ranges[row, :, :, RANGE_FIELDS.index("mask")] = 0.0
        if len(self.fix_mask):
            self.fix_mask[row] = 0.0

    def window_arrays(self, arrival_mean: np.ndarray, arrival_cov: np.ndarray) -> WindowArrays:
        """The newest ``capacity`` nodes with the arrival cost of the first one."""
        nodes = min(self.count, self.capacity)
        return WindowArrays(
            arrival_mean,
            arrival_cov,
            self.displacement,
            self.process_cov,
            self.ranges,
            self.fix_position,
            self.fix_cov,
            self.fix_mask,
            self.row(self.count - nodes),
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

    The arrival cost ``X_bar_T, P_T`` is an (augmented) EKF's estimate at ``T_N`` *updated*
    with node ``T_N``'s measurements, as in eq. (22); those measurements are then not in the
    window, so that each counts once. (Before the window is full its first node is node 0, which
    has no measurements: the prior is the arrival cost, and the window is the full-information
    problem.) That filter runs ``N - 1`` nodes behind the newest: when node ``T_N`` becomes the
    window's first node, the filter steps from ``T_N - 1`` to it (eq. 9-17), its range and motion
    models linearized at the last window's estimates of both and of ``theta`` (unless they fail a
    chi-square test against the filter's own prediction). The window's estimate only chooses where the
    filter linearizes; it never becomes the filter's mean, so one poor window does not come back
    as a poor arrival cost ``N`` steps later. With a linear model the arrival cost is the Kalman
    filter's, and the newest node equals the Kalman filter's estimate.

    Ranges received part-way through a step (``Ranges.fraction``) measure the slave between two
    nodes (:func:`estimators.models.receiver_node`); the window holds both, and the filters keep
    the previous node as a delayed state (:func:`estimators.ekf.predict_update`).

    A second filter runs at the newest node: it steps from the MHE's estimate of node ``k - 1``
    with node ``k``'s measurements. It gates the ranges, gives the reported covariance
    ``state_cov``, and is the fallback.

    Outliers: the filter's update gates them (``gate``). The window either keeps the filter's
    verdict (``huber=None``) or judges every heard range itself with a Huber loss at its own
    iterate (``huber``: the threshold on the normalized residual), so a range rejected against a
    poor prediction counts again once the window has moved, and a vehicle locked out by its gate
    comes back; the lagging filter then weighs each range of a leaving node as the window's loss
    did at its estimate (the Huber weight ``min(1, c / |r|)``, as a variance ``sigma^2 / w``).
    With the gate, ``readmit_after`` lets the newest node's filter re-admit a slot's range that
    ends a run of rejections agreeing with one another (:class:`estimators.ekf.RejectionRuns`);
    the position variance it adds to node ``k - 1`` goes into the window's and the lagging
    filter's process noise of the step into that node, so all three may follow the range. The
    newest node's filter is also the fallback: a vehicle whose window does not converge gets the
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
        readmit_after: re-admit the last of this many rejected ranges of a slot in a row that agree
            with one another (:class:`estimators.ekf.RejectionRuns`; default ``None``, never).

    Attributes:
        state, mean, parameters: ``(B, 2 + P)`` the newest node's positions and ``theta``, and their views.
        state_cov, cov, parameter_cov: the newest node's filter's covariance, and its blocks.
        status: ``(B,)`` :class:`SolveStatus` of the last step.
        trajectory: ``(B, n, 2)`` estimates of the nodes in the window (smoothed).
        used: ``(B, J)`` range slots of the newest node that passed the filter's gate.
        nis: ``(B, J)`` the filter's normalized innovations squared of the newest node's slots.
        inflation: ``(B,)`` m^2, the position variance its re-admitted ranges added to node
            ``k - 1`` in the last step (0 where none).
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
        readmit_after: int | None = None,
        process_floor: float = 1e-6,
        biases: BiasModel = NO_BIASES,
        huber: float | None = None,
    ) -> None:
        if not is_count(window) or window < 1:
            raise ValueError(f"window: must be an integer >= 1, got {window}")
        self.spec = EstimationProblemSpec(slots, fixes, range_model, constraints, process_floor, biases, huber)
        self.window, self.gate = int(window), ekf.check_gate(gate)
        self.runs = ekf.RejectionRuns(readmit_after, biases, range_model)
        self.backend = resolve_backend(backend)
        self.state, self.state_cov = ekf.augmented_prior(mean, cov, biases)
        b = self.batch
        self.status = np.full(b, SolveStatus.OK)
        self.used = np.zeros((b, self.spec.slots), dtype=bool)
        self.nis = np.full((b, self.spec.slots), np.nan)
        self.inflation = np.zeros(b)
        self._ring = WindowRing(self.window, b, self.spec.slots, self.spec.fixes)
        ranges, fixes = self.spec.node_inputs(b, None, None)
        self._ring.push(None, ranges, self.used, fixes)  # node 0: no measurements, the prior its arrival cost
        self._arrival = self.state, self.state_cov  #: the lagging filter at the window's first node
        self.trajectory = self.mean[:, None, :].copy()

    def step(self, motion: Motion, ranges: Ranges | None = None, fixes: Fixes | None = None) -> np.ndarray:
        """Add node ``k`` reached by ``motion`` with its measurements; return ``(B, 2)`` estimates."""
        ekf.check_batch("motion", motion.batch, self.batch)
        ranges, fixes = self.spec.node_inputs(self.batch, ranges, fixes)
        spec = self.spec

        # the newest node's filter steps from the MHE estimate, with the window's process covariance
        def newest(readmit):
            return self._filter_step(self.state, self.state_cov, motion, ranges, fixes, self.gate, readmit=readmit)

        post_mean, post_cov, used, nis, _, self.inflation = (
            newest(None) if ranges is None else self.runs.update(newest, ranges)
        )
        if ranges is not None:
            self.used, self.nis = used, nis
        window_mask = self.used if spec.huber is None or ranges is None else ranges.mask
        if self.inflation.any():
            self._inflate_previous(self.inflation)
        self._ring.push(motion, ranges, window_mask, fixes)
        if self._ring.count > self.window:  # node T_N - 1 left the window
            self._advance_arrival(post_mean)
        data = self._ring.window_arrays(*self._arrival)
        nodes = data.nodes
        # warm start: the previous window's estimates of the nodes still in it, then the filter's
        kept = self.trajectory[:, self.trajectory.shape[1] - (nodes - 1) :]
        guess = np.concatenate([kept.reshape(self.batch, -1), post_mean], 1)
        z, self.status, cost = solve_window(spec, self.backend, data, guess)
        self._second_start(data, z, cost)
        ok = self.status == int(SolveStatus.OK)
        self.state = np.where(ok[:, None], z[:, 2 * (nodes - 1) :], post_mean)
        positions = np.where(ok[:, None], z[:, : 2 * nodes], guess[:, : 2 * nodes]).reshape(self.batch, nodes, 2)
        positions[:, -1] = self.mean
        self.trajectory, self.state_cov = positions, post_cov
        return self.mean.copy()

    def _inflate_previous(self, variance: np.ndarray) -> None:
        """Add ``variance`` ``(B,)`` m^2 to node ``k - 1``'s position, as the newest node's filter
        did on re-admitting a range (:func:`estimators.ekf.update_ranges`): to the process
        covariance of the step into it, for the window and the lagging filter, or to the arrival
        cost if node ``k - 1`` is the window's first node (before node ``k`` is pushed)."""
        ring, extra = self._ring, variance[:, None, None] * np.eye(2)
        previous = ring.count - 1
        if previous == max(0, ring.count - self.window):
            mean, cov = self._arrival
            cov = cov.copy()
            cov[:, :2, :2] += extra
            self._arrival = mean, cov
        else:
            ring.process_cov[ring.row(previous)] += extra

    def _trusted_point(self, previous: np.ndarray, current: np.ndarray, motion: Motion):
        """The lagging filter's linearization point: the window's estimates ``(previous (B, 2),
        current (B, 2 + P))`` where ``current``'s position passes a chi-square test (99.9 %, 2
        dof) against the filter's own prediction, else the filter's own mean and prediction (a
        window that left for a far minimum must not steer the filter there)."""
        mean, cov = self._arrival
        predicted, predicted_cov = ekf.predict(mean, cov, motion, self.spec.biases)
        (a, b), (_, d) = np.moveaxis(predicted_cov[:, :2, :2], (1, 2), (0, 1))
        x, y = np.moveaxis(current[:, :2] - predicted[:, :2], 1, 0)
        det = a * d - b * b
        with np.errstate(divide="ignore", invalid="ignore"):  # a broken row is untrusted, never raises
            distance = (d * x * x - 2 * b * x * y + a * y * y) / det
        trusted = ((det > 0) & (distance <= _TRUST_QUANTILE))[:, None]
        return np.where(trusted, previous, mean[:, :2]), np.where(trusted, current, predicted)

    def _second_start(self, data: WindowArrays, z: np.ndarray, cost: np.ndarray) -> None:
        """Solve again, from dead reckoning from the arrival cost, the windows whose solve failed
        or whose cost fails its chi-square test (:func:`plausible_cost`), and keep the better
        solution (in ``z``, ``cost`` and ``status``, in place). Range-only windows have mirror
        minima, and a warm start from the last window can stay in one of them."""
        nodes = [(data.first + i) % len(data.ranges) for i in range(data.nodes)]
        counts = data.ranges[nodes, ..., RANGE_FIELDS.index("mask")].sum(axis=(0, 2))
        if len(data.fix_mask):
            counts = counts + 2 * data.fix_mask[nodes].sum(axis=0)
        rows = np.flatnonzero((self.status != int(SolveStatus.OK)) | ~(cost <= plausible_cost(counts)))
        if not len(rows):
            return
        part = data.rows(rows)
        z2, status2, cost2 = solve_window(self.spec, self.backend, part, self._dead_reckoning(part))
        better = (status2 == int(SolveStatus.OK)) & ((self.status[rows] != int(SolveStatus.OK)) | (cost2 < cost[rows]))
        keep = rows[better]
        z[keep], cost[keep], self.status[keep] = z2[better], cost2[better], status2[better]

    def _dead_reckoning(self, data: WindowArrays) -> np.ndarray:
        """``(B, 2 n + P)``: the window's nodes dead-reckoned from the arrival mean with its ``theta``."""
        start, theta = data.arrival_mean[:, :2], data.arrival_mean[:, 2:]
        nodes = [start]
        for i in range(1, data.nodes):
            row = (data.first + i) % len(data.displacement)
            step, _ = ekf.corrected_motion(theta, data.displacement[row], self.spec.biases)
            nodes.append(nodes[-1] + step)
        return np.concatenate(nodes + [theta], 1)

    def _filter_step(self, mean, cov, motion, ranges, fixes, gate, linearization=None, readmit=None):
        """A filter's step, :func:`estimators.ekf.predict_update` with the window's process floor,
        then the fixes: an :class:`estimators.ekf.FilterUpdate` (its range fields ``None`` and no
        inflation without ranges)."""
        spec = self.spec
        if ranges is None:
            mean, cov = ekf.predict(mean, cov, motion, spec.biases)
            cov[:, :2, :2] += spec.process_floor * np.eye(2)
            update = ekf.FilterUpdate(mean, cov, None, None, None, np.zeros(len(mean)))
        else:
            args = spec.range_model, gate, spec.biases, spec.process_floor, linearization, readmit
            update = ekf.predict_update(mean, cov, motion, ranges, *args)
        if fixes is not None:
            mean, cov = ekf.update_fixes(update.mean, update.cov, fixes)
            update = update._replace(mean=mean, cov=cov)
        return update

    def _advance_arrival(self, newest: np.ndarray) -> None:
        """Step the lagging filter from node ``T_N - 1``, which just left the window, to the new
        first node ``T_N`` with its motion and measurements, linearized at the last window's
        estimates of both (``newest``, the newest node's filter, for ``T_N`` when ``N = 1``), and
        take ``T_N``'s measurements out of the window."""
        ring, spec = self._ring, self.spec
        first = ring.count - self.window
        row = ring.row(first)
        ranges, fixes = ring.measurements[row]
        motion = Motion(ring.displacement[row], ring.process_cov[row])
        current = self.trajectory[:, 1] if self.trajectory.shape[1] > 1 else newest[:, :2]
        point = self._trusted_point(self.trajectory[:, 0], np.concatenate([current, self.parameters], 1), motion)
        if ranges is not None and spec.huber is not None:  # the window's verdict: weight min(1, c / |r|)
            r = ekf.receiver_residuals(*point, motion, ranges, spec.range_model, spec.biases)
            ranges = replace(ranges, sigma=ranges.sigma * np.sqrt(np.fmax(1.0, np.abs(r) / spec.huber)))
        self._arrival = self._filter_step(*self._arrival, motion, ranges, fixes, None, point)[:2]
        ring.absorb(first)
