"""``FormationMultiAgentEnv``: an RLlib ``MultiAgentEnv`` that steps B formations of the batched world per call.

## Description
One env-runner env holds ``formation_env.vector_env(scenario, B)``: one compiled call steps all B formations, and
RLlib's connectors batch the module forward pass over every agent of one policy (B leaders, B x M followers). This
replaces RLlib's ``ParallelPettingZooEnv`` (one formation per env, Python copies per vector slot).

## Agents
Agent IDs are ``"f{e}.{n}/leader"`` and ``"f{e}.{n}/follower_{i}"``: formation e, its n-th episode inside the current
RLlib episode. ``policy_mapping_fn`` maps ``.../leader`` to the module ``"leader"`` and every follower to the shared
module ``"follower"``. With a fixed leader (``leader="pd"`` or ``"nmpc"``) the leaders are flown inside the env by
that controller (PD: one compiled call over the B leaders) and only followers are RLlib agents.

## Observations, actions, rewards
* observations: ``LeaderFeatures`` / ``FollowerFeatures("relative")`` of each agent's own observation
  (``baselines.training.features``); actions: ``Box(-1, 1, (4,))``, the env's normalised actions.
* rewards: ``TrainReward`` of the training layer (``baselines.training.reward``, the SB3 path's too): the env's reward
  (minus the stage cost of eq. 12 / eq. 17) clipped at ``-env_clip``, plus the alive bonus, minus
  ``formation_l1`` x the agent's formation error (a follower: its ||e|| of eq. 9b; the leader: the followers'
  RMS, its ``formation_error`` info), minus the crash penalty on a real termination. The leader also pays
  ``leader_velocity_l1`` x min(||v_hat_L - v_L||, ``LEADER_VELOCITY_CAP``) [s/m] (its eq. 19 tracking error,
  capped so that a falling leader's large error never makes a step cost more than the alive bonus pays, which
  would make crashing early the cheapest way out), times ``TrainReward.scale``.

## Episode ends and autoreset
The world resets a finished formation in the same step (``vector_env``'s ``SAME_STEP`` mode). Its agents get
``terminated`` (a crash) or ``truncated`` (the time limit) with their final observation, and the formation's next
episode enters the same step under new agent IDs (n + 1), so no formation step is lost and every transition is
exactly ``vector_env``'s. After ``horizon`` steps, or once ``max_restarts`` (B) formation episodes have ended in
it (RLlib keeps every finished agent of an episode until the episode ends, and its per-step cost grows with them),
the env ends the
RLlib episode (``"__all__"`` truncated: the ongoing formation episodes are bootstrapped there with the value
function, as at the cut at the end of every ``sample()``), and the next ``reset()`` without a seed continues the
world where it is under fresh IDs; a ``reset(seed=S)`` resets every formation (formation e with
``S + e``, as ``vector_env``).

## Statistics
``pop_episode_stats()`` returns (and forgets) one dict per finished formation episode: ``length``,
``terminated``, ``leader_env_return``, ``follower_env_return`` (mean over followers), ``leader_velocity_error``
and ``formation_error`` (means over the episode's steps) and ``final_formation_error`` (the followers' mean at the
last step). The training callback logs them, because RLlib's own episode returns here are sums over windows of B
formations.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from ray.rllib.env.multi_agent_env import MultiAgentEnv

import formation_env
from baselines.rllib.config import FOLLOWER_MODULE, LEADER_MODULE, LEADER_VELOCITY_L1, LEADERS
from baselines.training.features import FollowerFeatures, LeaderFeatures
from baselines.training.leaders import batched_leader
from baselines.training.reward import TrainReward

LEADER_VELOCITY_CAP = 0.25
"""Cap [m/s] of the tracking error in that term (at most 0.5 per step with the default weight)."""


def policy_mapping_fn(agent_id: str, episode: Any = None, **kwargs: Any) -> str:
    """Module of an agent ID of ``FormationMultiAgentEnv`` (or of a plain ``parallel_env``): leader or follower."""
    return LEADER_MODULE if agent_id.endswith("leader") else FOLLOWER_MODULE


class FormationMultiAgentEnv(MultiAgentEnv):
    """B formations of one scenario as one RLlib ``MultiAgentEnv`` (module docstring).

    Args:
        config: RLlib's ``env_config`` (a dict or ``EnvContext``) with the keys ``scenario`` ("paper-2"),
            ``num_formations`` (B, 16), ``leader`` ("learned", "pd", "nmpc"), ``max_cycles`` (None: the
            scenario's), ``horizon`` (steps per RLlib episode; default ``max_cycles``), ``seed`` (None),
            ``reward`` (``TrainReward`` fields as a dict), ``leader_velocity_l1`` (``LEADER_VELOCITY_L1``),
            ``env_options`` (options of ``formation_env.vector_env``), ``parallel`` (False: step the formations on the
            runner's own thread; True: numba's threads for B >= 32), ``max_restarts`` (formation episodes that may
            end in one RLlib episode; default B). Unknown keys are rejected. On an env
            runner with index w (RLlib's ``worker_index``), the default seed is ``seed + w * B``.
    """

    KEYS = ("scenario", "num_formations", "leader", "max_cycles", "horizon", "seed", "reward",
            "leader_velocity_l1", "env_options", "parallel", "max_restarts")

    def __init__(self, config: dict | None = None) -> None:
        super().__init__()
        config = dict(config or {})
        unknown = sorted(set(config) - set(self.KEYS))
        if unknown:
            raise ValueError(f"unknown env_config key(s) {unknown}; valid: {list(self.KEYS)}")
        self.scenario = config.get("scenario", "paper-2")
        self.num_formations = b = int(config.get("num_formations", 16))
        if b < 1:
            raise ValueError(f"num_formations must be >= 1, got {b}")
        self.leader_kind = config.get("leader", "learned")
        if self.leader_kind not in LEADERS:
            raise ValueError(f"leader must be one of {list(LEADERS)}, got {self.leader_kind!r}")
        options = dict(config.get("env_options") or {})
        max_cycles = config.get("max_cycles")
        worker = int(getattr(config, "worker_index", 0) if not isinstance(config, dict) else 0)
        seed = config.get("seed")
        self.base_seed = None if seed is None else int(seed) + worker * b
        self.venv = formation_env.vector_env(self.scenario, b, max_cycles=max_cycles,
                                             parallel=bool(config.get("parallel", False)), **options)
        self.m = m = self.venv.n_followers
        self.horizon = int(config.get("horizon") or self.venv.max_cycles)
        if self.horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {self.horizon}")
        self.max_restarts = int(config.get("max_restarts") or b)
        self.reward = TrainReward(**dict(config.get("reward") or {}))
        self.leader_velocity_l1 = float(config.get("leader_velocity_l1", LEADER_VELOCITY_L1))
        self.learned_leader = self.leader_kind == "learned"
        self.fixed_leader = None if self.learned_leader else batched_leader(
            self.leader_kind, self.scenario, b, max_cycles, options)
        self.leader_features = LeaderFeatures(self.venv.observation_layout("leader"))
        self.follower_features = FollowerFeatures(self.venv.observation_layout("followers"), "relative")
        self.roles = (["leader"] if self.learned_leader else []) + [f"follower_{i}" for i in range(1, m + 1)]
        box = spaces.Box(-1.0, 1.0, (4,), np.float32)
        self.module_spaces = {FOLLOWER_MODULE: (self.follower_features.space, box)}
        if self.learned_leader:
            self.module_spaces[LEADER_MODULE] = (self.leader_features.space, box)
        self._episode = np.zeros(b, dtype=np.int64)
        self.possible_agents = self._ids_of_all()
        self.agents = list(self.possible_agents)
        self.observation_spaces = {a: self.get_observation_space(a) for a in self.possible_agents}
        self.action_spaces = {a: box for a in self.possible_agents}
        self._raw_obs: dict[str, np.ndarray] | None = None
        self._t = 0
        self._restarts = 0
        self._started = False
        self._stats: list[dict[str, float]] = []
        self._sums = np.zeros((b, 4))  # leader env return, follower env return (mean), e_vL, formation error
        self._steps = np.zeros(b, dtype=np.int64)  # steps of each formation's current episode

    # ------------------------------------------------------------------ agents and spaces

    def _ids(self, e: int) -> list[str]:
        n = self._episode[e]
        return [f"f{e}.{n}/{role}" for role in self.roles]

    def _ids_of_all(self) -> list[str]:
        return [a for e in range(self.num_formations) for a in self._ids(e)]

    def get_observation_space(self, agent_id: str) -> spaces.Box:
        return self.module_spaces[policy_mapping_fn(agent_id)][0]

    def get_action_space(self, agent_id: str) -> spaces.Box:
        return self.module_spaces[FOLLOWER_MODULE][1]

    # ------------------------------------------------------------------ reset / step

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Reset every formation (the first call, or with a ``seed``), else continue the world under fresh agent
        IDs (module docstring). Returns ``obs, infos`` for the agents that act next."""
        if seed is None and not self._started:
            seed = self.base_seed
        if seed is not None or not self._started:
            raw, _ = self.venv.reset(seed=seed)
            self._raw_obs = {k: v.copy() for k, v in raw.items()}
            self._sums[:] = 0.0
            self._steps[:] = 0
            if self.fixed_leader is not None:
                self.fixed_leader.reset(np.arange(self.num_formations))
            self._started = True
        self._episode[:] = 0
        self._t = 0
        self._restarts = 0
        rows = np.arange(self.num_formations)
        obs = self._agent_obs(self._raw_obs, rows)
        self.agents = list(obs)
        return obs, {}

    def _agent_obs(self, raw: dict[str, np.ndarray], rows: np.ndarray) -> dict[str, np.ndarray]:
        """Features of formations ``rows`` of ``raw`` under their current agent IDs."""
        foll = self.follower_features(raw["followers"][rows].reshape(len(rows) * self.m, -1)).reshape(
            len(rows), self.m, -1)
        lead = self.leader_features(raw["leader"][rows]) if self.learned_leader else None
        obs: dict[str, np.ndarray] = {}
        for j, e in enumerate(rows.tolist()):
            ids = self._ids(e)
            if lead is not None:
                obs[ids[0]] = lead[j]
            for i, agent in enumerate(ids[-self.m:]):
                obs[agent] = foll[j, i]
        return obs

    def _actions(self, action_dict: dict[str, Any]) -> dict[str, np.ndarray]:
        b = self.num_formations
        try:
            rows = [action_dict[a] for e in range(b) for a in self._ids(e)]
        except KeyError as exc:
            raise ValueError(f"no action for agent {exc.args[0]!r}") from None
        acts = np.asarray(rows, dtype=np.float32).reshape(b, len(self.roles), 4)
        if self.learned_leader:
            return {"leader": acts[:, 0], "followers": acts[:, 1:]}
        return {"leader": self.fixed_leader(self._raw_obs["leader"]), "followers": acts}

    def step(self, action_dict: dict[str, Any]):
        if not self._started:
            raise RuntimeError("step() before reset(); call reset() first")
        raw, env_rew, terminated, truncated, infos = self.venv.step(self._actions(action_dict))
        done = terminated | truncated
        ended = np.flatnonzero(done)
        step_raw, step_info = raw, infos
        if ended.size:  # the ended formations' rows of the step itself (before the autoreset)
            step_raw = {k: np.where(_rows_mask(done, v), infos["final_obs"][k], v) for k, v in raw.items()}
            step_info = {k: np.where(_rows_mask(done, infos[k]), infos["final_info"][k], infos[k])
                         for k in infos["final_info"]}
        self._raw_obs = {k: v.copy() for k, v in raw.items()}
        rewards = self._rewards(env_rew, step_info, terminated)
        self._accumulate(env_rew, step_info, ended, terminated)
        self._t += 1
        self._restarts += ended.size
        all_done = self._t >= self.horizon or self._restarts >= self.max_restarts
        rows = np.arange(self.num_formations)
        obs = self._agent_obs(step_raw, rows)
        rew = {a: float(rewards[e, r]) for e in range(self.num_formations)
               for r, a in enumerate(self._ids(e))}
        terms: dict[str, bool] = {"__all__": False}
        truncs: dict[str, bool] = {"__all__": all_done}
        for e in ended.tolist():
            for a in self._ids(e):
                terms[a] = bool(terminated[e])
                truncs[a] = bool(truncated[e])
        if ended.size and self.fixed_leader is not None:
            self.fixed_leader.reset(ended)
        if ended.size and not all_done:  # the next episodes of the ended formations enter under new IDs
            self._episode[ended] += 1
            obs.update(self._agent_obs(raw, ended))
        self.agents = [] if all_done else [a for e in range(self.num_formations) for a in self._ids(e)]
        return obs, rew, terms, truncs, {}

    def _rewards(self, env_rew: dict[str, np.ndarray], info: dict[str, np.ndarray], terminated: np.ndarray
                 ) -> np.ndarray:
        """Training rewards (B, roles): ``TrainReward`` of each agent (module docstring)."""
        b, m = self.num_formations, self.m
        follower = self.reward.batch(env_rew["followers"].reshape(-1), info["formation_error"].reshape(-1),
                                     np.repeat(terminated, m)).reshape(b, m)
        if not self.learned_leader:
            return follower
        leader = self.reward.batch(env_rew["leader"], info["leader_formation_error"], terminated)
        tracking = np.minimum(info["leader_velocity_error"], LEADER_VELOCITY_CAP)
        leader = leader - self.reward.scale * self.leader_velocity_l1 * tracking
        return np.concatenate([leader[:, None].astype(np.float32), follower], axis=1)

    def _accumulate(self, env_rew: dict, info: dict, ended: np.ndarray, terminated: np.ndarray) -> None:
        sums = self._sums
        self._steps += 1
        sums[:, 0] += env_rew["leader"]
        sums[:, 1] += env_rew["followers"].mean(axis=1)
        sums[:, 2] += info["leader_velocity_error"]
        sums[:, 3] += info["formation_error"].mean(axis=1)
        if not ended.size:
            return
        for e in ended.tolist():
            n = int(self._steps[e])
            self._stats.append({
                "length": float(n), "terminated": float(terminated[e]),
                "leader_env_return": float(sums[e, 0]), "follower_env_return": float(sums[e, 1]),
                "leader_velocity_error": float(sums[e, 2] / n), "formation_error": float(sums[e, 3] / n),
                "final_formation_error": float(info["formation_error"][e].mean()),
            })
        sums[ended] = 0.0
        self._steps[ended] = 0

    def pop_episode_stats(self) -> list[dict[str, float]]:
        """The statistics of the formation episodes finished since the last call (module docstring)."""
        stats, self._stats = self._stats, []
        return stats

    def close(self) -> None:
        self.venv.close()


def _rows_mask(done: np.ndarray, like: np.ndarray) -> np.ndarray:
    """``done`` (B,) broadcastable against an array whose first axis is the formation."""
    return done.reshape((-1,) + (1,) * (like.ndim - 1))
