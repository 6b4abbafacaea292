"""A permutation-invariant SB3 features extractor over the padded slave slots of :mod:`agents.slots`."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import torch
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from agents.slots import BLOCK, MAX_SLAVES, OWN, frame_count, split


def mlp(inputs: int, hidden: int) -> nn.Sequential:
    """Two ReLU layers of ``hidden`` units."""
    return nn.Sequential(nn.Linear(inputs, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU())


class SlaveSetExtractor(BaseFeaturesExtractor):
    """Deep sets over the present slaves: ``phi`` embeds each present slot's history (its ``K``
    frames), masked mean and max pool the embeddings, an MLP embeds the own block's history; the
    features are a ReLU layer over both pools, the own embedding and the fraction of slots present.
    Absent slots (flag 0 in the newest frame) do not influence the output; the order of the
    present ones does not either. ``K`` is the observation size over the padded frame size.
    """

    def __init__(
        self, observation_space: gym.spaces.Box, max_slaves: int = MAX_SLAVES, features_dim: int = 128, hidden: int = 64
    ) -> None:
        frames = frame_count(observation_space.shape[0], max_slaves)
        super().__init__(observation_space, features_dim)
        self.max_slaves, self.frames = max_slaves, frames
        self.phi = mlp(frames * BLOCK, hidden)
        self.own = mlp(frames * OWN, hidden)
        self.rho = nn.Sequential(nn.Linear(3 * hidden + 1, features_dim), nn.ReLU())

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        own, slots, flags = split(observations, self.max_slaves)
        present = (flags > 0.5).unsqueeze(-1)  # (B, N, 1)
        elements = self.phi(slots.flatten(-2))  # (B, N, hidden)
        count = present.sum(-2)  # (B, 1)
        mean = torch.where(present, elements, 0.0).sum(-2) / count.clamp(min=1)
        top = torch.where(present, elements, -torch.inf).amax(-2)
        top = torch.where(count > 0, top, 0.0)
        return self.rho(torch.cat([self.own(own.flatten(-2)), mean, top, count / self.max_slaves], -1))


def sets_policy_kwargs(max_slaves: int, features_dim: int = 128) -> dict[str, Any]:
    """SB3 ``policy_kwargs`` for a policy on :class:`SlaveSetExtractor`."""
    return {
        "features_extractor_class": SlaveSetExtractor,
        "features_extractor_kwargs": {"max_slaves": max_slaves, "features_dim": features_dim},
    }


def sets_max_slaves(model: BaseAlgorithm) -> int | None:
    """The slots of a model on :class:`SlaveSetExtractor`, ``None`` for any other model."""
    kwargs = model.policy_kwargs
    if kwargs.get("features_extractor_class") is not SlaveSetExtractor:
        return None
    return int(kwargs.get("features_extractor_kwargs", {}).get("max_slaves", MAX_SLAVES))
