"""The RLlib module of each policy: RLlib's default PPO torch module with a small initial action noise.

RLlib's default Gaussian head starts with log std ~ 0 (std 1 in a [-1, 1] action box): every quad then flips within
a few steps and PPO learns mostly from crashes. ``FormationPPOModule`` sets the log-std half of the policy head's
output bias to ``model_config["log_std_init"]`` and shrinks that layer's initial weights (``"head_init_scale"``),
as the SB3 path does with ``log_std_init``. Everything else (encoder, value head, training) is RLlib's.
"""

from __future__ import annotations

import torch
from ray.rllib.algorithms.ppo.torch.default_ppo_torch_rl_module import DefaultPPOTorchRLModule

LOG_STD_INIT = -2.0
"""Initial log std of the actions (std 0.14 in the [-1, 1] box, as the SB3 recipe)."""
HEAD_INIT_SCALE = 0.01
"""Factor on the policy head's last-layer initial weights (a near-deterministic hover at the start)."""


class FormationPPOModule(DefaultPPOTorchRLModule):
    """``DefaultPPOTorchRLModule`` whose initial actions are near 0 (hover) with std exp(``log_std_init``)."""

    def setup(self) -> None:
        super().setup()
        if getattr(self, "inference_only", False) and not hasattr(self, "pi"):
            return
        log_std_init = float(self.model_config.get("log_std_init", LOG_STD_INIT))
        scale = float(self.model_config.get("head_init_scale", HEAD_INIT_SCALE))
        last = [m for m in self.pi.modules() if isinstance(m, torch.nn.Linear)][-1]
        n_act = last.out_features // 2
        with torch.no_grad():
            last.weight.mul_(scale)
            last.bias[:n_act].zero_()
            last.bias[n_act:].fill_(log_std_init)
