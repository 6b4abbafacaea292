"""Residual masters: a learned correction added to a scripted master's action.

Residual policy learning (Silver et al., 2018; Johannink et al., 2019): the master flies
``clip(base + correction, -1, 1)``, ``base`` the action of a scripted policy
(:data:`agents.policies.SCRIPTED`, with its parameters if given: ``circle:radius=200``) on the
same observation, ``correction`` the learned policy's.
A policy whose corrections are zero flies the scripted master exactly; learning starts there
instead of from a random path. Training (``coop-auv train --residual NAME``) and evaluation
(:class:`agents.sb3_policy.SB3Policy`, from ``run.json``) both compose through :class:`BasePilots`.
"""

from __future__ import annotations

import numpy as np

from agents.policies import MasterPolicy, make_policy
from coop_auv_env.config import EnvConfig


def residual_action(base: np.ndarray, correction: np.ndarray) -> np.ndarray:
    """``(..., 2)`` float32: the action flown, ``clip(base + correction, -1, 1)``."""
    return np.clip(np.asarray(base) + np.asarray(correction), -1.0, 1.0).astype(np.float32)


def base_policy(name: str, config: EnvConfig) -> MasterPolicy:
    """The scripted policy ``name`` (``NAME[:KEY=VALUE...]``, :func:`agents.policies.scripted_factory`)
    reset on ``config``; ``ValueError`` naming ``name`` if it is unknown or a parameter is out of range."""
    pilot = make_policy(name)
    try:
        pilot.reset(config)
    except ValueError as error:  # a parameter out of this configuration's range
        raise ValueError(f"{name!r}: {error}") from None
    return pilot


def check_residual(name: str | None, config: EnvConfig) -> None:
    """``ValueError`` naming ``residual`` unless ``name`` is ``None`` or a scripted policy that
    flies ``config`` (:func:`base_policy`)."""
    if name is not None:
        try:
            base_policy(name, config)
        except ValueError as error:
            raise ValueError(f"residual: {error}") from None


class BasePilots:
    """The scripted policy ``name`` for ``rows`` masters flown side by side in one copy
    (:mod:`agents.policies`: every scripted policy acts on a batch of rows), row ``k`` flying
    master ``(first_master + k) % per_env`` of its env (its TDMA slot, told to the greedy
    planner), as the rows of ``(E, per_env)`` observations flattened env-major are."""

    def __init__(self, name: str, config: EnvConfig, rows: int, per_env: int, first_master: int = 0) -> None:
        self.pilot = base_policy(name, config)
        if hasattr(self.pilot, "master"):
            self.pilot.master = (first_master + np.arange(rows)) % per_env

    def act(self, observations: np.ndarray) -> np.ndarray:
        """``(rows, dim)`` raw master observations -> ``(rows, 2)`` the scripted actions."""
        return self.pilot.act(observations)
