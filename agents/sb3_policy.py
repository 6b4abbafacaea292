"""A saved Stable-Baselines3 model as a master policy on raw master observations."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
from sb3_contrib import RecurrentPPO
from stable_baselines3 import PPO, SAC

from agents.extractors import sets_max_slaves
from agents.master_env import normalize_observation
from agents.residual import BasePilots, check_residual, residual_action
from agents.slots import check_slots, pad, padded_size
from agents.vec_env import count_configs
from coop_auv_env.config import EnvConfig, make_config
from coop_auv_env.observations import MASTER

ALGORITHMS = {"ppo": PPO, "sac": SAC, "recurrentppo": RecurrentPPO}


def run_record(path: Path) -> dict:
    """The ``run.json`` of the run a model belongs to (beside it or one folder up), or ``{}``."""
    for folder in (path.parent, path.parent.parent):
        run = folder / "run.json"
        if run.exists():
            return json.loads(run.read_text())
    return {}


def trained_configs(run: dict) -> list[EnvConfig]:
    """The configurations of a ``run.json``'s training envs (one per combination of its vehicle
    counts and mission patterns)."""
    own = make_config(run["preset"], **run["overrides"])
    counts = run.get("slave_counts", [own.n_slaves]), run.get("master_counts", [own.n_masters])
    return count_configs(run["preset"], run["overrides"], *counts, run.get("patterns", ()))


class SB3Policy:
    """Acts with a saved SB3 model (deterministic), scaling observations as :class:`MasterEnv` does.
    The ``.zip`` holds pickles: loading it runs their code, so load only files you trust.

    Parameters:
        path: the ``.zip`` saved by ``coop-auv train`` (or any SB3 PPO/SAC master model).

    A model trained with ``--frame-stack K`` (``run.json``) sees its last ``K`` scaled
    observations, oldest first, zeros before the episode's first, as SB3's ``VecFrameStack``.
    A ``--policy sets`` model flies any env of at most its ``max_slaves`` slaves: it sees the
    observation padded to its slots (:func:`agents.slots.pad`).
    A recurrent model (``--algo recurrentppo``) carries its LSTM state from one ``act`` to the
    next (``state``); ``reset`` clears it and the episode's first ``act`` starts it afresh.
    A residual model (``--residual NAME``) corrects the scripted policy ``NAME``'s action
    (:mod:`agents.residual`), flown on the same rows as the frames; ``master`` is the TDMA
    slot of the first row (set per master by :func:`coop_auv_env.dataset.own_copies`).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise ValueError(f"policy: no model file at {self.path}")
        self.name = str(self.path)
        self.run = run_record(self.path)
        self.model = ALGORITHMS[self.run.get("algo", "ppo")].load(self.path, device="cpu")
        self.stack = int(self.run.get("frame_stack", 1))
        self.max_slaves = sets_max_slaves(self.model)
        self.residual: str | None = self.run.get("residual")
        self.master = 0
        self.pilots: BasePilots | None = None
        self.config: EnvConfig | None = None
        self.frames: np.ndarray | None = None
        self.state: tuple[np.ndarray, ...] | None = None

    def reset(self, config: EnvConfig, seed: int | None = None) -> None:
        trained = self.model.observation_space.shape[0]
        if self.max_slaves is None:
            given = MASTER.size(n_slaves=config.n_slaves) * self.stack
        else:
            try:
                check_slots(self.max_slaves, config.n_slaves)
            except ValueError as error:
                raise ValueError(f"policy {self.name}: flies at most {self.max_slaves} slaves ({error})") from None
            given = padded_size(self.max_slaves) * self.stack
        if trained != given:
            raise ValueError(f"policy {self.name}: trained on {trained} observations, this env has {given}")
        try:
            check_residual(self.residual, config)
        except ValueError as error:
            raise ValueError(f"policy {self.name}: {error}") from None
        if self.run and config not in trained_configs(self.run):
            warnings.warn(f"policy {self.name}: evaluated on another configuration than trained on", stacklevel=2)
        self.config = config
        self.frames = None
        self.state = None
        self.pilots = None

    def scaled(self, observation: np.ndarray) -> np.ndarray:
        """The observation as the model saw it in training: scaled, padded for a sets model."""
        scaled = normalize_observation(observation, self.config)
        return scaled if self.max_slaves is None else pad(scaled, self.max_slaves)

    def act(self, observation: np.ndarray) -> np.ndarray:
        return self.act_batch(np.asarray(observation)[None])[0]

    def act_batch(self, observations: np.ndarray) -> np.ndarray:
        """``(B, dim)`` raw observations of ``B`` episodes run side by side (the same ``B`` every
        step since :meth:`reset`) -> ``(B, 2)`` actions; each row keeps its own frames and state."""
        scaled = self.scaled(observations)
        first = self.frames is None  # the episodes' first observations
        if first:
            self.frames = np.zeros((len(scaled), self.stack, scaled.shape[-1]), np.float32)
            if self.residual is not None:
                self.pilots = BasePilots(self.residual, self.config, len(scaled), self.config.n_masters, self.master)
        self.frames = np.concatenate([self.frames[:, 1:], scaled[:, None]], axis=1)
        action, self.state = self.model.predict(
            self.frames.reshape(len(scaled), -1),
            state=self.state,
            episode_start=np.full(len(scaled), first),
            deterministic=True,
        )
        if self.pilots is not None:
            return residual_action(self.pilots.act(observations), action)
        return np.asarray(action, np.float32)
