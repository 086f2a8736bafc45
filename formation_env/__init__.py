"""formation_env: decentralised leader-follower quadrotor formation flight as a PettingZoo environment.

>>> import formation_env
>>> env = formation_env.parallel_env("paper-2")
>>> observations, infos = env.reset(seed=0)

``parallel_env`` returns the native ``ParallelEnv``; ``env`` its AEC view (PettingZoo's ``parallel_to_aec``);
``raw_env`` is the unwrapped ``ParallelEnv`` class. ``hover_states`` builds ``reset(options={"initial_states": ...})``.
``vector_env`` holds many formations in one batched world (arrays in and out, ``formation_env.vector``), and
``follower_vector_env`` is its followers as a ``gymnasium.vector.VectorEnv``.
"""

from __future__ import annotations

from typing import Any

from formation_env.actions import action_to_input, input_to_action
from formation_env.aec import to_aec
from formation_env.config import EnvConfig
from formation_env.dynamics import QuadrotorParams
from formation_env.env import PRIVILEGED_INFOS, FormationParallelEnv
from formation_env.formations import grid_offsets, grid_scenario, ring_offsets, ring_scenario
from formation_env.initial_states import RandomStart, hover_states
from formation_env.paths import RandomSmoothPath, TurnsPath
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
from formation_env.termination import TERMINATION_REASONS, termination_name
from formation_env.vector import FollowerVectorEnv, FormationVectorEnv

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


def vector_env(scenario: str | Scenario = "paper-2", num_envs: int = 1, max_cycles: int | None = None,
               seed: int | None = None, parallel: bool = True, copy: bool = True,
               autoreset_mode: str = "same_step", render_mode: str | None = None,
               **options: Any) -> FormationVectorEnv:
    """``num_envs`` formations in one batched world (see ``FormationVectorEnv``): formation e flies like
    ``parallel_env(scenario, ...)`` after ``reset(seed=seed + e)``; finished formations reset automatically
    (``autoreset_mode``: Gymnasium's ``"same_step"`` (default) or ``"next_step"``). ``copy=False`` returns the env's
    own buffers, overwritten by the next step (no allocation per step). ``render_mode="rgb_array"``: ``render()``."""
    return FormationVectorEnv(scenario, num_envs, max_cycles=max_cycles, seed=seed, parallel=parallel, copy=copy,
                              autoreset_mode=autoreset_mode, render_mode=render_mode, **options)


def follower_vector_env(scenario: str | Scenario = "paper-2", num_envs: int = 1, leader: Any = "hover",
                        max_cycles: int | None = None, seed: int | None = None, autoreset_mode: str = "same_step",
                        render_mode: str | None = None, **options: Any) -> FollowerVectorEnv:
    """The followers of ``vector_env(...)`` as a ``gymnasium.vector.VectorEnv`` of ``num_envs * M`` slots, with a
    fixed batched leader policy (``"hover"`` or ``obs (E, n_L) -> actions (E, 4)``); ``autoreset_mode`` and
    ``render_mode`` as ``vector_env``'s (``"next_step"`` for Gymnasium's observation wrappers)."""
    return vector_env(scenario, num_envs, max_cycles=max_cycles, seed=seed, autoreset_mode=autoreset_mode,
                      render_mode=render_mode, **options).follower_view(leader)


__all__ = [
    "RandomStart",
    "RandomSmoothPath",
    "TurnsPath",
    "PRIVILEGED_INFOS", "ConstantVelocity", "CostWeights", "DisplacedStart", "EnvConfig", "FormationParallelEnv",
    "QuadrotorParams", "Scenario", "SinusoidalVelocity", "action_to_input", "custom_scenario", "env", "hover_states",
    "input_to_action", "make_scenario", "parallel_env", "raw_env", "scenario_names", "TERMINATION_REASONS",
    "termination_name", "FollowerVectorEnv", "FormationVectorEnv", "follower_vector_env", "vector_env",
    "grid_offsets", "grid_scenario", "ring_offsets", "ring_scenario",
]
