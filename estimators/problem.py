"""The estimation problem over a window of nodes as one CasADi description (eq. 18, 20-21).

Both solver backends (IPOPT and the fast batched solver) are built from this one description, so
they solve the same problem with the same constraints. Decision variables are the node positions
``z = (X_0, ..., X_{n-1}, theta)``, with the bias parameters ``theta`` (:mod:`estimators.biases`,
none by default) shared by every node; the process noise ``w_i = X_{i+1} - X_i - g(theta,
Gamma(u_i))`` is implied, ``g = (1 + kappa) R(beta) Gamma``.

Cost (``1/2`` the squared norm of the residual vector)::

    ||(X_0, theta) - (X_bar, theta_bar)||^2_{P^-1}       arrival cost, eq. (21) (the prior for FIE)
    + sum_i ||X_{i+1} - X_i - g(theta, Gamma(u_i))||^2_{Q^-1}  process, eq. (2)
    + sum_{i,j} rho((h(X_rx, theta) - z_ij) / sigma_ij)     ranges, eq. (5); rho: square or Huber
    + sum_i ||X_i - fix_i||^2_{R^-1}                      position fixes

with ``X_rx = X_i - (1 - alpha_ij) w_i`` the slave where ping ``ij`` was heard, a fraction
``alpha_ij`` into the step that reached node ``i`` (:func:`estimators.models.receiver_node`; at
node 0, and for ``alpha = 1``, ``X_i`` itself).

Constraints ``g(z) <= 0`` (eq. 8), each scaled to metres: the operating area, the bound on
``||w_i||_{Q^-1}`` and range consistency (heard slant distance at most the modem range).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property, lru_cache
from typing import NamedTuple

import casadi as ca
import numpy as np
from numba import njit

from estimators.biases import PARAMETERS, check_names, slot_master
from estimators.constraints import Constraints
from estimators.ekf import check_range_model
from estimators.measurements import Fixes, Motion, Ranges
from estimators.models import (
    Corrections,
    corrected,
    range_residual,
    receiver_node,
    slot_anchor,
    slot_offset,
    squared_slant_range,
)

RANGE_FIELDS = (
    "range",
    "sigma",
    "anchor_x",
    "anchor_y",
    "depth_difference",
    "offset_x",
    "offset_y",
    "fraction",
    "mask",
    "travelled",
)


@njit(cache=True)
def _put_sqrt_information(out, b, k, a, c, d) -> bool:
    """Write the upper-triangular ``L`` with ``L^T L = cov^-1`` of ``cov = [[a, c], [c, d]]``
    row-major at ``out[b, k : k + 4]``; ``False`` (and NaN written) unless ``cov`` is positive
    definite.

    With determinant ``D``: ``L = [[sqrt(d / D), -c / sqrt(d D)], [0, 1 / sqrt(d)]]``.
    """
    det = a * d - c * c
    if not (d > 0 and det > 0):
        for t in range(4):
            out[b, k + t] = np.nan
        return False
    root_d = np.sqrt(d)
    out[b, k], out[b, k + 1] = np.sqrt(d / det), -c / (root_d * np.sqrt(det))
    out[b, k + 2], out[b, k + 3] = 0.0, 1.0 / root_d
    return True


@njit(cache=True)
def _put_joint_sqrt_information(out, b, k, cov) -> bool:
    """Write ``L = C^-1`` row-major at ``out[b, k : k + n^2]``, with ``C`` the lower Cholesky factor
    of the ``(n, n)`` ``cov`` (so ``L^T L = cov^-1``); ``False`` (and NaN written) unless ``cov`` is
    positive definite. (The ``n = 2`` arrival of a window without parameters keeps
    :func:`_put_sqrt_information`'s upper-triangular factor, so its results are as before.)"""
    n = cov.shape[0]
    chol = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1):
            v = cov[i, j]
            for m in range(j):
                v -= chol[i, m] * chol[j, m]
            if i == j:
                if not v > 0:
                    for t in range(n * n):
                        out[b, k + t] = np.nan
                    return False
                chol[i, i] = np.sqrt(v)
            else:
                chol[i, j] = v / chol[j, j]
    for col in range(n):  # forward substitution, C L = I, column by column
        for i in range(n):
            v = 1.0 if i == col else 0.0
            for m in range(i):
                v -= chol[i, m] * out[b, k + m * n + col]
            out[b, k + i * n + col] = v / chol[i, i]
    return True


