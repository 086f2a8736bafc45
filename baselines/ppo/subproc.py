"""``SubprocSharedFollowerVecEnv``: ``baselines.ppo.vec_env.SharedFollowerVecEnv`` split over worker processes
(one pipe each; a worker's exception is sent back and raised in the parent)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices

from baselines.ppo.vec_env import SharedFollowerVecEnv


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
