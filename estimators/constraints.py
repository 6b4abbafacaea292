"""State and noise constraints of the estimation problem, eq. (8)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Constraints:
    """Inequality constraints ``g_i(X_i, u_i, w_i) <= d_i`` (eq. 8) of the MHE/FIE problem.

    Any field left ``None`` is not imposed.

    Attributes:
        area: ``(x_min, x_max, y_min, y_max)`` m, the operating area every node stays in.
        noise_bound: bound on the Mahalanobis norm ``||w_i||_{Q_i^-1}`` of each process-noise
            vector ``w_i = X_{i+1} - f(X_i, u_i)`` (eq. 20's bound on the noise magnitude).
        max_range: m, modem range; where a range was heard, the slant distance between the
            broadcast master position and the slave at reception is at most this.
    """

    area: tuple[float, float, float, float] | None = None
    noise_bound: float | None = None
    max_range: float | None = None

    def __post_init__(self) -> None:
        if self.area is not None:
            area = tuple(float(a) for a in self.area)
            if len(area) != 4 or not all(abs(a) < float("inf") for a in area):
                raise ValueError(f"area: expected four finite numbers (x_min, x_max, y_min, y_max), got {self.area}")
            if not (area[0] < area[1] and area[2] < area[3]):
                raise ValueError(f"area: need x_min < x_max and y_min < y_max, got {area}")
            object.__setattr__(self, "area", area)
        for name in ("noise_bound", "max_range"):
            value = getattr(self, name)
            if value is not None and not (0 < float(value) < float("inf")):
                raise ValueError(f"{name}: must be a finite number > 0 or None, got {value}")

    @property
    def kinds(self) -> tuple[bool, bool, bool]:
        """Which constraints are imposed: ``(area, noise_bound, max_range)``."""
        return (self.area is not None, self.noise_bound is not None, self.max_range is not None)

    @property
    def any(self) -> bool:
        return any(self.kinds)