@njit(cache=True)
def _pack_rows(out, arrival_mean, arrival_cov, displacement, process_cov, floor, ranges, fixes, tail, first, nodes):
    """Fill each row of ``out`` in :attr:`WindowProblem.segments` order from node-major ring
    buffers (see :class:`WindowArrays`); ``fixes`` is ``(position, covariance, mask)``.
    Returns the ``(B,)`` rows whose covariances are all positive definite. (Scalar indexing
    only: array views in the loops would cost more than the copying.)"""
    fix_position, fix_cov, fix_mask = fixes
    rows, slots, fields = ranges.shape[0], ranges.shape[2], ranges.shape[3]
    rows_ok, n_a = np.empty(out.shape[0], dtype=np.bool_), arrival_mean.shape[1]
    for b in range(out.shape[0]):
        for i in range(n_a):
            out[b, i] = arrival_mean[b, i]
        if n_a == 2:
            ok = _put_sqrt_information(out, b, 2, arrival_cov[b, 0, 0], arrival_cov[b, 0, 1], arrival_cov[b, 1, 1])
        else:
            ok = _put_joint_sqrt_information(out, b, n_a, arrival_cov[b])
        k = n_a + n_a * n_a
        for i in range(1, nodes):  # the motion that reached node i
            n = (first + i) % rows
            out[b, k], out[b, k + 1] = displacement[n, b, 0], displacement[n, b, 1]
            k += 2
        for i in range(1, nodes):
            n = (first + i) % rows
            a, c, d = process_cov[n, b, 0, 0] + floor, process_cov[n, b, 0, 1], process_cov[n, b, 1, 1] + floor
            ok &= _put_sqrt_information(out, b, k, a, c, d)
            k += 4
        for i in range(nodes):
            n = (first + i) % rows
            for j in range(slots):
                for f in range(fields):
                    out[b, k] = ranges[n, b, j, f]
                    k += 1
        if fix_mask.shape[0]:
            for i in range(nodes):
                n = (first + i) % rows
                out[b, k], out[b, k + 1] = fix_position[n, b, 0], fix_position[n, b, 1]
                k += 2
            for i in range(nodes):
                n = (first + i) % rows
                ok &= _put_sqrt_information(out, b, k, fix_cov[n, b, 0, 0], fix_cov[n, b, 0, 1], fix_cov[n, b, 1, 1])
                k += 4
            for i in range(nodes):
                out[b, k] = fix_mask[(first + i) % rows, b]
                k += 1
        for t in range(tail.shape[0]):
            out[b, k + t] = tail[t]
        rows_ok[b] = ok
    return rows_ok


def huber(r: ca.SX, c: ca.SX) -> ca.SX:
    """The residual whose square is twice Huber's loss: ``r`` for ``|r| <= c``, else
    ``sign(r) sqrt(2 c |r| - c^2)`` (the loss grows linearly, so an outlier pulls with at most ``c``)."""
    return ca.if_else(ca.fabs(r) <= c, r, ca.sign(r) * ca.sqrt(ca.fmax(2 * c * ca.fabs(r) - c * c, c * c)))


def range_block(r: Ranges, mask: np.ndarray | None = None) -> np.ndarray:
    """``(B, J, len(RANGE_FIELDS))`` numeric slot fields in ``RANGE_FIELDS`` order (the mask
    ``mask``, default ``r.mask``, as 0/1)."""
    mask = r.mask if mask is None else mask
    fields = [r.range[..., None], r.sigma[..., None], r.anchor, r.depth_difference[..., None], r.offset]
    tail = [r.fraction[..., None], mask[..., None], r.travelled[..., None]]
    return np.concatenate(fields + tail, axis=-1, dtype=float)


