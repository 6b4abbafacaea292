"""Rewards from the truth: masters are paid for low slave MHE error, slaves for theirs and progress.

Every term is per step and never positive for the master, and episodes only end by truncation at
``max_cycles``, so no policy can raise its return by ending an episode early.
"""

from __future__ import annotations

import numpy as np

from coop_auv_env.config import EnvConfig

AREA_RAMP = 0.1  # the area-exit penalty reaches its full weight this fraction of the area's size out
REWARD_TERMS = ("error", "area_exit", "contact_loss", "safety", "effort")  #: the master reward's terms, in order


def error_term(errors: np.ndarray, config: EnvConfig) -> np.ndarray:
    """``-error_weight * min(error / error_scale, 1)``: about ``[-1, 0]`` per step."""
    r = config.reward
    return -r.error_weight * np.minimum(errors / r.error_scale, 1.0)


def distance_outside(positions: np.ndarray, area: tuple[float, float, float, float]) -> np.ndarray:
    """m, how far each position lies outside the area (0 inside)."""
    x0, x1, y0, y1 = area
    dx = np.maximum(np.maximum(x0 - positions[..., 0], positions[..., 0] - x1), 0.0)
    dy = np.maximum(np.maximum(y0 - positions[..., 1], positions[..., 1] - y1), 0.0)
    return np.hypot(dx, dy)


def master_rewards(
    config: EnvConfig,
    mhe_errors: np.ndarray,
    masters: np.ndarray,
    slaves: np.ndarray,
    actions: np.ndarray,
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """``(E, M)`` master rewards and their terms (any leading env axes).

    Terms: the team's mean slave MHE error (:func:`error_term`); outside the operating area,
    ``area_exit_penalty`` times the distance outside over ``AREA_RAMP`` of the area's size
    (capped at 1), so the penalty points back into the area; ``contact_loss_penalty`` times the fraction of slaves
    beyond its modem range; ``safety_penalty`` while any slave is closer than ``safety_distance``
    (horizontal, true positions); ``effort_weight * |a|^2 / 2`` for the clipped action ``a``.

    Args:
        mhe_errors: ``(E, S)`` m. masters: ``(E, M, 2)``, slaves: ``(E, S, 2)`` true positions, m.
        actions: ``(E, M, 2)`` clipped master actions.
    """
    r, area = config.reward, config.mission.area
    ramp = AREA_RAMP * max(area[1] - area[0], area[3] - area[2])
    delta = masters[..., :, None, :] - slaves[..., None, :, :]
    distance = np.sqrt(delta[..., 0] ** 2 + delta[..., 1] ** 2)  # (E, M, S)
    team_error = error_term(mhe_errors, config).mean(axis=-1, keepdims=True)
    terms = {
        "error": np.repeat(team_error, masters.shape[-2], axis=-1),
        "area_exit": -r.area_exit_penalty * np.minimum(distance_outside(masters, area) / ramp, 1.0),
        "contact_loss": -r.contact_loss_penalty * (distance > config.acoustic.max_range).mean(axis=-1),
        "safety": -r.safety_penalty * (distance < r.safety_distance).any(axis=-1),
        "effort": -r.effort_weight * 0.5 * (actions**2).sum(axis=-1),
    }
    return sum(terms.values()), terms


def slave_rewards(config: EnvConfig, mhe_errors: np.ndarray, progress: np.ndarray) -> np.ndarray:
    """``(E, S)``: own MHE error term plus ``progress_weight`` times the mission progress of the
    step relative to cruising for the whole step (1 when on the mission at cruise speed)."""
    nominal = config.mission.cruise_speed * config.decision_interval
    return error_term(mhe_errors, config) + config.reward.progress_weight * progress / nominal
