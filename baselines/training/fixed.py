"""Fixed policies: the controllers that fly the agents that do not learn (the leader, the other followers), by the
name of a leading controller of the registry ``baselines.controllers`` (``nmpc``, ``pd``, ``hover``, and any
registered) or by a factory ``env -> {agent: policy}``."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from baselines import controllers

Policy = Callable[[np.ndarray], np.ndarray]
PolicyFactory = Callable[[Any], dict[str, Policy]]


def fixed_policy_names() -> tuple[str, ...]:
    """The names usable as fixed policies: the registry's controllers that can lead
    (``baselines.controllers.leader_names()``, read when called, so a controller registered later is included)."""
    return tuple(controllers.leader_names())


def make_fixed_policies(kind: str | PolicyFactory, env: Any, **kwargs: Any) -> dict[str, Policy]:
    """Policies for every agent of ``env``: a name of ``fixed_policy_names()`` (``"pd"`` = ``baselines.pd``,
    ``"nmpc"`` = ``baselines.nmpc``, ``"hover"``, or any leading controller of ``baselines.controllers``), or a
    factory ``env -> dict[agent, policy]``."""
    if callable(kind):
        return kind(env)
    try:
        entry = controllers.get_leader(kind)
    except ValueError:
        raise ValueError(f"unknown fixed policy {kind!r}; valid: {list(fixed_policy_names())} or a factory "
                         "env -> policies") from None
    return entry.family(env, **kwargs)


def reset_policy(policy: Any) -> None:
    """``policy.reset()`` if it has one (a stateful controller: NMPC warm starts, PD's stats)."""
    reset = getattr(policy, "reset", None)
    if reset is not None:
        reset()


def follower_policies(spec: str | PolicyFactory, env: Any) -> dict:
    """The follower policies of ``spec`` on ``env``: a factory ``env -> {agent: policy}`` or a registry name
    ``name`` / ``name:PATH`` (``baselines.controllers``; the leader it would pair with is not used)."""
    if callable(spec):
        policies = spec(env)
    else:
        name, _, path = spec.partition(":")
        policies = controllers.make_policies(name, env, path or None, leader="hover")
    return {a: policies[a] for a in env.possible_agents[1:]}
