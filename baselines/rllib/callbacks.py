"""``FormationMetricsCallback``: logs the formation-episode statistics of ``FormationMultiAgentEnv`` into RLlib's
metrics (``env_runners/formation/...``), since RLlib's episode returns are sums over windows of B formations."""

from __future__ import annotations

from typing import Any

from ray.rllib.callbacks.callbacks import RLlibCallback

METRIC_PREFIX = "formation"


class FormationMetricsCallback(RLlibCallback):
    """After every ``sample()``: the mean of each statistic over the formation episodes that ended in it."""

    def on_sample_end(self, *, env_runner: Any = None, metrics_logger: Any = None, samples: Any = None,
                      **kwargs: Any) -> None:
        if env_runner is None or metrics_logger is None or getattr(env_runner, "env", None) is None:
            return
        for sub in getattr(env_runner.env, "envs", []) or []:
            env = getattr(sub, "unwrapped", sub)
            pop = getattr(env, "pop_episode_stats", None)
            if pop is None:
                continue
            for stats in pop():
                metrics_logger.log_value((METRIC_PREFIX, "episodes"), 1, reduce="sum")
                for key, value in stats.items():
                    metrics_logger.log_value((METRIC_PREFIX, key), value, reduce="mean", window=100)
