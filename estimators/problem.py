"""The estimation problem over a window of nodes as one CasADi description (eq. 18, 20-21).

Both solver backends (IPOPT and the fast batched solver) are built from this one description, so
they solve the same problem with the same constraints. Decision variables are the node positions
``z = (X_0, ..., X_{n-1})``; the process noise ``w_i = X_{i+1} - X_i - Gamma(u_i)`` is implied.

Cost (``1/2`` the squared norm of the residual vector)::

    ||X_0 - X_bar||^2_{P^-1}                       arrival cost, eq. (21) (the prior for FIE)
    + sum_i ||X_{i+1} - X_i - Gamma(u_i)||^2_{Q^-1}  process, eq. (2)
    + sum_{i,j} ((h(X_i) - z_ij) / sigma_ij)^2      ranges, eq. (5)
    + sum_i ||X_i - fix_i||^2_{R^-1}               position fixes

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

from estimators.constraints import Constraints
from estimators.ekf import check_range_model
from estimators.measurements import Fixes, Motion, Ranges
from estimators.models import range_residual, squared_slant_range

RANGE_FIELDS = ("range", "sigma", "anchor_x", "anchor_y", "depth_difference", "offset_x", "offset_y", "mask")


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
def _pack_rows(out, arrival_mean, arrival_cov, displacement, process_cov, floor, ranges, fixes, tail, first, nodes):
    """Fill each row of ``out`` in :attr:`WindowProblem.segments` order from node-major ring
    buffers (see :class:`WindowArrays`); ``fixes`` is ``(position, covariance, mask)``.
    Returns the ``(B,)`` rows whose covariances are all positive definite. (Scalar indexing
    only: array views in the loops would cost more than the copying.)"""
    fix_position, fix_cov, fix_mask = fixes
    rows, slots, fields = ranges.shape[0], ranges.shape[2], ranges.shape[3]
    rows_ok = np.empty(out.shape[0], dtype=np.bool_)
    for b in range(out.shape[0]):
        ok = True
        out[b, 0], out[b, 1] = arrival_mean[b, 0], arrival_mean[b, 1]
        ok &= _put_sqrt_information(out, b, 2, arrival_cov[b, 0, 0], arrival_cov[b, 0, 1], arrival_cov[b, 1, 1])
        k = 6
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


def range_block(r: Ranges, mask: np.ndarray | None = None) -> np.ndarray:
    """``(B, J, len(RANGE_FIELDS))`` numeric slot fields in ``RANGE_FIELDS`` order (the mask
    ``mask``, default ``r.mask``, as 0/1)."""
    mask = r.mask if mask is None else mask
    fields = [r.range[..., None], r.sigma[..., None], r.anchor, r.depth_difference[..., None], r.offset]
    return np.concatenate(fields + [mask[..., None]], axis=-1, dtype=float)


class WindowArrays(NamedTuple):
    """A window's numeric data in node-major, ring-buffer form, so the MHE packs its buffers in place.

    Row ``(first + i) % C`` of each ``(C, B, ...)`` array holds node ``i`` of the window and the
    motion that reached it (unused for node 0).

    Attributes:
        arrival_mean, arrival_cov: ``(B, 2)``, ``(B, 2, 2)``, as in :class:`WindowData`.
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


