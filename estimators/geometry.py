"""Ping geometry and information: why one master path localizes the slaves better than another.

Pure array functions of what a slave logged (its own estimate, the anchors it was told, the
ranges and their sigmas); no truth. Axes: ``T`` steps, ``S`` slaves, ``M`` range slots (one
per master); ``heard`` ``(T, S, M)`` marks the slots that hold a ping, the others are ignored.

- **Bearing** of a ping: ``theta = atan2(a_y - y, a_x - x)`` rad, the direction from the slave's
  estimate ``(x, y)`` at the step's node to the anchor ``a`` the master broadcast (its
  navigated send position).
- **Window information** ``G_k = sum_{k' = k - N + 1}^{k} sum_j u u^T / sigma^2`` m^-2, ``u =
  (cos theta, sin theta)``, over the pings of the last ``N`` steps (the MHE window, one node
  per step): the Fisher information of those ranges about a fixed horizontal position, each
  range's Jacobian ``u^T / sigma`` (eq. 7 divided by its length; the slant factor and the
  motion between the pings left out). Its smallest eigenvalue ``lambda_min(G_k)`` is the
  information along the worst-observed direction: 0 when every ping came from one bearing (or
  its opposite), ``n / (2 sigma^2)`` for ``n`` pings spread evenly over a circle.
- **Circular spread** ``1 - |sum e^{i theta}| / n`` of the ``n`` bearings of the window: 0 for
  one bearing, 1 for bearings balanced around the slave (NaN with no ping). Unlike
  ``lambda_min`` it tells a master on one side (two opposite bearings: spread 1, ``lambda_min``
  0) from one that went round.
- **Information added** by a step's update: ``log det P^- - log det P^+`` of the EKF's position
  covariance before (predicted, eq. 10) and after (eq. 13) the step's ranges; half of it is the
  mutual information between the ranges and the position, in nats. 0 when nothing was heard.
"""

from __future__ import annotations

import numpy as np


def bearings(position: np.ndarray, anchor: np.ndarray, heard: np.ndarray) -> np.ndarray:
    """``(..., M)`` rad in ``(-pi, pi]``: the direction from ``position`` ``(..., 2)`` to each
    ``anchor`` ``(..., M, 2)``; NaN where not ``heard`` ``(..., M)``."""
    d = anchor - position[..., None, :]
    return np.where(heard, np.arctan2(d[..., 1], d[..., 0]), np.nan)


def window_sum(values: np.ndarray, window: int) -> np.ndarray:
    """Sum over the last ``window`` steps (axis 0, the step itself included; fewer at the start)."""
    if window < 1:
        raise ValueError(f"window: must be >= 1, got {window}")
    total = np.cumsum(values, axis=0)
    out = total.copy()
    out[window:] -= total[:-window]
    return out


def window_information(theta: np.ndarray, sigma: np.ndarray, heard: np.ndarray, window: int) -> np.ndarray:
    """``(T, ..., 2, 2)`` m^-2, ``G_k`` of the module docstring from bearings ``theta`` and range
    sigmas ``sigma`` ``(T, ..., M)`` over the last ``window`` steps."""
    u = np.stack([np.cos(theta), np.sin(theta)], -1)
    weight = np.where(heard, 1.0 / np.where(heard, sigma, 1.0) ** 2, 0.0)
    u = np.where(heard[..., None], u, 0.0)
    per_step = np.einsum("...j,...ja,...jb->...ab", weight, u, u)
    return window_sum(per_step, window)


def smallest_eigenvalue(matrix: np.ndarray) -> np.ndarray:
    """``(...)``: the smaller eigenvalue of each symmetric ``(..., 2, 2)`` matrix (closed form)."""
    a, b, c = matrix[..., 0, 0], matrix[..., 0, 1], matrix[..., 1, 1]
    return 0.5 * (a + c) - np.hypot(0.5 * (a - c), b)


def circular_spread(theta: np.ndarray, heard: np.ndarray, window: int) -> np.ndarray:
    """``(T, ...)``: ``1 - |sum e^{i theta}| / n`` over the ``n`` pings of the last ``window``
    steps (bearings ``theta`` ``(T, ..., M)``), NaN where ``n = 0``."""
    cos = window_sum(np.where(heard, np.cos(theta), 0.0).sum(-1), window)
    sin = window_sum(np.where(heard, np.sin(theta), 0.0).sum(-1), window)
    n = window_sum(heard.sum(-1), window)
    resultant = np.divide(np.hypot(cos, sin), n, out=np.full(cos.shape, np.nan), where=n > 0)
    return 1.0 - resultant


def information_added(prior_cov: np.ndarray, posterior_cov: np.ndarray) -> np.ndarray:
    """``(...)``: ``log det P^- - log det P^+`` of ``(..., n, n)`` covariances before and after an update."""
    return np.linalg.slogdet(prior_cov)[1] - np.linalg.slogdet(posterior_cov)[1]


def step_diagnostics(
    estimate: np.ndarray,
    anchor: np.ndarray,
    heard: np.ndarray,
    range_: np.ndarray,
    sigma: np.ndarray,
    window: int,
) -> dict[str, np.ndarray]:
    """The geometry of ``T`` steps: ``estimate`` ``(T, S, 2)`` the slave's position estimate at
    each step's node, ``anchor`` ``(T, S, M, 2)``, ``heard``, ``range_``, ``sigma`` ``(T, S, M)``.

    Returns ``bearing`` and ``range`` ``(T, S, M)`` (NaN where not heard), and
    ``window_min_eigenvalue`` (``lambda_min(G_k)``, m^-2) and ``window_circular_spread``
    ``(T, S)``, as the module docstring defines them.
    """
    theta = bearings(estimate, anchor, heard)
    return {
        "bearing": theta,
        "range": np.where(heard, range_, np.nan),
        "window_min_eigenvalue": smallest_eigenvalue(window_information(theta, sigma, heard, window)),
        "window_circular_spread": circular_spread(theta, heard, window),
    }
