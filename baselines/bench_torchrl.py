"""``formation-env bench torchrl``: the native TorchRL env's rollout against the bare ``vector_env`` step, same run.

Both sides fly the same formations with the same actions (a pool of 8 drawn up front from a seeded generator in the
``random-small`` regime of ``bench env``: uniform in [-0.05, 0.05]^4 around hover), autoresets included:

* ``vector_env``: ``venv.step(actions)`` in a Python loop (numpy dicts in and out, its ``SAME_STEP`` autoreset);
* ``torchrl``: ``FormationTorchRLEnv(...).rollout(n, policy, break_when_any_done=False)`` with its default infos and
  the global state, where ``policy`` writes the pool's actions (tensors) into the TensorDict: TorchRL's own loop
  (``step_and_maybe_reset``, ``"_reset"`` autoresets, the stack of the rollout at the end).

The two are timed in alternating rounds in one process, so their ratio holds on a shared machine; the load average
is printed beside it. Agent-steps count every agent of every formation (E (M + 1) per step). A third column times
the same rollout with the world's step left out (``_step`` returns the last step's outputs again): TorchRL's own
loop and the tensor conversions, the part of the rollout that is not the physics.

Two gc settings, each a row per batch size with its own alternating rounds, ratio and target verdict:

* ``default``: the process's garbage collector as Python sets it up (what a training program gets without asking).
  Every full (oldest-generation) collection then traverses the ~450k objects of the imported modules (torch, numba,
  torchrl), and a rollout triggers them with the TensorDicts it keeps until it stacks them;
* ``gc.freeze()``: the same envs after one ``gc.freeze()`` call once every batch size is set up and timed by
  default (the one line a training program can add after its setup): collections skip the frozen objects. The env
  never calls it; the bench undoes it (``gc.unfreeze()``) before it returns.
"""

from __future__ import annotations

import gc
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

SCALE = 0.05
TARGETS = {1: 0.25, 1024: 0.50}  # the targets: the TorchRL rollout's share of the vector_env step's agent-steps/s


GC_MODES = ("default", "gc.freeze()")


@dataclass
class Pair:
    """One batch size and gc setting: agent-steps per second of both sides, summed over the alternating rounds."""

    scenario: str
    num_envs: int
    agents: int  # per formation
    gc_mode: str = "default"
    frozen: int = 0  # objects in gc's permanent generation during the timing (gc.get_freeze_count())
    vector_steps: int = 0
    vector_s: float = 0.0
    torchrl_steps: int = 0
    torchrl_s: float = 0.0
    floor_steps: int = 0
    floor_s: float = 0.0

    @property
    def vector_rate(self) -> float:
        return self.vector_steps * self.num_envs * self.agents / self.vector_s

    @property
    def torchrl_rate(self) -> float:
        return self.torchrl_steps * self.num_envs * self.agents / self.torchrl_s

    @property
    def floor_rate(self) -> float:
        return self.floor_steps * self.num_envs * self.agents / self.floor_s

    @property
    def ratio(self) -> float:
        return self.torchrl_rate / self.vector_rate


@dataclass
class Sides:
    """One batch size's three sides, set up and compiled: ``vector_env``, the TorchRL env, the no-physics one."""

    scenario: str
    num_envs: int
    agents: int
    venv: Any
    env: Any
    floor: Any
    pool: list[dict[str, np.ndarray]]
    policy: Callable[[Any], Any]


def set_up(scenario: str, num_envs: int) -> Sides:
    """The three sides of ``num_envs`` formations, seeded, with the pool's policy; every kernel compiled."""
    import torch

    import formation_env
    from formation_env.torchrl import FormationTorchRLEnv

    class NoPhysics(FormationTorchRLEnv):
        def _step(self, tensordict):
            return self._outputs(self._no_clip)

    venv = formation_env.vector_env(scenario, num_envs, seed=0)
    env = FormationTorchRLEnv(scenario, num_envs, seed=0)
    floor = NoPhysics(scenario, num_envs, seed=0)
    floor._no_clip = np.zeros((num_envs, venv.n_followers + 1), dtype=bool)
    m = venv.n_followers
    rng = np.random.default_rng(0)
    pool = [{"leader": rng.uniform(-SCALE, SCALE, (num_envs, 4)).astype(np.float32),
             "followers": rng.uniform(-SCALE, SCALE, (num_envs, m, 4)).astype(np.float32)} for _ in range(8)]
    tensors = [(torch.from_numpy(a["leader"]).unsqueeze(1), torch.from_numpy(a["followers"])) for a in pool]
    calls = [0]

    def policy(td):
        leader, followers = tensors[calls[0] % 8]
        calls[0] += 1
        td.set(("leader", "action"), leader)
        td.set(("follower", "action"), followers)
        return td

    venv.reset()
    venv.step(pool[0])  # compile outside the timing
    env.rollout(4, policy, break_when_any_done=False)
    floor.rollout(4, policy, break_when_any_done=False)
    return Sides(scenario, num_envs, m + 1, venv, env, floor, pool, policy)