@dataclass(frozen=True)
class WindowData:
    """Numeric data of a window of ``n`` nodes for ``B`` independent problems.

    Attributes:
        arrival_mean: ``(B, 2)`` m, prior mean of the first node (eq. 21; FIE: ``X_hat_0``).
        arrival_cov: ``(B, 2, 2)`` m^2, its covariance ``P_{T_N}``.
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
    """

    nodes: int
    slots: int
    fixes: bool
    range_model: str
    kinds: tuple[bool, bool, bool]

    def __post_init__(self) -> None:
        if self.nodes < 1:
            raise ValueError(f"nodes: must be >= 1, got {self.nodes}")
        check_range_model(self.range_model)

    @property
    def n_z(self) -> int:
        return 2 * self.nodes

    @cached_property
    def segments(self) -> list[tuple[str, tuple[int, ...]]]:
        """Named blocks of the parameter vector, in order, with their shapes."""
        n = self.nodes
        seg = [
            ("arrival_mean", (2,)),
            ("arrival_sqrt_info", (2, 2)),
            ("displacement", (n - 1, 2)),
            ("process_sqrt_info", (n - 1, 2, 2)),
        ]
        if self.slots:
            seg.append(("ranges", (n, self.slots, len(RANGE_FIELDS))))
        if self.fixes:
            seg += [("fix_position", (n, 2)), ("fix_sqrt_info", (n, 2, 2)), ("fix_mask", (n,))]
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
        return np.array([z[k] for k in range(self.n_z)], dtype=object).reshape(self.nodes, 2)

    def _noise(self, x: np.ndarray, par: dict[str, np.ndarray]) -> list[np.ndarray]:
        """Whitened process noise ``L_i w_i`` of each transition (eq. 2)."""
        return [par["process_sqrt_info"][i] @ (x[i + 1] - x[i] - par["displacement"][i]) for i in range(self.nodes - 1)]

    def _slot(self, par, i: int, j: int) -> dict:
        return dict(zip(RANGE_FIELDS, par["ranges"][i, j]))

    @staticmethod
    def _heard_position(x: np.ndarray, slot: dict) -> list:
        """``x`` where ``slot`` is heard, else a fixed point 1 m from its anchor, so a masked slot
        (whose residual is multiplied by 0) has finite, zero derivatives: the range model's sqrt
        has none at the anchor, and ``0 * inf`` is NaN."""
        near = [slot["anchor_x"] + slot["offset_x"] + 1.0, slot["anchor_y"] + slot["offset_y"]]
        return [ca.if_else(slot["mask"], x[k], near[k]) for k in range(2)]

    @cached_property
    def residuals(self) -> ca.SX:
        """Residual vector ``r(z, p)``; the cost is ``r^T r / 2``."""
        x, par = self._positions(), self._parameters()
        res = list(par["arrival_sqrt_info"] @ (x[0] - par["arrival_mean"]))
        for whitened in self._noise(x, par):
            res += list(whitened)
        for i in range(self.nodes):
            for j in range(self.slots):
                slot = self._slot(par, i, j)
                res.append(slot["mask"] * range_residual(*self._heard_position(x[i], slot), slot, self.range_model))
            if self.fixes:
                whitened = par["fix_sqrt_info"][i] @ (x[i] - par["fix_position"][i])
                res += [par["fix_mask"][i] * w for w in whitened]
        return ca.vertcat(*res)

    @cached_property
    def constraints(self) -> ca.SX:
        """Constraint vector ``g(z, p) <= 0`` (eq. 8), in metres (noise bound: unitless)."""
        x, par = self._positions(), self._parameters()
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
                        x[i, 0],
                        x[i, 1],
                        s["anchor_x"],
                        s["anchor_y"],
                        s["depth_difference"],
                        s["offset_x"],
                        s["offset_y"],
                    )
                    g.append(s["mask"] * (q - r_max * r_max) / (2 * r_max) + (s["mask"] - 1))
        return ca.vertcat(*g) if g else ca.SX(0, 1)

    # ------------------------------------------------------------------ numeric side
    def pack_rows(
        self, data: WindowData | WindowArrays, constraints: Constraints, process_floor: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """The ``(B, n_p)`` parameter matrix of ``data`` and the ``(B,)`` rows whose covariances
        (arrival, process, fix) are all positive definite (elsewhere a failing covariance's block is NaN).
        ``process_floor`` (m^2) is added to each process covariance so that ``Q^-1`` exists when
        the vehicle stands still.
        """
        if data.nodes != self.nodes:
            raise ValueError(f"data: {data.nodes} nodes, the problem has {self.nodes}")
        if constraints.kinds != self.kinds:
            raise ValueError("constraints: imposed constraints differ from the problem's")
        if isinstance(data, WindowData):
            data = data.arrays(self.slots, self.fixes)
        if data.ranges.shape[2] != self.slots or (data.fix_mask.shape[0] > 0) != self.fixes:
            raise ValueError("data: range slots or fixes differ from the problem's")
        check_window_shapes(data)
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
            constraint_values(constraints),
            data.first,
            data.nodes,
        )
        return out, ok

    def pack(self, data: WindowData | WindowArrays, constraints: Constraints, process_floor: float) -> np.ndarray:
        """:meth:`pack_rows`'s parameter matrix; raises ``LinAlgError`` unless every row's
        covariances are positive definite."""
        out, ok = self.pack_rows(data, constraints, process_floor)
        if not ok.all():
            raise np.linalg.LinAlgError(f"pack: a covariance of rows {np.flatnonzero(~ok)} is not positive definite")
        return out


def check_window_shapes(data: WindowArrays) -> None:
    """Raise unless every array of ``data`` has the arrival's batch ``B`` and the ring buffers
    hold the window (the compiled packing does not check bounds)."""
    batch, rows = len(data.arrival_mean), data.displacement.shape[0]
    expected = {
        "arrival_mean": (batch, 2),
        "arrival_cov": (batch, 2, 2),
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
