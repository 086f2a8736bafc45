"""Training adapters between the formation ``ParallelEnv`` and stable-baselines3.

* ``SharedFollowerVecEnv``: parameter sharing. One SB3 policy drives every follower: each follower of each of
  ``n_envs`` formations is one slot of an SB3 ``VecEnv`` (``num_envs = n_envs * M``), and the leader is driven by a
  fixed policy (``"pd"`` by default: microseconds per step; ``"nmpc"`` as an option; ``"hover"`` for tests).
  Truncation is explicit: when the team's episode ends, every slot of that formation is ``done``, its info carries
  ``terminal_observation`` (the features of the last observation) and ``TimeLimit.truncated`` (True only for a time
  limit, never for a crash), which SB3 needs to bootstrap at time limits; then the formation is reset.
  (SuperSuit's ``pettingzoo_env_to_vec_env_v1`` + ``concat_vec_envs_v1`` chain merges terminated/truncated into one
  ``done`` and drops ``TimeLimit.truncated``, so time-outs would be learned as terminal states; and it cannot hold the
  leader fixed. ``tests/test_ppo_adapters.py`` checks both points.)
* ``FollowerGymEnv``: a single-agent ``gymnasium.Env``: one follower learns, the leader and the other followers fly
  fixed policies. Passes SB3's and Gymnasium's ``check_env``.

Both observe ``FollowerFeatures`` (``baselines/ppo/features.py``) of the follower's own observation and are rewarded
with ``TrainReward``: the env's reward (the negative stage cost, eq. 17) plus an alive bonus, so that crashing early
is never the cheapest way out of a negative-reward episode (the env ends the episode when a quad flips). The
evaluation (``baselines/evaluate.py``) never uses the shaped reward: it measures the env's infos.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices

import formation_env
from baselines import controllers
from baselines.controllers import HoverPolicy  # noqa: F401  (re-exported)
from baselines.ppo.features import FollowerFeatures

Policy = Callable[[np.ndarray], np.ndarray]
PolicyFactory = Callable[[Any], dict[str, Policy]]


def __getattr__(name: str) -> Any:
    if name == "FIXED_POLICIES":  # computed on access, so a controller registered later is included
        return fixed_policy_names()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def fixed_policy_names() -> tuple[str, ...]:
    """``FIXED_POLICIES``: the names usable as fixed policies (leader, other followers): the controller registry's
    controllers that can lead (``baselines.controllers.leader_names()``: nmpc, pd, hover, and any registered)."""
    return tuple(controllers.leader_names())


def make_fixed_policies(kind: str | PolicyFactory, env: Any, **kwargs: Any) -> dict[str, Policy]:
    """Policies for every agent of ``env``: a name of ``FIXED_POLICIES`` (``"pd"`` = ``baselines.pd``, ``"nmpc"`` =
    ``baselines.nmpc``, ``"hover"``, or any leading controller of ``baselines.controllers``), or a factory
    ``env -> dict[agent, policy]``."""
    if callable(kind):
        return kind(env)
    try:
        entry = controllers.get_leader(kind)
    except ValueError:
        raise ValueError(f"unknown fixed policy {kind!r}; valid: {list(fixed_policy_names())} or a factory "
                         "env -> policies") from None
    return entry.family(env, **kwargs)


def _reset_policy(policy: Any) -> None:
    reset = getattr(policy, "reset", None)
    if reset is not None:
        reset()


@dataclass(frozen=True)
class TrainReward:
    """Training reward of one follower: ``scale * (max(env_reward, -env_clip) + alive_bonus - formation_l1 * ||e||)``,
    and ``-crash_penalty`` more on a real termination (never on a time limit).

    The defaults are the training recipe's (``TrainConfig`` reads them from here), so an adapter built directly
    trains on the same reward as ``formation-env train``.

    Attributes:
        env_clip: the env's reward is clipped below at ``-env_clip`` (its speed penalty reaches tens per step
            while a quad falls, which swamps everything else early in training); ``inf`` = no clip.
        alive_bonus: added every step (the env's reward is <= 0, so without it ending early pays).
        formation_l1: weight of the formation error norm ||e|| [1/m] (a sharper pull near the slot than the
            env's squared error).
        crash_penalty: one-off cost of a termination (flip, collision).
        scale: overall factor.
    """

    env_clip: float = 1.0
    alive_bonus: float = 1.0
    formation_l1: float = 1.0
    crash_penalty: float = 50.0
    scale: float = 1.0

    def __call__(self, env_reward: float, formation_error: float, terminated: bool) -> float:
        r = max(env_reward, -self.env_clip) + self.alive_bonus - self.formation_l1 * formation_error
        if terminated:
            r -= self.crash_penalty
        return float(self.scale * r)

    def batch(self, env_reward: np.ndarray, formation_error: np.ndarray, terminated: np.ndarray) -> np.ndarray:
        """``__call__`` over arrays (n,), as float32 (n,) (the same values, rounded to float32)."""
        r = np.maximum(env_reward, -self.env_clip) + self.alive_bonus - self.formation_l1 * formation_error
        r = np.where(terminated, r - self.crash_penalty, r)
        return (self.scale * r).astype(np.float32)

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def batched_leader(kind: str | PolicyFactory, scenario: Any, n_formations: int, max_cycles: int | None,
                   env_options: dict | None, **kwargs: Any) -> BatchedLeader:
    """The fixed leader of ``n_formations`` formations as one batched policy (see ``BatchedLeader``)."""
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
                _reset_policy(self.policies[k])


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


def _subproc_worker(remote, parent_remote, kwargs: dict) -> None:
    parent_remote.close()
    venv = SharedFollowerVecEnv(**kwargs)
    try:
        while True:
            cmd, data = remote.recv()
            if cmd == "step":
                venv.step_async(data)
                remote.send(venv.step_wait())
            elif cmd == "reset":
                if data is not None:
                    venv.seed(data)
                remote.send(venv.reset())
            elif cmd == "get_attr":
                name, indices = data
                remote.send(_guarded(venv.get_attr, name, indices))
            elif cmd == "set_attr":
                name, value, indices = data
                remote.send(_guarded(venv.set_attr, name, value, indices))
            elif cmd == "env_method":
                name, args, kwargs_, indices = data
                remote.send(_guarded(venv.env_method, name, *args, indices=indices, **kwargs_))
            elif cmd == "timers":
                remote.send(dict(venv.timers))
            elif cmd == "close":
                venv.close()
                remote.close()
                break
    except (KeyboardInterrupt, EOFError):  # the parent went away
        pass


def _guarded(fn: Callable, *args: Any, **kwargs: Any) -> tuple[bool, Any]:
    try:
        return True, fn(*args, **kwargs)
    except Exception as exc:  # sent back to the parent, raised there
        return False, exc


class SubprocSharedFollowerVecEnv(VecEnv):
    """``SharedFollowerVecEnv`` split over ``n_workers`` processes, ``n_envs / n_workers`` formations each.

    Same slots, seeds, infos and truncation handling as the in-process version (worker w holds formations
    ``w * n_envs / n_workers ...`` with the same seeds). ``get_attr`` / ``set_attr`` / ``env_method`` ask the worker
    that holds each requested slot. Only pays when stepping the formations costs more than the inter-process round
    trip; see the profile in ``baselines/ppo/shipped/README.md``.
    """

    def __init__(self, scenario: Any = "paper-2", n_envs: int = 2, n_workers: int = 2, seed: int | None = None,
                 start_method: str | None = None, **kwargs: Any) -> None:
        import multiprocessing as mp

        if n_envs % n_workers:
            raise ValueError(f"n_envs ({n_envs}) must be a multiple of n_workers ({n_workers})")
        ctx = mp.get_context(start_method or ("forkserver" if "forkserver" in mp.get_all_start_methods()
                                              else "spawn"))
        self.n_workers = n_workers
        self.per_worker = n_envs // n_workers
        self.remotes, self.processes = [], []
        for w in range(n_workers):
            local, remote = ctx.Pipe()
            wseed = None if seed is None else seed + w * self.per_worker
            proc = ctx.Process(target=_subproc_worker, daemon=True,
                               args=(remote, local, dict(scenario=scenario, n_envs=self.per_worker, seed=wseed,
                                                         **kwargs)))
            proc.start()
            remote.close()
            self.remotes.append(local)
            self.processes.append(proc)
        self.n_followers = self._ask(0, ("get_attr", ("n_followers", [0])))[0]
        probe = SharedFollowerVecEnv(scenario, n_envs=1, leader="hover", features=kwargs.get("features", "relative"),
                                     max_cycles=kwargs.get("max_cycles"), env_options=kwargs.get("env_options"))
        self.render_mode = None
        super().__init__(n_envs * self.n_followers, probe.observation_space, probe.action_space)
        probe.close()
        self._slots = self.per_worker * self.n_followers
        self._closed = False

    def _ask(self, worker: int, message: tuple) -> Any:
        self.remotes[worker].send(message)
        ok, value = self.remotes[worker].recv()
        if not ok:
            raise value
        return value

    def _by_worker(self, indices: VecEnvIndices) -> list[tuple[int, list[int], list[int]]]:
        """(worker, positions in the request, the worker's local slot indices) for the requested slots."""
        groups: dict[int, tuple[list[int], list[int]]] = {}
        for pos, i in enumerate(self._get_indices(indices)):
            w, local = divmod(int(i), self._slots)
            groups.setdefault(w, ([], []))
            groups[w][0].append(pos)
            groups[w][1].append(local)
        return [(w, pos, local) for w, (pos, local) in groups.items()]

    def _gather(self, indices: VecEnvIndices, message: Callable[[list[int]], tuple]) -> list[Any]:
        out: list[Any] = [None] * len(list(self._get_indices(indices)))
        for w, positions, local in self._by_worker(indices):
            for pos, value in zip(positions, self._ask(w, message(local))):
                out[pos] = value
        return out

    def reset(self) -> np.ndarray:
        for w, remote in enumerate(self.remotes):
            seed = self._seeds[w * self._slots]
            remote.send(("reset", None if seed is None else int(seed)))
        self._seeds = [None] * self.num_envs
        return np.concatenate([remote.recv() for remote in self.remotes])

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        if seed is None:
            seed = int(np.random.randint(0, np.iinfo(np.uint32).max, dtype=np.uint32))
        m = self.n_followers
        self._seeds = [seed + i // m for i in range(self.num_envs)]
        return self._seeds

    def step_async(self, actions: np.ndarray) -> None:
        actions = np.asarray(actions)
        for w, remote in enumerate(self.remotes):
            remote.send(("step", actions[w * self._slots : (w + 1) * self._slots]))

    def step_wait(self):
        results = [remote.recv() for remote in self.remotes]
        obs, rews, dones, infos = zip(*results)
        return np.concatenate(obs), np.concatenate(rews), np.concatenate(dones), [i for part in infos for i in part]

    @property
    def timers(self) -> dict[str, float]:
        """Summed over the workers (wall time inside the workers, overlapping in time)."""
        total: dict[str, float] = {}
        for remote in self.remotes:
            remote.send(("timers", None))
            for k, v in remote.recv().items():
                total[k] = total.get(k, 0.0) + v
        return total

    def close(self) -> None:
        if self._closed:
            return
        for remote in self.remotes:
            remote.send(("close", None))
        for proc in self.processes:
            proc.join(timeout=5)
        self._closed = True

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        if attr_name == "render_mode":
            return [None for _ in self._get_indices(indices)]
        return self._gather(indices, lambda local: ("get_attr", (attr_name, local)))

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        for w, _, local in self._by_worker(indices):
            self._ask(w, ("set_attr", (attr_name, value, local)))

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        return self._gather(indices, lambda local: ("env_method", (method_name, method_args, method_kwargs, local)))

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]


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
            _reset_policy(policy)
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