class WindowArrays(NamedTuple):
    """A window's numeric data in node-major, ring-buffer form, so the MHE packs its buffers in place.

    Row ``(first + i) % C`` of each ``(C, B, ...)`` array holds node ``i`` of the window and the
    motion that reached it (unused for node 0).

    Attributes:
        arrival_mean, arrival_cov: ``(B, n_a)``, ``(B, n_a, n_a)``, as in :class:`WindowData`.
        displacement, process_cov: ``(C, B, 2)``, ``(C, B, 2, 2)``, the motions.
        ranges: ``(C, B, J, len(RANGE_FIELDS))``, each node's :func:`range_block`.
        fix_position, fix_cov, fix_mask: ``(C, B, 2)``, ``(C, B, 2, 2)``, ``(C, B)`` (0/1);
            ``C = 0`` without fixes.
        first: the row of the window's first node. nodes: ``n``.
    """

    arrival_mean: np.ndarray
    arrival_cov: np.ndarray
    displacement: np.ndarray
    process_cov: np.ndarray
    ranges: np.ndarray
    fix_position: np.ndarray
    fix_cov: np.ndarray
    fix_mask: np.ndarray
    first: int
    nodes: int

    def rows(self, index: np.ndarray) -> WindowArrays:
        """The same window for the vehicles ``index`` only."""
        ring = ("displacement", "process_cov", "ranges", "fix_position", "fix_cov", "fix_mask")
        return self._replace(
            arrival_mean=self.arrival_mean[index],
            arrival_cov=self.arrival_cov[index],
            **{name: getattr(self, name)[:, index] for name in ring},
        )


@dataclass(frozen=True)
class WindowData:
    """Numeric data of a window of ``n`` nodes for ``B`` independent problems.

    Attributes:
        arrival_mean: ``(B, n_a)``, prior mean of the first node and of the parameters, if any
            (``n_a = 2 + P``; eq. 21; FIE: ``X_hat_0``), m and the parameters' units.
        arrival_cov: ``(B, n_a, n_a)``, its covariance ``P_{T_N}`` (cross terms included).
        motions: ``n - 1`` motions between consecutive nodes.
        ranges: ``n`` range sets (one per node), or ``None`` without ranges.
        fixes: ``n`` fix sets, or ``None`` without fixes.
    """

    arrival_mean: np.ndarray
    arrival_cov: np.ndarray
    motions: list[Motion]
    ranges: list[Ranges] | None = None
    fixes: list[Fixes] | None = None

    @property
    def nodes(self) -> int:
        return len(self.motions) + 1

    def arrays(self, slots: int, fixes: bool) -> WindowArrays:
        """The same window as :class:`WindowArrays` (``first = 0``) with ``slots`` range slots per
        node and, if ``fixes``, position fixes."""
        b, n = self.arrival_mean.shape[0], self.nodes
        ranges = np.zeros((n, b, 0, len(RANGE_FIELDS)))
        if slots:
            if self.ranges is None or len(self.ranges) != n or any(r.slots != slots for r in self.ranges):
                raise ValueError(f"data.ranges: need {n} range sets of {slots} slots")
            ranges = np.stack([range_block(r) for r in self.ranges])
        if fixes and (self.fixes is None or len(self.fixes) != n):
            raise ValueError(f"data.fixes: need {n} fix sets")
        node_fixes = self.fixes if fixes else []
        no_motion = [np.zeros((b, 2))], [np.zeros((b, 2, 2))]  # nothing moves the vehicle to node 0
        return WindowArrays(
            self.arrival_mean,
            self.arrival_cov,
            np.stack(no_motion[0] + [m.displacement for m in self.motions]),
            np.stack(no_motion[1] + [m.covariance for m in self.motions]),
            ranges,
            np.array([f.position for f in node_fixes]).reshape(-1, b, 2),
            np.array([f.covariance for f in node_fixes]).reshape(-1, b, 2, 2),
            np.array([f.mask for f in node_fixes], dtype=float).reshape(-1, b),
            0,
            n,
        )


