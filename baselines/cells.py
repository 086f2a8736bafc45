"""Fly the cells of an evaluation (condition x controller x leader) fast: batched, in worker processes, or on Ray.

A *cell* is one row of a table: a condition's env options, a follower controller (for a seed-set controller, one
of its training runs: a *member*), a leader, the scenario, the episode length and the seeds. ``run_cells`` flies
every cell and returns each one's ``EpisodeMetrics`` (and, on request, its trajectories), in the cells' order:

* **batched**: a cell whose follower controller and leader are both batchable (``Controller.batchable``: PD, hover,
  PPO) flies all its episodes in one ``vector_env`` with one batched policy call per agent and step
  (``baselines.batched.run_batched``), bit for bit the episodes ``run_episode`` flies one by one;
* **one by one**: the others (the NMPC) fly ``run_episode`` per seed, in chunks of seeds spread over ``workers``
  processes (forked where the platform can, so that controllers registered at run time exist in the workers too;
  spawned elsewhere). A worker keeps the policies it built for a cell and resets them before
  every episode, as one process flying the cell alone does, so **the results do not depend on the number of
  workers** (``tests/test_cells.py``). Only the compute columns, wall times on a shared machine, do;
* **Ray**: with ``address`` (``"auto"``, ``"local"`` or ``"ray://host:10001"``) the same tasks run on a Ray cluster
  through ``ray.util.multiprocessing.Pool`` (Ray is optional: the ``rllib`` extra brings it).

The first call of a policy (its one-off start-up: numba compilation, code loading) is left out of the compute
figures and reported apart (``EpisodeMetrics.first_call_ms``).
"""

from __future__ import annotations

import math
import os
import signal
import time
from collections import OrderedDict
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

import formation_env
from baselines import controllers as registry
from baselines.metrics import EpisodeMetrics, episode_metrics
from baselines.rollout import Trajectory, run_episode


@dataclass(frozen=True)
class Cell:
    """One row of an evaluation: what flies, where, on which seeds.

    Attributes:
        key: the row's label, e.g. ``(condition, controller label, leader label)``.
        scenario: built-in scenario name.
        env_options: the condition's env options (``formation_env.EnvConfig`` fields).
        members: ``(kind, path, train_seed)`` per training run of the follower controller (one for a controller
            that is not a seed set; ``train_seed`` ``""`` then).
        leader: the leading controller's registry name.
        seeds: the evaluation seeds (the same for every member).
        max_cycles: episode length [steps] (None: the scenario's).
        nmpc_kwargs: passed to ``baselines.nmpc.make_policies`` wherever the NMPC flies.
    """

    key: tuple[str, ...]
    scenario: str
    env_options: dict[str, Any]
    members: tuple[tuple[str, str | None, str], ...]
    leader: str
    seeds: tuple[int, ...]
    max_cycles: int | None = None
    nmpc_kwargs: dict[str, Any] | None = field(default=None, hash=False)

    def batched(self) -> bool:
        """Whether every member and the leader are batchable (then the cell flies in one ``vector_env``)."""
        leader = registry.get(self.leader)
        return leader.batchable and all(registry.get(kind).batchable for kind, _, _ in self.members) \
            and not any(registry.get(kind).own_leader for kind, _, _ in self.members)

    def steps(self) -> int:
        """Episode length [steps] of this cell's env."""
        return formation_env.parallel_env(self.scenario, max_cycles=self.max_cycles, **self.env_options).max_cycles


@dataclass(frozen=True)
class Task:
    """A part of a cell that one worker flies: one member, some of the seeds."""

    cell: int
    member: int
    seeds: tuple[int, ...]
    spec: Cell
    keep_trajectories: bool = False


def tasks_of(cells: Sequence[Cell], workers: int, keep_trajectories: bool = False) -> list[Task]:
    """The tasks of ``cells``: a batched cell is one task per member; another is split into chunks of seeds so
    that ``workers`` processes share it (about two chunks per worker and member)."""
    tasks = []
    for i, cell in enumerate(cells):
        for j in range(len(cell.members)):
            if cell.batched() or workers <= 1:
                chunks = [cell.seeds]
            else:
                size = max(1, math.ceil(len(cell.seeds) / (2 * workers)))
                chunks = [cell.seeds[k:k + size] for k in range(0, len(cell.seeds), size)]
            tasks += [Task(i, j, tuple(c), cell, keep_trajectories) for c in chunks]
    return tasks


# ---------------------------------------------------------------- in a worker

_CACHE: OrderedDict[tuple, tuple[Any, dict]] = OrderedDict()
_CACHE_SIZE = 6


def _policies(task: Task) -> tuple[Any, dict, bool]:
    """``(env, policies, fresh)`` of the task's cell and member: built once per process (``fresh``: just built, its
    first call is still to come) and reused for later chunks of that cell."""
    cell = task.spec
    kind, path, _ = cell.members[task.member]
    key = (cell.key, task.member, cell.scenario, repr(sorted(cell.env_options.items())), kind, path, cell.leader,
           cell.max_cycles, repr(cell.nmpc_kwargs))
    if key in _CACHE:
        _CACHE.move_to_end(key)
        env, policies = _CACHE[key]
        return env, policies, False
    env = formation_env.parallel_env(cell.scenario, max_cycles=cell.max_cycles, **cell.env_options)
    kwargs = {"nmpc": cell.nmpc_kwargs} if cell.nmpc_kwargs else None
    policies = registry.make_policies(kind, env, path, cell.leader, kwargs)
    _CACHE[key] = (env, policies)
    while len(_CACHE) > _CACHE_SIZE:
        _, (old_env, _) = _CACHE.popitem(last=False)
        old_env.close()
    return env, policies, True


