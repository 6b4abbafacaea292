"""The mean NEES and its chi-square band as the commands report them next to the RMSE.

``coop-auv evaluate``, ``reproduce-paper`` and ``sweep`` average each estimator's 2-D position
NEES over the samples they also take the RMSE over, and give the two-sided 95 % band of the mean
of that many independent chi-square samples of 2 dof (:func:`estimators.chi2_band`). A track's
NEES is correlated in time, so its mean spreads wider than the band: the band is a reference for
consistency (mean 2, inside it), not an exact test.
"""

from __future__ import annotations

import numpy as np

from estimators import chi2_band

DOF = 2  #: a horizontal position

BAND_NOTE = (
    "NEES = e^T P^-1 e of the 2-D position error under the estimator's covariance, 2 when consistent;\n"
    "band: two-sided 95 % of the mean of as many independent chi-square(2) samples; the samples are\n"
    "correlated in time, so the band is a reference, not an exact test"
)


def nees_fields(name: str, nees: np.ndarray) -> dict[str, float | int]:
    """``{name}_nees``: the mean of every sample of ``nees`` (any shape); ``{name}_nees_lo`` and
    ``{name}_nees_hi``: its band; ``{name}_nees_samples``: how many were averaged."""
    samples = int(np.size(nees))
    lo, hi = chi2_band(samples, DOF)
    mean = float(np.mean(nees))
    return {f"{name}_nees": mean, f"{name}_nees_lo": lo, f"{name}_nees_hi": hi, f"{name}_nees_samples": samples}


def band_text(summary: dict, name: str) -> str:
    """``"[lo, hi]"`` of estimator ``name``'s NEES band in ``summary``."""
    return f"[{summary[f'{name}_nees_lo']:.2f}, {summary[f'{name}_nees_hi']:.2f}]"