@dataclass(frozen=True)
class WindowProblem:
    """Shape of a window problem: what is symbolic and how numeric data is packed.

    Attributes:
        nodes: number of nodes ``n`` (MHE: up to the window ``N``; FIE: the whole history).
        slots: range slots per node ``J`` (0 for none).
        fixes: whether nodes may carry position fixes.
        range_model: ``"range"`` or ``"squared"``.
        kinds: which constraints are imposed, ``Constraints.kinds``.
        parameters: the bias parameters shared by every node, in :class:`estimators.BiasModel`
            order (:func:`estimators.biases.check_names`; slot ``j`` is the ``j % M``-th master's
            of ``M`` drifts); they follow the positions in ``z``, and the arrival cost covers them jointly.
        robust: range residuals pass through the Huber loss (threshold: the ``huber`` segment).
    """

    nodes: int
    slots: int
    fixes: bool
    range_model: str
    kinds: tuple[bool, bool, bool]
    parameters: tuple[str, ...] = ()
    robust: bool = False

    def __post_init__(self) -> None:
        if self.nodes < 1:
            raise ValueError(f"nodes: must be >= 1, got {self.nodes}")
        check_range_model(self.range_model)
        object.__setattr__(self, "parameters", check_names(self.parameters))

    @property
    def n_theta(self) -> int:
        return len(self.parameters)

    @property
    def n_z(self) -> int:
        """Decision variables: ``2 n`` positions, then the parameters."""
        return 2 * self.nodes + self.n_theta

    @cached_property
    def segments(self) -> list[tuple[str, tuple[int, ...]]]:
        """Named blocks of the parameter vector, in order, with their shapes."""
        n, n_a = self.nodes, 2 + self.n_theta
        seg = [
            ("arrival_mean", (n_a,)),
            ("arrival_sqrt_info", (n_a, n_a)),
            ("displacement", (n - 1, 2)),
            ("process_sqrt_info", (n - 1, 2, 2)),
        ]
        if self.slots:
            seg.append(("ranges", (n, self.slots, len(RANGE_FIELDS))))
        if self.fixes:
            seg += [("fix_position", (n, 2)), ("fix_sqrt_info", (n, 2, 2)), ("fix_mask", (n,))]
        if self.robust:
            seg.append(("huber", (1,)))
        area, noise, max_range = self.kinds
        seg += [
            (name, shape)
            for name, shape, on in [("area", (4,), area), ("noise_bound", (1,), noise), ("max_range", (1,), max_range)]
            if on
        ]
        return seg

    @cached_property
    def n_p(self) -> int:
        return sum(int(np.prod(shape)) for _, shape in self.segments)

    # ----------------------------------------------------------------- symbolic side
    @cached_property
    def symbols(self) -> tuple[ca.SX, ca.SX]:
        return ca.SX.sym("z", self.n_z), ca.SX.sym("p", self.n_p)

    def _parameters(self) -> dict[str, np.ndarray]:
        """The symbolic parameter vector split into object arrays of SX scalars, by segment."""
        p = self.symbols[1]
        out, offset = {}, 0
        for name, shape in self.segments:
            size = int(np.prod(shape))
            out[name] = np.array([p[offset + k] for k in range(size)], dtype=object).reshape(shape)
            offset += size
        return out

    def _positions(self) -> np.ndarray:
        z = self.symbols[0]
        return np.array([z[k] for k in range(2 * self.nodes)], dtype=object).reshape(self.nodes, 2)

    def _theta(self) -> list[ca.SX]:
        z = self.symbols[0]
        return [z[2 * self.nodes + k] for k in range(self.n_theta)]

    def _drift(self, j: int) -> tuple[ca.SX, ca.SX] | None:
        """Slot ``j``'s master's drift ``d`` (``None`` if not estimated)."""
        masters = sum(name.startswith("drift_x_") for name in self.parameters)
        if not masters:
            return None
        theta = dict(zip(self.parameters, self._theta()))
        m = slot_master(j, masters)
        return theta[f"drift_x_{m}"], theta[f"drift_y_{m}"]

    def _corrections(self) -> Corrections | None:
        """The models' view of ``theta`` (``None`` without sensor parameters: the expressions are
        then the plain model's)."""
        if not set(self.parameters) & set(PARAMETERS):
            return None
        theta = dict(zip(self.parameters, self._theta()))
        beta = theta.get("heading", 0.0)
        return Corrections(
            ca.cos(beta), ca.sin(beta), 1.0 + theta.get("dvl_scale", 0.0), 1.0 + theta.get("range_scale", 0.0)
        )

    def _steps(self, par: dict[str, np.ndarray]) -> list[np.ndarray]:
        """Each transition's displacement ``g``, corrected by ``theta`` if estimated (eq. 2)."""
        c = self._corrections()
        return [d if c is None else np.array(corrected(*d, c)) for d in par["displacement"][: self.nodes - 1]]

    def _noise(self, x: np.ndarray, par: dict[str, np.ndarray]) -> list[np.ndarray]:
        """Whitened process noise ``L_i w_i`` of each transition, ``w_i = X_{i+1} - X_i - g_i``."""
        return [par["process_sqrt_info"][i] @ (x[i + 1] - x[i] - g) for i, g in enumerate(self._steps(par))]

    def _slot(self, par, i: int, j: int) -> dict:
        return dict(zip(RANGE_FIELDS, par["ranges"][i, j]))

    @staticmethod
    def _heard_position(x: np.ndarray, slot: dict, drift: tuple | None) -> list:
        """``x`` where ``slot`` is heard, else a fixed point 1 m from where the model puts its
        master (:func:`estimators.models.slot_anchor`, with the slot's ``drift``), so a masked slot
        (whose residual is multiplied by 0) has finite, zero derivatives: the range model's sqrt
        has none at the anchor, and ``0 * inf`` is NaN."""
        anchor = slot_anchor(slot, drift)
        near = [anchor[0] + slot["offset_x"] + 1.0, anchor[1] + slot["offset_y"]]
        return [ca.if_else(slot["mask"], x[k], near[k]) for k in range(2)]

    @cached_property
    def residuals(self) -> ca.SX:
        """Residual vector ``r(z, p)``; the cost is ``r^T r / 2``."""
        x, par, c = self._positions(), self._parameters(), self._corrections()
        first = np.concatenate([x[0], np.array(self._theta(), dtype=object)])
        res = list(par["arrival_sqrt_info"] @ (first - par["arrival_mean"]))
        for whitened in self._noise(x, par):
            res += list(whitened)
        steps = self._steps(par)
        for i in range(self.nodes):
            for j in range(self.slots):
                slot = self._slot(par, i, j)
                node = x[i] if i == 0 else receiver_node(x[i - 1], x[i], steps[i - 1], slot["fraction"])
                drift = self._drift(j)
                r = range_residual(*self._heard_position(node, slot, drift), slot, self.range_model, c, drift)
                res.append(slot["mask"] * (huber(r, par["huber"][0]) if self.robust else r))
            if self.fixes:
                whitened = par["fix_sqrt_info"][i] @ (x[i] - par["fix_position"][i])
                res += [par["fix_mask"][i] * w for w in whitened]
        return ca.vertcat(*res)

    @cached_property
    def constraints(self) -> ca.SX:
        """Constraint vector ``g(z, p) <= 0`` (eq. 8), in metres (noise bound: unitless)."""
        x, par, corrections = self._positions(), self._parameters(), self._corrections()
        area, noise, max_range = self.kinds
        g = []
        if area:
            lo_x, hi_x, lo_y, hi_y = par["area"]
            for i in range(self.nodes):
                g += [lo_x - x[i, 0], x[i, 0] - hi_x, lo_y - x[i, 1], x[i, 1] - hi_y]
        if noise:
            c = par["noise_bound"][0]
            g += [(ca.dot(ca.vertcat(*w), ca.vertcat(*w)) - c * c) / (2 * c) for w in self._noise(x, par)]
        if max_range:
            r_max = par["max_range"][0]
            for i in range(self.nodes):
                for j in range(self.slots):
                    s = self._slot(par, i, j)
                    q = squared_slant_range(
                        x[i, 0], x[i, 1], *slot_anchor(s, self._drift(j)), s["depth_difference"],
                        *slot_offset(s, corrections),
                    )  # fmt: skip
                    g.append(s["mask"] * (q - r_max * r_max) / (2 * r_max) + (s["mask"] - 1))
        return ca.vertcat(*g) if g else ca.SX(0, 1)

    # ------------------------------------------------------------------ numeric side
    def pack_rows(
        self,
        data: WindowData | WindowArrays,
        constraints: Constraints,
        process_floor: float,
        huber: float | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The ``(B, n_p)`` parameter matrix of ``data`` and the ``(B,)`` rows whose covariances
        (arrival, process, fix) are all positive definite (elsewhere a failing covariance's block is NaN).
        ``process_floor`` (m^2) is added to each process covariance so that ``Q^-1`` exists when
        the vehicle stands still; ``huber``: the Huber threshold of a robust problem (normalized residual).
        """
        if data.nodes != self.nodes:
            raise ValueError(f"data: {data.nodes} nodes, the problem has {self.nodes}")
        if constraints.kinds != self.kinds:
            raise ValueError("constraints: imposed constraints differ from the problem's")
        if isinstance(data, WindowData):
            data = data.arrays(self.slots, self.fixes)
        if data.ranges.shape[2] != self.slots or (data.fix_mask.shape[0] > 0) != self.fixes:
            raise ValueError("data: range slots or fixes differ from the problem's")
        check_window_shapes(data, 2 + self.n_theta)
        if self.robust != (huber is not None):
            raise ValueError(f"huber: a threshold is needed exactly when the problem is robust ({self.robust})")
        tail = constraint_values(constraints)
        if huber is not None:
            tail = np.concatenate([[float(huber)], tail])
        out = np.empty((data.arrival_mean.shape[0], self.n_p))
        ok = _pack_rows(
            out,
            data.arrival_mean,
            data.arrival_cov,
            data.displacement,
            data.process_cov,
            float(process_floor),
            data.ranges,
            (data.fix_position, data.fix_cov, data.fix_mask),
            tail,
            data.first,
            data.nodes,
        )
        return out, ok

    def pack(
        self,
        data: WindowData | WindowArrays,
        constraints: Constraints,
        process_floor: float,
        huber: float | None = None,
    ) -> np.ndarray:
        """:meth:`pack_rows`'s parameter matrix; raises ``LinAlgError`` unless every row's
        covariances are positive definite."""
        out, ok = self.pack_rows(data, constraints, process_floor, huber)
        if not ok.all():
            raise np.linalg.LinAlgError(f"pack: a covariance of rows {np.flatnonzero(~ok)} is not positive definite")
        return out


def check_window_shapes(data: WindowArrays, n_a: int = 2) -> None:
    """Raise unless every array of ``data`` has the arrival's batch ``B`` (and ``n_a`` arrival
    states: positions and parameters) and the ring buffers hold the window (the compiled packing
    does not check bounds)."""
    batch, rows = len(data.arrival_mean), data.displacement.shape[0]
    expected = {
        "arrival_mean": (batch, n_a),
        "arrival_cov": (batch, n_a, n_a),
        "displacement": (rows, batch, 2),
        "process_cov": (rows, batch, 2, 2),
        "ranges": (rows, batch, data.ranges.shape[2], len(RANGE_FIELDS)),
    }
    if data.fix_mask.shape[0] > 0:
        expected |= {"fix_position": (rows, batch, 2), "fix_cov": (rows, batch, 2, 2), "fix_mask": (rows, batch)}
    for name, shape in expected.items():
        if getattr(data, name).shape != shape:
            raise ValueError(f"data.{name}: expected shape {shape}, got {getattr(data, name).shape}")
    if not (rows >= data.nodes and 0 <= data.first < max(rows, 1)):
        raise ValueError(f"data: a ring of {rows} rows cannot hold {data.nodes} nodes from row {data.first}")


@lru_cache(maxsize=64)
def constraint_values(constraints: Constraints) -> np.ndarray:
    """The numeric ``area``, ``noise_bound``, ``max_range`` segments of the imposed constraints
    (read-only: shared by every call)."""
    values = [constraints.area, constraints.noise_bound, constraints.max_range]
    out = np.array([x for v in values if v is not None for x in np.ravel(v)], dtype=float)
    out.flags.writeable = False
    return out
