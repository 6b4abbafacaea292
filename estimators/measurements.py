"""Batched inputs of the estimators: motions, acoustic ranges and position fixes.

Every array has the batch axis ``B`` (independent slaves) first. Missing data is a boolean mask,
never NaN: every field must be finite, masked-out entries included.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
from numba import njit


def real_array(name: str, value) -> np.ndarray:
    """``value`` as a float array if it holds real numbers (bool, int, float, or objects that are
    such numbers); otherwise (strings, containers, ragged lists, complex, an int beyond float)
    ``ValueError`` naming ``name``."""
    try:
        array = np.asarray(value)
        if array.dtype.kind in "biufO":
            return array.astype(float, copy=False)
    except (TypeError, ValueError, OverflowError):
        pass
    raise ValueError(f"{name}: expected real numbers, got {value!r:.80}")


def is_count(value) -> bool:
    """A whole number (int or numpy integer), not a bool or a float."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


def finite_array(name: str, value, shape: tuple[int | None, ...]) -> np.ndarray:
    """``value`` as a float array of ``shape`` (``None`` matches any length), all finite."""
    array = real_array(name, value)
    if array.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, array.shape)):
        want = "(" + ", ".join("any" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{name}: expected shape {want}, got {array.shape}")
    if not _all_finite(array.ravel()):
        raise ValueError(f"{name}: must be finite (use the mask for missing data), found NaN/inf")
    return array


def bool_array(value, shape: tuple[int, ...]) -> np.ndarray:
    """The ``mask`` ``value``, a bool array of ``shape``; ``ValueError`` naming it otherwise."""
    try:
        mask = np.asarray(value)
    except ValueError:  # ragged
        mask = np.asarray(None)
    if mask.shape != shape or mask.dtype != bool:
        raise ValueError(f"mask: expected a bool array of shape {shape}, got {mask.dtype} {mask.shape}")
    return mask


@njit(cache=True)
def _all_finite(values) -> bool:
    """Whether every entry of the 1-D ``values`` is finite (one pass, no temporary array)."""
    for v in values:
        if not np.isfinite(v):
            return False
    return True


def check_covariance(name: str, cov: np.ndarray, *, definite: bool) -> None:
    """Raise unless every ``(2, 2)`` matrix in ``cov`` is symmetric positive (semi)definite
    (to a relative tolerance of 1e-9 of its largest entry, or of 1)."""
    cov = np.asarray(cov, dtype=float)
    if cov.shape[-2:] != (2, 2):
        raise ValueError(f"{name}: expected (..., 2, 2) matrices, got shape {cov.shape}")
    fault = _covariance_fault(np.ascontiguousarray(cov).reshape(-1, 2, 2), definite)
    if fault:
        raise ValueError(f"{name}: {COVARIANCE_FAULTS[fault]}")


COVARIANCE_FAULTS = {
    1: "must be symmetric",
    2: "must be positive definite (smallest eigenvalue > 0)",
    3: "must be positive semidefinite",
}


@njit(cache=True)
def _covariance_fault(cov, definite):
    """0 if every matrix of ``cov (B, 2, 2)`` is fine, else a :data:`COVARIANCE_FAULTS` key: 1 if
    any is not symmetric, otherwise 2 (``definite``) or 3 if any has a negative eigenvalue."""
    fault = 0
    for b in range(len(cov)):
        a, ab, ba, d = cov[b, 0, 0], cov[b, 0, 1], cov[b, 1, 0], cov[b, 1, 1]
        scale = max(abs(a), abs(ab), abs(ba), abs(d), 1.0)
        if abs(ab - ba) > 1e-9 * scale:
            return 1
        smallest = 0.5 * (a + d) - np.hypot(0.5 * (a - d), ab)  # the smaller eigenvalue of a symmetric 2x2
        if definite and smallest <= 0:
            fault = 2
        elif not definite and smallest < -1e-9 * scale:
            fault = 3
    return fault


@dataclass(frozen=True)
class Motion:
    """Dead-reckoned displacement of each vehicle from one estimation node to the next.

    Attributes:
        displacement: ``(B, 2)`` m, the process model's ``Gamma(u)`` (eq. 2).
        covariance: ``(B, 2, 2)`` m^2, positive semidefinite (eq. 10's ``F_u Q F_u^T``).
    """

    displacement: np.ndarray
    covariance: np.ndarray

    def __post_init__(self) -> None:
        d = finite_array("displacement", self.displacement, (None, 2))
        c = finite_array("covariance", self.covariance, (d.shape[0], 2, 2))
        check_covariance("covariance", c, definite=False)
        object.__setattr__(self, "displacement", d)
        object.__setattr__(self, "covariance", c)

    @property
    def batch(self) -> int:
        return self.displacement.shape[0]


@dataclass(frozen=True)
class Ranges:
    """One-way-travel-time ranges received at one estimation node, ``J`` slots per vehicle.

    A slot is one ping heard from one master (several masters, or the paper's paired model of
    eq. 4-5 which reuses the previous ping, need several slots).

    Attributes:
        range: ``(B, J)`` m, travel time times sound speed (slant range).
        sigma: ``(B, J)`` m, standard deviation of ``range``; > 0.
        anchor: ``(B, J, 2)`` m, horizontal position the master broadcast for its send time.
        depth_difference: ``(B, J)`` m, slave depth minus master depth (both measured).
        offset: ``(B, J, 2)`` m, slave's dead-reckoned displacement from reception to the node.
        mask: ``(B, J)`` bool, ``True`` where the slot holds a measurement.
        fraction: ``(B, J)`` in ``[0, 1]``, when in the step that reached this node the ping was
            received (``0``: at the previous node, ``1``, the default: at this node). The range
            then measures the slave between the two nodes, with its share of the step's process
            noise (:func:`estimators.models.receiver_node`): the MHE holds both nodes, the
            filters carry the previous one as a delayed state (:func:`estimators.ekf.predict_update`).
        travelled: ``(B, J)`` m, >= 0, the distance the master had travelled at send time, which it
            broadcasts with the ping (default 0): its navigation error is its drift rate times
            this (:class:`estimators.biases.BiasModel`'s ``master_drift``).
    """

    range: np.ndarray
    sigma: np.ndarray
    anchor: np.ndarray
    depth_difference: np.ndarray
    offset: np.ndarray
    mask: np.ndarray
    fraction: np.ndarray | None = None
    travelled: np.ndarray | None = None

    def __post_init__(self) -> None:
        r = finite_array("range", self.range, (None, None))
        b, j = r.shape
        object.__setattr__(self, "range", r)
        for name, shape in [
            ("sigma", (b, j)),
            ("anchor", (b, j, 2)),
            ("depth_difference", (b, j)),
            ("offset", (b, j, 2)),
        ]:
            object.__setattr__(self, name, finite_array(name, getattr(self, name), shape))
        if np.any(self.sigma <= 0):
            raise ValueError("sigma: range standard deviations must be > 0")
        mask = bool_array(self.mask, (b, j))
        if np.any(r <= 0):
            raise ValueError("range: must be > 0 everywhere (masked slots too: Ranges.empty fills 1)")
        object.__setattr__(self, "mask", mask)
        fraction = np.ones((b, j)) if self.fraction is None else finite_array("fraction", self.fraction, (b, j))
        if np.any((fraction < 0) | (fraction > 1)):
            raise ValueError("fraction: must be in [0, 1] (0: received at the previous node, 1: at this one)")
        object.__setattr__(self, "fraction", fraction)
        travelled = np.zeros((b, j)) if self.travelled is None else finite_array("travelled", self.travelled, (b, j))
        if np.any(travelled < 0):
            raise ValueError("travelled: must be >= 0 (m the master had travelled when it sent the ping)")
        object.__setattr__(self, "travelled", travelled)

    @property
    def batch(self) -> int:
        return self.range.shape[0]

    @property
    def slots(self) -> int:
        return self.range.shape[1]

    @classmethod
    def empty(cls, batch: int, slots: int) -> Ranges:
        """A node at which no range was heard."""
        return cls(
            range=np.ones((batch, slots)),
            sigma=np.ones((batch, slots)),
            anchor=np.zeros((batch, slots, 2)),
            depth_difference=np.zeros((batch, slots)),
            offset=np.zeros((batch, slots, 2)),
            mask=np.zeros((batch, slots), dtype=bool),
            fraction=np.ones((batch, slots)),
            travelled=np.zeros((batch, slots)),
        )

    @classmethod
    def _of_checked(cls, **fields: np.ndarray) -> Ranges:
        """Ranges of fields assembled from already checked Ranges (concatenated slots, offsets
        moved by a checked motion): valid by construction, so not checked again."""
        ranges = object.__new__(cls)
        for name, value in fields.items():
            object.__setattr__(ranges, name, value)
        return ranges

    def with_mask(self, mask: np.ndarray) -> Ranges:
        """The same slots with another mask (e.g. after innovation gating); only the mask is
        checked again, the other fields were at construction."""
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != self.mask.shape:
            raise ValueError(f"mask: expected a bool array of shape {self.mask.shape}, got {mask.shape}")
        ranges = copy.copy(self)
        object.__setattr__(ranges, "mask", mask)
        return ranges

    def slot(self, j: int) -> dict[str, np.ndarray]:
        """Slot ``j`` as the field dictionary that :func:`estimators.models.range_residual` takes."""
        return {
            "range": self.range[:, j],
            "sigma": self.sigma[:, j],
            "anchor_x": self.anchor[:, j, 0],
            "anchor_y": self.anchor[:, j, 1],
            "depth_difference": self.depth_difference[:, j],
            "offset_x": self.offset[:, j, 0],
            "offset_y": self.offset[:, j, 1],
            "travelled": self.travelled[:, j],
        }


@dataclass(frozen=True)
class Fixes:
    """Direct position fixes (GPS at the surface, USBL), a linear measurement ``z = x + v``.

    Attributes:
        position: ``(B, 2)`` m.
        covariance: ``(B, 2, 2)`` m^2, positive definite.
        mask: ``(B,)`` bool, ``True`` where a fix was received.
    """

    position: np.ndarray
    covariance: np.ndarray
    mask: np.ndarray

    def __post_init__(self) -> None:
        p = finite_array("position", self.position, (None, 2))
        c = finite_array("covariance", self.covariance, (p.shape[0], 2, 2))
        check_covariance("covariance", c, definite=True)
        mask = bool_array(self.mask, (p.shape[0],))
        object.__setattr__(self, "position", p)
        object.__setattr__(self, "covariance", c)
        object.__setattr__(self, "mask", mask)

    @property
    def batch(self) -> int:
        return self.position.shape[0]

    @classmethod
    def empty(cls, batch: int) -> Fixes:
        return cls(np.zeros((batch, 2)), np.broadcast_to(np.eye(2), (batch, 2, 2)), np.zeros(batch, bool))


def paired_ranges(current: Ranges, previous: Ranges, motion: Motion) -> Ranges:
    """The paper's paired measurement (eq. 4-5): this node's ranges and the previous node's.

    The previous node's slots are moved to this node by adding the displacement travelled since
    (``DX_{k,k+1}, DY_{k,k+1}``) to their offsets (and their ``fraction`` becomes 1: they were
    received before the step). Returns ``2 J`` slots.
    """
    shifted = previous.offset + motion.displacement[:, None, :]
    return Ranges._of_checked(
        range=np.concatenate([current.range, previous.range], 1),
        sigma=np.concatenate([current.sigma, previous.sigma], 1),
        anchor=np.concatenate([current.anchor, previous.anchor], 1),
        depth_difference=np.concatenate([current.depth_difference, previous.depth_difference], 1),
        offset=np.concatenate([current.offset, shifted], 1),
        mask=np.concatenate([current.mask, previous.mask], 1),
        fraction=np.concatenate([current.fraction, np.ones_like(previous.fraction)], 1),
        travelled=np.concatenate([current.travelled, previous.travelled], 1),
    )
