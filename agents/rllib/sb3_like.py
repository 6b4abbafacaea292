"""RLlib's PPO module and learner set up as SB3's ``PPO("MlpPolicy")`` is (docs/rllib.md).

:class:`SB3InitPPOModule` is RLlib's default PPO module (with ``vf_share_layers=False`` and
``free_log_std=True``: SB3's separate 64x64 actor and critic and its state-independent log-std,
0 at the start) with SB3's orthogonal initialisation: gain sqrt(2) in the hidden layers, 0.01 in
the action mean's layer, 1 in the value's, biases 0. :class:`SB3AdamPPOLearner` is RLlib's PPO
learner with SB3's Adam epsilon (1e-5; torch's default, RLlib's, is 1e-8).
"""

from __future__ import annotations

import math

import torch
from ray.rllib.algorithms.ppo.torch.default_ppo_torch_rl_module import DefaultPPOTorchRLModule
from ray.rllib.algorithms.ppo.torch.ppo_torch_learner import PPOTorchLearner

ADAM_EPS = 1e-5  #: SB3's PPO optimizer's epsilon


def orthogonal(layers: torch.nn.Module, gain: float) -> None:
    for layer in layers.modules():
        if isinstance(layer, torch.nn.Linear):
            torch.nn.init.orthogonal_(layer.weight, gain)
            torch.nn.init.zeros_(layer.bias)


class SB3InitPPOModule(DefaultPPOTorchRLModule):
    """RLlib's default PPO module, its weights initialised as SB3's (module docstring)."""

    def setup(self) -> None:
        super().setup()
        orthogonal(self.encoder, math.sqrt(2))
        orthogonal(self.pi.net, 0.01)
        if hasattr(self, "vf"):  # not in the env runners' inference-only copies
            orthogonal(self.vf.net, 1.0)


class SB3AdamPPOLearner(PPOTorchLearner):
    """RLlib's PPO learner with Adam's epsilon at SB3's 1e-5."""

    def configure_optimizers_for_module(self, module_id, config=None) -> None:
        params = self.get_parameters(self._module[module_id])
        optimizer = torch.optim.Adam(params, eps=ADAM_EPS)
        self.register_optimizer(module_id=module_id, optimizer=optimizer, params=params, lr_or_lr_schedule=config.lr)