def _clear_cache() -> None:
    while _CACHE:
        _, (env, _) = _CACHE.popitem()
        env.close()


def fly_task(task: Task) -> tuple[Task, list[EpisodeMetrics], list[Trajectory]]:
    """Fly one task (in whichever process runs it); returns it with its episodes' metrics and trajectories (the
    latter only with ``keep_trajectories``)."""
    from baselines.batched import run_batched

    cell = task.spec
    _, _, train_seed = cell.members[task.member]
    env, policies, fresh = _policies(task)
    if cell.batched():
        start = time.perf_counter()
        trajs = run_batched(cell.scenario, policies, task.seeds, cell.max_cycles, cell.env_options)
        share = (time.perf_counter() - start) / len(task.seeds)
        # a fresh policy's first batched call is step 0 of every formation: left out of each, reported once (whole)
        metrics = [replace(episode_metrics(t, env, s, first_call=fresh, train_seed=train_seed), wall_s=share)
                   for t, s in zip(trajs, task.seeds)]
        if fresh:
            whole = float(np.nansum([m.first_call_ms for m in metrics]))
            metrics = [replace(m, first_call_ms=whole if i == 0 else float("nan")) for i, m in enumerate(metrics)]
    else:
        trajs, metrics = [], []
        for i, s in enumerate(task.seeds):
            start = time.perf_counter()
            traj = run_episode(env, policies, seed=s)
            seconds = time.perf_counter() - start
            metrics.append(replace(episode_metrics(traj, env, s, first_call=fresh and i == 0, train_seed=train_seed),
                                   wall_s=seconds))
            trajs.append(traj)
    return task, metrics, (trajs if task.keep_trajectories else [])


def _ignore_sigint() -> None:  # a worker: Ctrl-C is the parent's to handle
    signal.signal(signal.SIGINT, signal.SIG_IGN)


# ---------------------------------------------------------------- the pool


def default_workers() -> int:
    """The number of cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def _results(tasks: Sequence[Task], workers: int, address: str | None) -> Iterator[tuple[Task, list, list]]:
    """Every task's result as it finishes: in this process (``workers == 1`` and no ``address``), a process pool,
    or a Ray pool."""
    if address is not None:
        try:
            from ray.util.multiprocessing import Pool as RayPool
        except ImportError as exc:
            raise RuntimeError(f"--address needs Ray (pip install 'formation-env[rllib]'): {exc}") from exc
        pool = RayPool(processes=workers, ray_address=None if address == "local" else address)
        try:
            yield from pool.imap_unordered(fly_task, tasks)
        finally:
            pool.terminate()
        return
    if workers <= 1 or all(t.spec.batched() for t in tasks):  # batched cells are cheap: no pool for them alone
        for task in tasks:
            yield fly_task(task)
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    # fork where there is one (Linux): the workers inherit the registry, controllers registered at run time included
    method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
    executor = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context(method),
                                   initializer=_ignore_sigint)
    try:
        futures = [executor.submit(fly_task, t) for t in tasks]
        for future in as_completed(futures):
            yield future.result()
    finally:
        processes = list(getattr(executor, "_processes", {}).values())
        executor.shutdown(wait=False, cancel_futures=True)
        for process in processes:  # an interrupt: stop the running tasks too
            if process.is_alive():
                process.terminate()


def run_cells(cells: Sequence[Cell], workers: int = 1, address: str | None = None, keep_trajectories: bool = False,
              on_cell: Callable[[int, list[EpisodeMetrics], list[Trajectory]], None] | None = None,
              progress: Callable[[int], None] | None = None) -> list[tuple[list[EpisodeMetrics], list[Trajectory]]]:
    """Fly every cell; returns ``(metrics, trajectories)`` per cell, in the cells' order and in each cell member by
    member and seed by seed (whatever order the tasks finished in).

    Args:
        workers: processes (1: in this process); with ``address``, Ray workers.
        address: a Ray cluster address (module docstring), or None.
        keep_trajectories: return the trajectories too (for plots; they cost memory).
        on_cell: called with ``(cell index, metrics, trajectories)`` as soon as a cell is complete (to save it).
        progress: called with the number of formation-steps of every finished task.
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an int >= 1, got {workers!r}")
    _clear_cache()  # every run builds its policies afresh (and forked workers inherit none)
    tasks = tasks_of(cells, workers if address is None else max(workers, 2), keep_trajectories)
    # the slow cells first (the NMPC's), so that the last tasks to finish are short ones
    tasks.sort(key=lambda t: (t.spec.batched(), t.cell))
    parts: dict[int, dict[tuple[int, int], tuple[list, list]]] = {i: {} for i in range(len(cells))}
    expected = {i: sum(1 for t in tasks if t.cell == i) for i in range(len(cells))}
    steps = {i: cell.steps() for i, cell in enumerate(cells)} if progress is not None else {}
    done: list[tuple[list[EpisodeMetrics], list[Trajectory]] | None] = [None] * len(cells)
    for task, metrics, trajs in _results(tasks, workers, address):
        cell = cells[task.cell]
        parts[task.cell][(task.member, cell.seeds.index(task.seeds[0]))] = (metrics, trajs)
        if progress is not None:  # an episode that ended early counts as flown to its end
            progress(steps[task.cell] * len(metrics))
        if len(parts[task.cell]) == expected[task.cell]:
            ordered = [parts[task.cell][k] for k in sorted(parts[task.cell])]
            done[task.cell] = ([m for ms, _ in ordered for m in ms], [t for _, ts in ordered for t in ts])
            if on_cell is not None:
                on_cell(task.cell, *done[task.cell])
    return [d if d is not None else ([], []) for d in done]
