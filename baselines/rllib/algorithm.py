"""The RLlib ``PPOConfig`` of an ``RLlibTrainConfig`` (new API stack): ``build_ppo_config``.

Multi-agent PPO: one ``"leader"`` module and one ``"follower"`` module shared by every follower, mapped by
``baselines.rllib.env.policy_mapping_fn``; with a fixed leader (``leader="pd"`` / ``"nmpc"``) only the follower
module exists and is trained (``policies_to_train``), the leader being flown inside the env.

Step counts: one env step of ``FormationMultiAgentEnv`` is one control step of B formations, so the batch is
counted in agent steps (``count_steps_by="agent_steps"``): ``batch_size`` agent steps per iteration, summed over
runners and modules; ``minibatch_size`` rows of each module per SGD step (RLlib's rule for multi-agent batches).
"""

from __future__ import annotations

from typing import Any

from baselines.rllib.config import RLlibTrainConfig
from baselines.rllib.env import FormationMultiAgentEnv, policy_mapping_fn
from baselines.training.hyperparameters import PPO_DEFAULTS


def module_spaces(cfg: RLlibTrainConfig) -> dict[str, tuple[Any, Any]]:
    """(observation space, action space) of each module, from a probe env (B = 1)."""
    probe = FormationMultiAgentEnv({**cfg.env_config(), "num_formations": 1})
    return dict(probe.module_spaces)


def build_ppo_config(cfg: RLlibTrainConfig, env: Any = None, env_config: dict | None = None):
    """The ``PPOConfig`` of ``cfg`` (new API stack). ``env`` replaces ``FormationMultiAgentEnv`` (the benchmark's
    ``ParallelPettingZooEnv`` reference), with ``env_config``."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    from baselines.rllib.callbacks import FormationMetricsCallback
    from baselines.rllib.module import FormationPPOModule
    from baselines.rllib.runner import FormationEnvRunner

    spaces = module_spaces(cfg)
    model_config = {"fcnet_hiddens": list(cfg.hidden), "fcnet_activation": PPO_DEFAULTS.activation,
                    "head_fcnet_hiddens": [], "vf_share_layers": False, "log_std_init": cfg.log_std_init}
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
