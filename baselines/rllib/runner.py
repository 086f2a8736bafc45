"""``FormationEnvRunner``: RLlib's ``MultiAgentEnvRunner`` with sample counts per module instead of per agent ID.

``FormationMultiAgentEnv`` gives every formation episode new agent IDs (``baselines.rllib.env``), so RLlib's
per-agent-ID metrics (``num_agent_steps_sampled/<agent id>``, ``agent_episode_returns_mean/<agent id>``) would grow
by B x (M + 1) keys per formation episode, and RLlib 2.61 then sums windows of IDs that got no new samples into a
NaN (``synchronous_parallel_sample``: "cannot convert float NaN to integer"). This runner logs the agent steps
under the module ID (``leader``, ``follower``) and drops the per-agent episode dicts; RLlib's sampling, connectors
and episodes are unchanged. It overrides two private methods of ``MultiAgentEnvRunner``, which is why the
``[rllib]`` extra pins ``ray[rllib]`` to the tested minor version.
"""

from __future__ import annotations

from collections import Counter
from typing import Any

from ray.rllib.env.multi_agent_env_runner import MultiAgentEnvRunner
from ray.rllib.utils.metrics import (
    NUM_AGENT_STEPS_SAMPLED,
    NUM_AGENT_STEPS_SAMPLED_LIFETIME,
    NUM_ENV_STEPS_SAMPLED,
    NUM_ENV_STEPS_SAMPLED_LIFETIME,
    NUM_EPISODES,
    NUM_EPISODES_LIFETIME,
    NUM_MODULE_STEPS_SAMPLED,
    NUM_MODULE_STEPS_SAMPLED_LIFETIME,
)


class FormationEnvRunner(MultiAgentEnvRunner):
    """``MultiAgentEnvRunner`` whose agent metrics are keyed by module (module docstring). A remote runner
    (``worker_index`` > 0) runs torch on one thread: it owns one CPU (``num_cpus_per_env_runner=1``), and more
    threads only contend with the other runners and the learner for the cores."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        if int(kwargs.get("worker_index", 0) or 0) > 0:
            import torch

            torch.set_num_threads(1)
        super().__init__(*args, **kwargs)

    def _increase_sampled_metrics(self, num_steps: int, next_obs: dict, episode: Any) -> int:
        self.metrics.log_value(NUM_ENV_STEPS_SAMPLED, num_steps, reduce="sum")
        self.metrics.log_value(NUM_ENV_STEPS_SAMPLED_LIFETIME, num_steps, reduce="lifetime_sum",
                               with_throughput=True)
        if episode.is_done:
            self.metrics.log_value(NUM_EPISODES, 1, reduce="sum")
            self.metrics.log_value(NUM_EPISODES_LIFETIME, 1, reduce="lifetime_sum")
        for module_id, count in Counter(episode.module_for(aid) for aid in next_obs).items():
            self.metrics.log_value((NUM_AGENT_STEPS_SAMPLED, module_id), count, reduce="sum")
            self.metrics.log_value((NUM_AGENT_STEPS_SAMPLED_LIFETIME, module_id), count, reduce="lifetime_sum")
            self.metrics.log_value((NUM_MODULE_STEPS_SAMPLED, module_id), count, reduce="sum")
            self.metrics.log_value((NUM_MODULE_STEPS_SAMPLED_LIFETIME, module_id), count, reduce="lifetime_sum")
        return num_steps

    def _log_episode_metrics(self, length, ret, sec, agents=None, modules=None, agent_steps=None) -> None:
        super()._log_episode_metrics(length, ret, sec, agents=None)
