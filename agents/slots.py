"""The master observation padded to a fixed number of slave slots, so one policy flies any number of slaves.

A scaled master observation (:func:`agents.master_env.normalize_observation`) of ``S`` slaves
becomes, for ``max_slaves`` slots: the own block, ``max_slaves`` slave blocks (the ``S`` slaves
first, zeros after) and ``max_slaves`` presence flags (1 present, 0 absent). The block sizes are
:data:`coop_auv_env.observations.MASTER`'s. Frame-stacked padded vectors (SB3's ``VecFrameStack``:
frames along the last axis, oldest first) split back into own, slots and mask with :func:`split`.
"""

from __future__ import annotations

from typing import TypeVar

import gymnasium as gym
import numpy as np

from coop_auv_env.observations import CLIP, MASTER

OWN = MASTER.groups[0].size  #: entries of the master's own block
BLOCK = MASTER.groups[1].size  #: entries of one slave's block
MAX_SLAVES = 8  #: the default number of slots

Array = TypeVar("Array")  # a numpy array or a torch tensor: split uses only what both have


def check_slots(max_slaves: int, n_slaves: int | None = None) -> None:
    """``ValueError`` unless ``max_slaves >= 1`` and ``n_slaves`` (if given) is in ``0..max_slaves``."""
    if max_slaves < 1:
        raise ValueError(f"max_slaves: must be >= 1, got {max_slaves}")
    if n_slaves is not None and not 0 <= n_slaves <= max_slaves:
        raise ValueError(f"n_slaves: must be in 0..max_slaves = 0..{max_slaves}, got {n_slaves}")


def padded_size(max_slaves: int) -> int:
    """Entries of one padded frame: own block, ``max_slaves`` slave blocks and flags."""
    check_slots(max_slaves)
    return MASTER.size(n_slaves=max_slaves) + max_slaves


def slot_space(max_slaves: int, frames: int = 1) -> gym.spaces.Box:
    """The space of :func:`pad`'s output (``frames`` of them stacked)."""
    return gym.spaces.Box(-CLIP, CLIP, (padded_size(max_slaves) * frames,), np.float32)


def slave_count(dim: int) -> int:
    """The number of slaves of a master observation of ``dim`` entries."""
    count, rest = divmod(dim - OWN, BLOCK)
    if count < 0 or rest:
        raise ValueError(f"observation: {dim} entries is not {OWN} + {BLOCK} per slave (a master observation)")
    return count


def pad(observation: np.ndarray, max_slaves: int) -> np.ndarray:
    """Scaled master observations ``(..., dim)`` of ``S <= max_slaves`` slaves -> ``(..., padded_size)``."""
    observation = np.asarray(observation)
    n = slave_count(observation.shape[-1])
    check_slots(max_slaves, n)
    out = np.zeros((*observation.shape[:-1], padded_size(max_slaves)), observation.dtype)
    flags = OWN + BLOCK * max_slaves
    out[..., :flags] = np.concatenate(
        [observation, np.zeros((*observation.shape[:-1], BLOCK * (max_slaves - n)), observation.dtype)], -1
    )
    out[..., flags : flags + n] = 1
    return out


def frame_count(dim: int, max_slaves: int) -> int:
    """How many padded frames of ``max_slaves`` slots a vector of ``dim`` entries stacks."""
    frames, rest = divmod(dim, padded_size(max_slaves))
    if frames < 1 or rest:
        raise ValueError(
            f"observation: {dim} entries is not a whole number of padded frames of {padded_size(max_slaves)} "
            f"(max_slaves={max_slaves})"
        )
    return frames


def split(padded: Array, max_slaves: int) -> tuple[Array, Array, Array]:
    """``(..., K * padded_size)`` (``K`` frames, oldest first) -> own ``(..., K, OWN)``, slots
    ``(..., max_slaves, K, BLOCK)`` (each slot's history) and the newest frame's flags ``(..., max_slaves)``."""
    frames = frame_count(padded.shape[-1], max_slaves)
    stacked = padded.reshape(*padded.shape[:-1], frames, padded_size(max_slaves))
    flags = OWN + BLOCK * max_slaves
    slots = stacked[..., OWN:flags].reshape(*padded.shape[:-1], frames, max_slaves, BLOCK).swapaxes(-3, -2)
    return stacked[..., :OWN], slots, stacked[..., -1, flags:]
