"""``SharedFollowerVecEnv``: parameter sharing for stable-baselines3. One SB3 policy drives every follower: each
follower of each of ``n_envs`` formations is one slot of an SB3 ``VecEnv`` (``num_envs = n_envs * M``), and the leader
is driven by a fixed policy (``"pd"`` by default: microseconds per step; ``"nmpc"`` as an option; ``"hover"`` for
tests; ``baselines.training.leaders``).

Truncation is explicit: when the team's episode ends, every slot of that formation is ``done``, its info carries
``terminal_observation`` (the features of the last observation) and ``TimeLimit.truncated`` (True only for a time
limit, never for a crash), which SB3 needs to bootstrap at time limits; then the formation is reset. (SuperSuit's
``pettingzoo_env_to_vec_env_v1`` + ``concat_vec_envs_v1`` chain merges terminated/truncated into one ``done`` and
drops ``TimeLimit.truncated``, so time-outs would be learned as terminal states; and it cannot hold the leader fixed.
``tests/test_ppo_adapters.py`` checks both points.)

Its slots observe ``FollowerFeatures`` (``baselines.training.features``) of the follower's own observation and are
rewarded with ``TrainReward`` (``baselines.training.reward``). ``baselines.ppo.subproc`` splits it over processes;
``baselines.ppo.gym_env`` is the single-agent view of one follower.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices

import formation_env
from baselines.training.features import FollowerFeatures
from baselines.training.fixed import PolicyFactory
from baselines.training.leaders import batched_leader
from baselines.training.reward import TrainReward


class SharedFollowerVecEnv(VecEnv):
    """All followers of ``n_envs`` formations as the slots of one SB3 ``VecEnv`` (parameter sharing), built on
    ``formation_env.vector_env``: one batched world, arrays end to end, no per-agent dicts.

    Slot ``k * M + j`` is ``follower_{j+1}`` of formation ``k``. Formation ``k`` is reset with seed ``seed + k`` at
    the first ``reset()`` (or with the seeds of ``seed()``), and then continues its own generator, so a run is
    reproducible from ``seed``. A finished formation is reset in the same step (``vector_env``'s SAME_STEP
    autoreset); the info of each of its slots holds ``terminal_observation``, ``TimeLimit.truncated`` and the
    ``termination_reason`` code; other slots get empty infos.

    ``get_attr`` / ``set_attr`` / ``env_method`` act once on the one ``vector_env`` behind every slot and return
    its value for each requested slot (a method is never called once per slot).

    Args:
        scenario: scenario name or ``Scenario``.
        n_envs: number of formations stepped in this process.
        leader: fixed leader policy (``"pd"``, ``"nmpc"``, ``"hover"`` or a factory ``env -> policies``).
        features: follower feature set (``FEATURE_SETS``).
        reward: the training reward (``TrainReward``; default the recipe's).
        max_cycles: episode length (default: the scenario's).
        seed: base seed of the formations.
        leader_kwargs: passed to the leader factory.
        env_options: passed to ``formation_env.vector_env``.
    """

    def __init__(
        self,
        scenario: Any = "paper-2",
        n_envs: int = 1,
        leader: str | PolicyFactory = "pd",
        features: str = "relative",
        reward: TrainReward | None = None,
        max_cycles: int | None = None,
        seed: int | None = None,
        leader_kwargs: dict | None = None,
        env_options: dict | None = None,
    ) -> None:
        if n_envs < 1:
            raise ValueError(f"n_envs must be >= 1, got {n_envs}")
        if (env_options or {}).get("failure_follower"):
            raise ValueError("env option failure_follower is not supported for training: a failed follower's slot "
                             "cannot reset on its own (evaluate failures with formation-env evaluate instead)")
        # copy=False: the world's own output buffers, no allocation per step (this adapter consumes each step's
        # arrays before the next: features, rewards and done flags are new arrays)
        self.venv = formation_env.vector_env(scenario, n_envs, max_cycles=max_cycles, copy=False,
                                             **(env_options or {}))
        self.n_followers = self.venv.n_followers
        self.followers = [f"follower_{j}" for j in range(1, self.n_followers + 1)]
        self.n_formations = n_envs
        self.leader = batched_leader(leader, scenario, n_envs, max_cycles, env_options, **(leader_kwargs or {}))
        self.features = FollowerFeatures(self.venv.observation_layout("followers"), features)
        self.reward = reward or TrainReward()
        self.render_mode = None
        action_space = spaces.Box(-1.0, 1.0, (4,), np.float32)
        super().__init__(n_envs * self.n_followers, self.features.space, action_space)
        self.base_seed = seed
        self._leader_obs: np.ndarray | None = None
        self._actions: np.ndarray | None = None
        self._started = False
        self.timers = {"env_step": 0.0, "env_reset": 0.0, "leader": 0.0, "features": 0.0}
        """Wall time [s] spent in the vector env's ``step``/``reset``, the leader policy and the features."""

    # ------------------------------------------------------------------ VecEnv API

    def _follower_features(self, follower_obs: np.ndarray) -> np.ndarray:
        t0 = time.perf_counter()
        out = self.features(follower_obs.reshape(self.num_envs, -1))
        self.timers["features"] += time.perf_counter() - t0
        return out

    def reset(self) -> np.ndarray:
        m = self.n_followers
        seeds = [self._seeds[k * m] for k in range(self.n_formations)]
        if all(s is None for s in seeds):
            seed = None if self._started or self.base_seed is None else int(self.base_seed)
        else:
            seed = [int(s) for s in seeds]
        t0 = time.perf_counter()
        obs, _ = self.venv.reset(seed=seed)
        self.timers["env_reset"] += time.perf_counter() - t0
        self._started = True
        self.leader.reset(np.arange(self.n_formations))
        self._leader_obs = obs["leader"]
        self._seeds = [None] * self.num_envs
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return self._follower_features(obs["followers"])

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seeds for the next ``reset()``: formation k gets ``seed + k`` (stored on its first slot)."""
        if seed is None:
            seed = int(np.random.randint(0, np.iinfo(np.uint32).max, dtype=np.uint32))
        m = self.n_followers
        self._seeds = [seed + i // m if i % m == 0 else None for i in range(self.num_envs)]
        return [seed + i // m for i in range(self.num_envs)]

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("step_wait() without step_async()")
        if self._leader_obs is None:
            raise RuntimeError("step() before reset(); call reset() first")
        m, timers = self.n_followers, self.timers
        followers = self._actions.reshape(self.n_formations, m, -1)
        self._actions = None
        t0 = time.perf_counter()
        leader_actions = self.leader(self._leader_obs)
        t1 = time.perf_counter()
        obs, rew, terminated, truncated, info = self.venv.step({"leader": leader_actions, "followers": followers})
        timers["leader"] += t1 - t0
        timers["env_step"] += time.perf_counter() - t1
        self._leader_obs = obs["leader"]
        feats = self._follower_features(obs["followers"])
        done = terminated | truncated
        error = info["formation_error"]  # of this step, except in the rows of formations reset at its end:
        if done.any():  # there the step's own infos are in final_info (the other rows of final_info are zero)
            error = np.where(done[:, None], info["final_info"]["formation_error"], error)
            step_info = info["final_info"]
        rewards = self.reward.batch(rew["followers"].reshape(-1), error.reshape(-1), np.repeat(terminated, m))
        infos: list[dict] = [{} for _ in range(self.num_envs)]
        if done.any():
            ended = np.flatnonzero(done)
            terminal = self._follower_features(info["final_obs"]["followers"])
            for k in ended.tolist():
                for i in range(k * m, (k + 1) * m):
                    infos[i] = {"terminal_observation": terminal[i], "TimeLimit.truncated": bool(truncated[k]),
                                "termination_reason": int(step_info["termination_reason"][k])}
            self.leader.reset(ended)
        return feats, rewards, np.repeat(done, m), infos

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        if attr_name == "render_mode":
            return [None for _ in self._get_indices(indices)]
        value = getattr(self, attr_name) if attr_name in ("base_seed", "n_followers") else getattr(self.venv,
                                                                                                   attr_name)
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        result = getattr(self.venv, method_name)(*method_args, **method_kwargs)  # once, not once per slot
        return [result for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]
