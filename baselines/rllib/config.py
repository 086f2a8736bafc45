"""Training settings of an RLlib run (``RLlibTrainConfig``) and the names of its modules; plain data, no Ray: a run
folder's settings and checkpoints are read without it (``baselines.rllib.checkpoints``), and the RLlib ``PPOConfig``
is built from them in ``baselines.rllib.algorithm``.

Multi-agent PPO: one ``"leader"`` module (``LEADER_MODULE``) and one ``"follower"`` module (``FOLLOWER_MODULE``)
shared by every follower; with a fixed leader (``leader="pd"`` / ``"nmpc"``) only the follower module exists and is
trained, the leader being flown inside the env.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, fields
from typing import Any

from baselines.training.hyperparameters import PPO_DEFAULTS
from baselines.training.reward import TrainReward

CONFIG_FILE = "rllib_config.json"
"""The run folder's record of the settings (checked on ``--resume``)."""
LEADER_MODULE, FOLLOWER_MODULE = "leader", "follower"
"""The RLlib module IDs (``baselines.rllib.env.policy_mapping_fn`` maps every agent to one of them)."""
LEADERS = ("learned", "pd", "nmpc")
"""``RLlibTrainConfig.leader``: a leader module trained jointly, or a fixed leader flown inside the env."""
LEADER_VELOCITY_L1 = 2.0
"""Default weight [s/m] of the learned leader's extra tracking term min(||v_hat_L - v_L||, cap) (eq. 19)."""


@dataclass(frozen=True)
class RLlibTrainConfig:
    """Settings of one RLlib training run (the ``formation-env rllib train`` options).

    Attributes:
        scenario: built-in scenario name.
        leader: ``"learned"`` (a leader module trained jointly), ``"pd"`` or ``"nmpc"`` (fixed, not trained).
        num_env_runners: remote env-runner actors (0: sample in the driver process).
        formations_per_runner: B, formations stepped by one env-runner env per call.
        batch_size: agent steps per training iteration (summed over runners and modules).
        minibatch_size: rows of each module per SGD minibatch.
        num_epochs: SGD passes over each batch.
        learning_rate, gamma, lambda_, clip_param, entropy_coeff, grad_clip: PPO's (defaults ``PPO_DEFAULTS``).
        vf_clip_param: RLlib clips each sample's squared value error at this (its default 10 stops the value
            function from learning returns of tens, the crash penalty's scale: the gradient of a clipped sample is
            0), so it is off (inf) by default.
        vf_loss_coeff: weight of the value loss (SB3's vf_coef).
        hidden: hidden layer sizes of the policy and value MLPs.
        log_std_init: initial log std of the actions (``FormationPPOModule``).
        max_cycles: training episode length in steps (None: the scenario's, 800).
        leader_velocity_l1: the learned leader's extra tracking weight [s/m] (``FormationMultiAgentEnv``).
        reward: the ``TrainReward`` fields (default the SB3 recipe's).
        seed: base seed (formation e of runner w: seed + w * B + e; RLlib's own seed).
        checkpoint_every: iterations between checkpoints (the last one is always saved).
    """

    scenario: str = "paper-2"
    leader: str = "learned"
    num_env_runners: int = 0
    formations_per_runner: int = 32
    batch_size: int = 16384
    minibatch_size: int = 1024
    num_epochs: int = PPO_DEFAULTS.n_epochs  # PPO's defaults are defined once, shared with SB3
    learning_rate: float = PPO_DEFAULTS.learning_rate
    gamma: float = PPO_DEFAULTS.gamma
    lambda_: float = PPO_DEFAULTS.gae_lambda
    clip_param: float = PPO_DEFAULTS.clip_range
    entropy_coeff: float = PPO_DEFAULTS.ent_coef
    vf_clip_param: float = math.inf
    vf_loss_coeff: float = PPO_DEFAULTS.vf_coef
    grad_clip: float = PPO_DEFAULTS.max_grad_norm
    hidden: tuple[int, ...] = PPO_DEFAULTS.net_arch
    log_std_init: float = PPO_DEFAULTS.log_std_init
    max_cycles: int | None = None
    leader_velocity_l1: float = LEADER_VELOCITY_L1
    reward: dict = field(default_factory=lambda: TrainReward().as_dict())
    seed: int = 0
    checkpoint_every: int = 5

    def __post_init__(self) -> None:
        if self.leader not in LEADERS:
            raise ValueError(f"leader must be one of {list(LEADERS)}, got {self.leader!r}")
        for name in ("formations_per_runner", "batch_size", "minibatch_size", "num_epochs", "checkpoint_every"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)!r}")
        if self.num_env_runners < 0:
            raise ValueError(f"num_env_runners must be >= 0, got {self.num_env_runners}")
        if self.max_cycles is not None and self.max_cycles < 1:
            raise ValueError(f"max_cycles must be >= 1, got {self.max_cycles}")
        unknown = sorted(set(self.reward) - set(TrainReward().as_dict()))
        if unknown:
            raise ValueError(f"unknown reward field(s) {unknown}; valid: {sorted(TrainReward().as_dict())}")
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))

    @property
    def modules(self) -> tuple[str, ...]:
        """The RLlib modules of the run (all of them trained)."""
        return (LEADER_MODULE, FOLLOWER_MODULE) if self.leader == "learned" else (FOLLOWER_MODULE,)

    def env_config(self) -> dict[str, Any]:
        """``env_config`` of ``FormationMultiAgentEnv``."""
        return {"scenario": self.scenario, "num_formations": self.formations_per_runner, "leader": self.leader,
                "max_cycles": self.max_cycles, "seed": self.seed, "reward": dict(self.reward),
                "leader_velocity_l1": self.leader_velocity_l1}

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=1, sort_keys=True)

    @classmethod
    def from_dict(cls, data: dict) -> RLlibTrainConfig:
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"unknown setting(s) {unknown} in the saved config")
        data = dict(data)
        if "hidden" in data:
            data["hidden"] = tuple(data["hidden"])
        return cls(**data)

    # Settings that may change on --resume (the rest must match the checkpoint's).
    RESUMABLE = ("num_env_runners", "checkpoint_every")

    def mismatches(self, other: RLlibTrainConfig) -> list[str]:
        """``"name: saved -> given"`` for every setting that differs from ``other`` and may not change on resume."""
        mine, theirs = asdict(self), asdict(other)
        return [f"{k}: {theirs[k]!r} (checkpoint) -> {mine[k]!r} (given)" for k in mine
                if k not in self.RESUMABLE and mine[k] != theirs[k]]
