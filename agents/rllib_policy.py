"""A module trained on RLlib (``coop-auv train --engine rllib``) as a master or a slave policy."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import torch

from agents.sb3_policy import run_record
from coop_auv_env.config import EnvConfig, make_config

MODULES = {  #: the module ids a role's policy may have: the master's of ``--learn master`` or ``all``
    "master": ("default_policy", "master"),
    "slave": ("slave",),
}


class RLlibPolicy:
    """Acts with the master (or slave) RLModule of an RLlib checkpoint: deterministic actions (the
    mean of its Gaussian, clipped to ``[-1, 1]``) from the role's own observation scaled as in
    training (:data:`agents.rllib.env.LAYOUTS`).
    A checkpoint holds pickles: loading it runs their code, so load only checkpoints you trust.

    Parameters:
        path: the checkpoint folder (``Algorithm.save_to_path``), e.g. ``runs/rllib/checkpoint``.
        role: ``"master"`` or ``"slave"`` (the ``slave`` module of a ``--learn all`` checkpoint).

    The master module is the one ``run.json`` (next to the checkpoint) names
    (``master_module``), else the one the checkpoint holds: ``default_policy`` (single-agent,
    ``--learn master``) or ``master`` (multi-agent, ``--learn all``).

    Only the module is loaded (``RLModule.from_checkpoint``), not the algorithm: no Ray cluster
    is started. Needs the ``rllib`` extra.
    """

    def __init__(self, path: str | Path, role: str = "master") -> None:
        self.path, self.role = Path(path), role
        self.name = str(path)
        if not self.path.is_dir():
            raise ValueError(f"policy: no RLlib checkpoint folder at {self.path}")
        try:
            from ray.rllib.core import COMPONENT_LEARNER, COMPONENT_LEARNER_GROUP, COMPONENT_RL_MODULE
            from ray.rllib.core.rl_module.rl_module import RLModule

            from agents.rllib.env import LAYOUTS
        except ImportError as error:
            raise ValueError(
                f"policy {self.name}: loading an RLlib checkpoint needs the rllib extra (pip install -e '.[rllib]')"
            ) from error
        modules = self.path / COMPONENT_LEARNER_GROUP / COMPONENT_LEARNER / COMPONENT_RL_MODULE
        self.run = run_record(self.path)
        named = self.run.get("master_module") if self.run and role == "master" else None
        candidates = (named,) if named else MODULES[role]
        found = [m for m in candidates if (modules / m).is_dir()]
        if not found:
            wanted = " or ".join(repr(m) for m in candidates)
            raise ValueError(f"policy {self.name}: not an RLlib checkpoint with a {wanted} module (none in {modules})")
        self.module_id = found[0]
        self.module = RLModule.from_checkpoint(modules / self.module_id)
        self.module.eval()
        self.distribution = self.module.get_inference_action_dist_cls()
        self.layout = LAYOUTS[role]  # the training env's scaling of this role's observation
        self.config: EnvConfig | None = None

    def reset(self, config: EnvConfig, seed: int | None = None) -> None:
        trained, given = self.module.observation_space, self.layout.normalized_space(config)
        if trained.shape != given.shape:
            raise ValueError(
                f"policy {self.name}: its {self.module_id!r} module takes observations of shape {trained.shape}, "
                f"this env's {self.role} observation has shape {given.shape} "
                f"(n_masters={config.n_masters}, n_slaves={config.n_slaves})"
            )
        if self.module.action_space.shape != (2,):
            raise ValueError(
                f"policy {self.name}: its {self.module_id!r} module acts in {self.module.action_space}, not (2,)"
            )
        if self.run and make_config(self.run["preset"], **self.run["overrides"]) != config:
            warnings.warn(f"policy {self.name}: evaluated on another configuration than trained on", stacklevel=2)
        self.config = config

    def act(self, observation: np.ndarray) -> np.ndarray:
        obs = torch.from_numpy(self.layout.normalize(observation, self.config)[None])
        with torch.no_grad():
            inputs = self.module.forward_inference({"obs": obs})["action_dist_inputs"]
            action = self.distribution.from_logits(inputs).to_deterministic().sample()[0]
        return np.clip(action.numpy(), -1.0, 1.0).astype(np.float32)
