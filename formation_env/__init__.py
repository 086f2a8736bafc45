"""formation_env: decentralised leader-follower quadrotor formation flight as a PettingZoo environment.

>>> import formation_env
>>> env = formation_env.parallel_env("paper-2")
>>> observations, infos = env.reset(seed=0)

``parallel_env`` returns the native ``ParallelEnv``; ``env`` its AEC view (PettingZoo's ``parallel_to_aec``);
``raw_env`` is the unwrapped ``ParallelEnv`` class. ``hover_states`` builds ``reset(options={"initial_states": ...})``.
"""

from __future__ import annotations

from typing import Any

from formation_env.actions import action_to_input, input_to_action
from formation_env.aec import to_aec
from formation_env.config import EnvConfig
from formation_env.dynamics import QuadrotorParams
from formation_env.env import PRIVILEGED_INFOS, FormationParallelEnv
from formation_env.initial_states import hover_states
from formation_env.rewards import CostWeights
from formation_env.scenarios import (
    ConstantVelocity,
    DisplacedStart,
    Scenario,
    SinusoidalVelocity,
    custom_scenario,
    make_scenario,
    scenario_names,
)

__version__ = "0.1.0"

raw_env = FormationParallelEnv


def parallel_env(scenario: str | Scenario = "paper-2", max_cycles: int | None = None,
                 render_mode: str | None = None, **options: Any) -> FormationParallelEnv:
    """The formation env as a PettingZoo ``ParallelEnv`` (see ``FormationParallelEnv`` and ``EnvConfig``)."""
    return FormationParallelEnv(scenario, max_cycles=max_cycles, render_mode=render_mode, **options)


def env(scenario: str | Scenario = "paper-2", max_cycles: int | None = None,
        render_mode: str | None = None, **options: Any):
    """The formation env as a PettingZoo AEC env (``parallel_to_aec`` of ``parallel_env``, checking each action as
    it is given, see ``formation_env.aec``)."""
    return to_aec(parallel_env(scenario, max_cycles=max_cycles, render_mode=render_mode, **options))


__all__ = [
    "PRIVILEGED_INFOS", "ConstantVelocity", "CostWeights", "DisplacedStart", "EnvConfig", "FormationParallelEnv",
    "QuadrotorParams", "Scenario", "SinusoidalVelocity", "action_to_input", "custom_scenario", "env", "hover_states",
    "input_to_action", "make_scenario", "parallel_env", "raw_env", "scenario_names",
]
