"""Training settings (``RLlibTrainConfig``) and the RLlib ``PPOConfig`` built from them (new API stack).

Multi-agent PPO: one ``"leader"`` module and one ``"follower"`` module shared by every follower, mapped by
``baselines.rllib.env.policy_mapping_fn``; with a fixed leader (``leader="pd"`` / ``"nmpc"``) only the follower
module exists and is trained (``policies_to_train``), the leader being flown inside the env.

Step counts: one env step of ``FormationMultiAgentEnv`` is one control step of B formations, so the batch is
counted in agent steps (``count_steps_by="agent_steps"``): ``batch_size`` agent steps per iteration, summed over
runners and modules; ``minibatch_size`` rows of each module per SGD step (RLlib's rule for multi-agent batches).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, fields
from typing import Any

from baselines.ppo.adapters import TrainReward
from baselines.rllib.env import FOLLOWER_MODULE, LEADER_MODULE, LEADER_VELOCITY_L1, LEADERS, policy_mapping_fn

CONFIG_FILE = "rllib_config.json"
"""The run folder's record of the settings (checked on ``--resume``)."""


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
        learning_rate, gamma, lambda_, clip_param, entropy_coeff, grad_clip: PPO's.
        vf_clip_param: RLlib clips each sample's squared value error at this (its default 10 stops the value
            function from learning returns of tens, the crash penalty's scale: the gradient of a clipped sample is
            0), so it is off (inf) by default.
        vf_loss_coeff: weight of the value loss (SB3's vf_coef 0.5).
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
    num_epochs: int = 10
    learning_rate: float = 3e-4
    gamma: float = 0.99
    lambda_: float = 0.95
    clip_param: float = 0.2
    entropy_coeff: float = 0.0
    vf_clip_param: float = math.inf
    vf_loss_coeff: float = 0.5
    grad_clip: float = 0.5
    hidden: tuple[int, ...] = (64, 64)
    log_std_init: float = -2.0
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


def module_spaces(cfg: RLlibTrainConfig) -> dict[str, tuple[Any, Any]]:
    """(observation space, action space) of each module, from a probe env (B = 1)."""
    from baselines.rllib.env import FormationMultiAgentEnv

    probe = FormationMultiAgentEnv({**cfg.env_config(), "num_formations": 1})
    return dict(probe.module_spaces)


def build_ppo_config(cfg: RLlibTrainConfig, env: Any = None, env_config: dict | None = None):
    """The ``PPOConfig`` of ``cfg`` (new API stack). ``env`` replaces ``FormationMultiAgentEnv`` (the benchmark's
    ``ParallelPettingZooEnv`` reference), with ``env_config``."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    from baselines.rllib.callbacks import FormationMetricsCallback
    from baselines.rllib.env import FormationMultiAgentEnv
    from baselines.rllib.module import FormationPPOModule
    from baselines.rllib.runner import FormationEnvRunner

    spaces = module_spaces(cfg)
    model_config = {"fcnet_hiddens": list(cfg.hidden), "fcnet_activation": "tanh", "head_fcnet_hiddens": [],
                    "vf_share_layers": False, "log_std_init": cfg.log_std_init}
    specs = {name: RLModuleSpec(module_class=FormationPPOModule, observation_space=spaces[name][0],
                                action_space=spaces[name][1], model_config=model_config)
             for name in cfg.modules}
    runners = max(cfg.num_env_runners, 1)
    fragment = max(cfg.batch_size // runners, 1)
    config = (
        PPOConfig()
        .api_stack(enable_rl_module_and_learner=True, enable_env_runner_and_connector_v2=True)
        .environment(env=env or FormationMultiAgentEnv, env_config=env_config or cfg.env_config(),
                     disable_env_checking=True, normalize_actions=False, clip_actions=False)
        .env_runners(env_runner_cls=FormationEnvRunner, num_env_runners=cfg.num_env_runners, num_envs_per_env_runner=1,
                     rollout_fragment_length=fragment, num_cpus_per_env_runner=1, episodes_to_numpy=False)
        .multi_agent(count_steps_by="agent_steps", policies=set(cfg.modules), policy_mapping_fn=policy_mapping_fn,
                     policies_to_train=list(cfg.modules))
        .rl_module(rl_module_spec=MultiRLModuleSpec(rl_module_specs=specs))
        .training(train_batch_size_per_learner=fragment * runners, minibatch_size=cfg.minibatch_size,
                  num_epochs=cfg.num_epochs, lr=cfg.learning_rate, gamma=cfg.gamma, lambda_=cfg.lambda_,
                  clip_param=cfg.clip_param, entropy_coeff=cfg.entropy_coeff, vf_clip_param=cfg.vf_clip_param,
                  vf_loss_coeff=cfg.vf_loss_coeff,
                  grad_clip=cfg.grad_clip, use_kl_loss=False)
        .learners(num_learners=0)
        .callbacks(FormationMetricsCallback)
        .debugging(seed=cfg.seed, log_level="ERROR")
        .reporting(metrics_num_episodes_for_smoothing=20)
    )
    return config
