"""One agent of a formation as a Gymnasium env: the others are flown by a registered controller.

``AgentEnv(scenario, agent="follower_1", controller="nmpc", leader="nmpc")`` is the single-agent view Minari needs
(Minari takes Gymnasium envs, not PettingZoo ones): ``reset`` / ``step`` act for ``agent`` only, every other agent of
``formation_env.parallel_env(scenario, **env_options)`` is flown by ``baselines.controllers.make_policies(controller,
env, leader=leader)`` from its own observation. Observations, rewards, terminations, truncations and infos are the
parallel env's for ``agent`` (the info's ``termination_reason`` as its int code), so an episode of this env with the
controller's own actions for ``agent`` is bit for bit the parallel env's episode of the same seed.

The demonstration datasets (``baselines.imitation.dataset``) name this env in their Minari ``env_spec``
(``ENV_ID`` and the keyword arguments above), so ``dataset.recover_environment()`` rebuilds the env they were
recorded in.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

ENV_ID = "formation-env/Agent-v0"
ENTRY_POINT = "baselines.imitation.agent_env:AgentEnv"
NUMERIC_INFOS = ("formation_error", "slot_error", "velocity_error", "attitude_error", "speed", "speed_violation",
                 "message_age", "connected", "action_clipped", "termination_reason")
"""The parallel env's per-agent info keys, in the order they are recorded (``termination_reason`` as its int code)."""


def numeric_info(info: dict) -> dict[str, Any]:
    """The ``NUMERIC_INFOS`` of one agent's info dict: floats, bools and the termination code as an int."""
    row: dict[str, Any] = {}
    for key in NUMERIC_INFOS:
        value = info[key]
        if key == "termination_reason":
            row[key] = np.int64(int(value))
        elif isinstance(value, (bool, np.bool_)):
            row[key] = np.bool_(value)
        else:
            row[key] = np.float64(value)
    return row


class AgentEnv(gymnasium.Env):
    """``agent`` of a formation; the other agents flown by ``controller`` (followers) and ``leader``.

    Args:
        scenario: built-in scenario name.
        agent: the agent this env acts for (``"leader"`` or ``"follower_i"``).
        controller: registered controller (``baselines.controllers``) flying the other followers.
        leader: leading controller flying the leader (unless ``agent`` is the leader or the controller brings its own).
        env_options: options of the parallel env (``formation_env.EnvConfig`` fields).
        max_cycles: episode length (None: the scenario's).
        controller_path: the controller's ``PATH`` (``name:PATH``), if it takes one.
    """

    metadata = {"render_modes": []}

    def __init__(self, scenario: str = "paper-2", agent: str = "follower_1", controller: str = "nmpc",
                 leader: str = "nmpc", env_options: dict | None = None, max_cycles: int | None = None,
                 controller_path: str | None = None) -> None:
        import formation_env
        from baselines import controllers

        self.env = formation_env.parallel_env(scenario, max_cycles=max_cycles, **dict(env_options or {}))
        if agent not in self.env.possible_agents:
            raise ValueError(f"unknown agent {agent!r}; agents of {scenario}: {self.env.possible_agents}")
        self.agent = agent
        self.policies = controllers.make_policies(controller, self.env, controller_path, leader=leader)
        self.observation_space = self.env.observation_space(agent)
        self.action_space = spaces.Box(-1.0, 1.0, (4,), np.float32)
        self._obs: dict[str, np.ndarray] = {}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        for policy in self.policies.values():
            if hasattr(policy, "reset"):
                policy.reset()
        self._obs, infos = self.env.reset(seed=seed, options=options)
        return self._obs[self.agent], numeric_info(infos[self.agent])

    def expert_action(self) -> np.ndarray:
        """The controller's action for ``agent`` on the current observation (it steps the controller's state)."""
        return self.policies[self.agent](self._obs[self.agent])

    def step(self, action: np.ndarray):
        if not self.env.agents:
            raise RuntimeError("step() after the episode ended; call reset()")
        actions = {a: self.policies[a](self._obs[a]) for a in self.env.agents if a != self.agent}
        actions[self.agent] = np.asarray(action, dtype=np.float32)
        self._obs, rewards, terms, truncs, infos = self.env.step(actions)
        a = self.agent
        return self._obs[a], float(rewards[a]), bool(terms[a]), bool(truncs[a]), numeric_info(infos[a])

    def close(self) -> None:
        self.env.close()
