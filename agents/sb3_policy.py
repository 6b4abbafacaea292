"""A saved Stable-Baselines3 model as a master policy on raw master observations."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from stable_baselines3 import PPO, SAC

from agents.master_env import normalize_observation
from coop_auv_env.config import EnvConfig
from coop_auv_env.observations import MASTER_OWN, MASTER_PER_SLAVE

ALGORITHMS = {"ppo": PPO, "sac": SAC}


def algorithm_of(path: Path) -> str:
    """The algorithm recorded in the run's ``run.json`` (beside the model or its parent), else PPO."""
    for folder in (path.parent, path.parent.parent):
        run = folder / "run.json"
        if run.exists():
            return json.loads(run.read_text())["algo"]
    return "ppo"


class SB3Policy:
    """Acts with a saved SB3 model (deterministic), scaling observations as :class:`MasterEnv` does.

    Parameters:
        path: the ``.zip`` saved by ``coop-auv train`` (or any SB3 PPO/SAC master model).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise ValueError(f"policy: no model file at {self.path}")
        self.name = str(self.path)
        self.model = ALGORITHMS[algorithm_of(self.path)].load(self.path, device="cpu")
        self.config: EnvConfig | None = None

    def reset(self, config: EnvConfig, seed: int | None = None) -> None:
        trained = self.model.observation_space.shape[0]
        given = MASTER_OWN + MASTER_PER_SLAVE * config.n_slaves
        if trained != given:
            raise ValueError(f"policy {self.name}: trained on {trained} observations, this env has {given}")
        self.config = config

    def act(self, observation: np.ndarray) -> np.ndarray:
        action, _ = self.model.predict(normalize_observation(observation, self.config), deterministic=True)
        return np.asarray(action, np.float32)