def time_sides(sides: Sides, seconds: float, rounds: int = 4, gc_mode: str = "default") -> Pair:
    """``rounds`` alternating timings of ``vector_env`` steps, TorchRL rollouts and no-physics rollouts (``seconds``
    in all: two fifths each to the first two, one fifth to the last) under the process's current gc setting, labelled
    ``gc_mode``."""
    pair = Pair(sides.scenario, sides.num_envs, sides.agents, gc_mode, gc.get_freeze_count())
    n = max(8, 2048 // sides.num_envs)  # steps per timed chunk
    budget = seconds / (2.5 * rounds)
    for _ in range(rounds):
        steps, elapsed = _timed(lambda: _vector_steps(sides, n), n, budget)
        pair.vector_steps, pair.vector_s = pair.vector_steps + steps, pair.vector_s + elapsed
        steps, elapsed = _timed(lambda: sides.env.rollout(n, sides.policy, break_when_any_done=False), n, budget)
        pair.torchrl_steps, pair.torchrl_s = pair.torchrl_steps + steps, pair.torchrl_s + elapsed
        steps, elapsed = _timed(lambda: sides.floor.rollout(n, sides.policy, break_when_any_done=False), n,
                                budget / 2)
        pair.floor_steps, pair.floor_s = pair.floor_steps + steps, pair.floor_s + elapsed
    return pair


def _vector_steps(sides: Sides, n: int) -> None:
    for k in range(n):  # each step's outputs dropped at the next, as a loop over venv.step does
        sides.venv.step(sides.pool[k % 8])


def _timed(chunk: Callable[[], Any], n: int, budget: float) -> tuple[int, float]:
    """Run ``chunk`` (``n`` steps) until ``budget`` seconds have passed: (steps, seconds)."""
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < budget:
        chunk()
        steps += n
    return steps, time.perf_counter() - start


def time_pair(scenario: str, num_envs: int, seconds: float, rounds: int = 4) -> Pair:
    """One batch size set up and timed under the process's current gc setting (``time_sides``)."""
    return time_sides(set_up(scenario, num_envs), seconds, rounds)


def time_both_gc_modes(scenario: str, sizes: tuple[int, ...], seconds: float, rounds: int = 4) -> list[Pair]:
    """Every batch size set up, then timed by default, then (after one ``gc.freeze()``) again; the freeze is undone
    before this returns. A process that froze already is refused (its default rows would not be the default)."""
    if gc.get_freeze_count():
        raise RuntimeError("gc.freeze() was called before the bench: its default rows would not be the default")
    all_sides = [set_up(scenario, num_envs) for num_envs in sizes]
    pairs = [time_sides(sides, seconds, rounds) for sides in all_sides]
    gc.freeze()
    try:
        pairs += [time_sides(sides, seconds, rounds, GC_MODES[1]) for sides in all_sides]
    finally:
        gc.unfreeze()
    return pairs


def run_torchrl_bench(seconds: float = 8.0, scenario: str = "paper-2", sizes: tuple[int, ...] = (1, 1024),
                      rounds: int = 4) -> str:
    """The table of ``formation-env bench torchrl``: per gc setting and batch size, both sides, their ratio and the
    target."""
    lines = [f"load average at start: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores (the machine may be shared)",
             f"{'scenario':10s} {'E':>5s} {'gc':12s} {'vector_env agent-steps/s':>25s} {'torchrl rollout':>16s} "
             f"{'no physics':>11s} {'ratio':>7s} {'target':>7s}"]
    pairs = time_both_gc_modes(scenario, sizes, seconds, rounds)
    for pair in pairs:
        target = TARGETS.get(pair.num_envs)
        verdict = "" if target is None else f"{target:6.0%} {'met' if pair.ratio >= target else 'NOT met'}"
        lines.append(f"{scenario:10s} {pair.num_envs:5d} {pair.gc_mode:12s} {pair.vector_rate:25,.0f} "
                     f"{pair.torchrl_rate:16,.0f} {pair.floor_rate:11,.0f} {pair.ratio:7.1%} {verdict}")
    frozen = max(p.frozen for p in pairs)
    lines += ["gc default: the process's gc as Python sets it up, what a training program gets (the env never "
              "changes it)",
              f"gc.freeze(): the same envs after one `gc.freeze()` once set up ({frozen:,} objects frozen), a line "
              "the training program adds; NOT the default",
              f"load average at end: {os.getloadavg()[0]:.2f}"]
    return "\n".join(lines)
