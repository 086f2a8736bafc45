"""The PPO hyper-parameters both trainers start from, defined once: ``baselines.ppo.train.TrainConfig`` (SB3) and
``baselines.rllib.config.RLlibTrainConfig`` (RLlib) take their defaults from ``PPO_DEFAULTS``, each under its
library's name (RLlib: ``lambda_``, ``clip_param``, ``entropy_coeff``, ``vf_loss_coeff``, ``grad_clip``,
``num_epochs``, ``hidden``).

What differs between the two on purpose is not here: the batch sizes (SB3 counts steps per follower slot and
rollout, RLlib agent steps per iteration), SB3's learning-rate decay and ``target_kl``, RLlib's ``vf_clip_param``.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class PPOHyperparameters:
    """PPO's hyper-parameters (SB3's names).

    Attributes:
        learning_rate: Adam's step size (SB3: the start of its linear decay).
        gamma: discount factor.
        gae_lambda: GAE's lambda.
        clip_range: PPO's ratio clip epsilon.
        ent_coef: entropy bonus weight.
        vf_coef: weight of the value loss.
        max_grad_norm: gradient-norm clip.
        n_epochs: SGD passes over each batch.
        log_std_init: initial log std of the Gaussian actions (std 0.135 of a normalised action).
        net_arch: hidden layer widths of the policy and value MLPs.
        activation: their activation.
    """

    learning_rate: float = 3e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    n_epochs: int = 10
    log_std_init: float = -2.0
    net_arch: tuple[int, ...] = (64, 64)
    activation: str = "tanh"


PPO_DEFAULTS = PPOHyperparameters()
"""The defaults of both trainers' settings."""
