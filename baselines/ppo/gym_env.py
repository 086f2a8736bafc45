"""``FollowerGymEnv``: one follower as a single-agent ``gymnasium.Env`` (the leader and the other followers fly fixed
policies). Passes SB3's and Gymnasium's ``check_env``. It observes ``FollowerFeatures`` of the follower's own
observation and is rewarded with ``TrainReward`` (``baselines.training``), as the VecEnv's slots.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

import formation_env
from baselines.training.features import FollowerFeatures
from baselines.training.fixed import PolicyFactory, make_fixed_policies, reset_policy
from baselines.training.reward import TrainReward


class FollowerGymEnv(gymnasium.Env):
    """One follower as a single-agent ``gymnasium.Env``; the leader and the other followers fly fixed policies.

    Args:
        scenario: scenario name or ``Scenario``.
        follower: the learning follower (``"follower_1"`` ...).
        leader: fixed leader policy (``"pd"``, ``"nmpc"``, ``"hover"`` or a factory ``env -> policies``).
        others: fixed policy of the other followers (same choices).
        features: follower feature set (``FEATURE_SETS``).
        reward: the training reward; ``None`` uses the env's reward unchanged.
        max_cycles: passed to ``formation_env.parallel_env``.
        render_mode: passed to ``formation_env.parallel_env``.
        env_options: passed to ``formation_env.parallel_env``.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 20}

    def __init__(
        self,
        scenario: Any = "paper-2",
        follower: str = "follower_1",
        leader: str | PolicyFactory = "pd",
        others: str | PolicyFactory = "pd",
        features: str = "relative",
        reward: TrainReward | None = TrainReward(),
        max_cycles: int | None = None,
        render_mode: str | None = None,
        env_options: dict | None = None,
    ) -> None:
        self.env = formation_env.parallel_env(scenario, max_cycles=max_cycles, render_mode=render_mode,
                                              **(env_options or {}))
        if follower not in self.env.possible_agents[1:]:
            raise ValueError(f"follower must be one of {self.env.possible_agents[1:]}, got {follower!r}")
        self.follower = follower
        self.render_mode = render_mode
        fixed = {"leader": make_fixed_policies(leader, self.env)["leader"]}
        if len(self.env.possible_agents) > 2:
            other = make_fixed_policies(others, self.env)
            fixed.update({a: other[a] for a in self.env.possible_agents[1:] if a != follower})
        self.fixed = fixed
        self.features = FollowerFeatures(self.env.observation_layout(follower), features)
        self.observation_space = self.features.space
        self.action_space = spaces.Box(-1.0, 1.0, (4,), np.float32)
        self.reward_fn = reward
        self._obs: dict[str, np.ndarray] = {}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        obs, infos = self.env.reset(seed=seed, options=options)
        for policy in self.fixed.values():
            reset_policy(policy)
        self._obs = obs
        return self.features(obs[self.follower]), dict(infos[self.follower])

    def step(self, action: np.ndarray):
        if not self.env.agents:
            raise RuntimeError("step() before reset() or after the episode ended; call reset()")
        act = {a: policy(self._obs[a]) for a, policy in self.fixed.items()}
        act[self.follower] = np.asarray(action, dtype=np.float32)
        obs, rew, term, trunc, info = self.env.step(act)
        self._obs = obs
        terminated = bool(term[self.follower])
        truncated = bool(trunc[self.follower]) and not terminated
        f_info = dict(info[self.follower])
        r = rew[self.follower]
        if self.reward_fn is not None:
            r = self.reward_fn(r, f_info["formation_error"], terminated)
        return self.features(obs[self.follower]), float(r), terminated, truncated, f_info

    def render(self):
        return self.env.render()

    def close(self) -> None:
        self.env.close()
