"""The fixed leader of many formations as one batched policy (``batched_leader``), as the SB3 VecEnv and the RLlib
env fly it beside the learning followers."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

import formation_env
from baselines import controllers
from baselines.training.fixed import PolicyFactory, make_fixed_policies, reset_policy


def batched_leader(kind: str | PolicyFactory, scenario: Any, n_formations: int, max_cycles: int | None,
                   env_options: dict | None, **kwargs: Any) -> BatchedLeader:
    """The fixed leader (``make_fixed_policies``' ``kind``) of ``n_formations`` formations as one batched policy
    (see ``BatchedLeader``)."""
    probe = formation_env.parallel_env(scenario, max_cycles=max_cycles, **(env_options or {}))
    if not callable(kind) and kind in controllers.leader_names() and controllers.get(kind).batchable:
        return BatchedLeader(make_fixed_policies(kind, probe, **kwargs)["leader"].batch, [])
    return BatchedLeader(None, [make_fixed_policies(kind, probe, **kwargs)["leader"] for _ in range(n_formations)])


class BatchedLeader:
    """Leader actions (E, 4) from leader observations (E, n_L): one compiled call (``batch``) when the policy has
    no per-formation state (PD, hover), else one policy object per formation (NMPC warm starts)."""

    def __init__(self, batch: Callable[[np.ndarray], np.ndarray] | None, policies: list[Any]) -> None:
        self._batch, self.policies = batch, policies

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        if self._batch is not None:
            return self._batch(obs)
        return np.stack([policy(o) for policy, o in zip(self.policies, obs)])

    def reset(self, formations: np.ndarray) -> None:
        for k in formations.tolist():
            if self.policies:
                reset_policy(self.policies[k])
