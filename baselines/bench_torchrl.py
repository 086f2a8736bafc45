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
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

import numpy as np

SCALE = 0.05
TARGETS = {1: 0.25, 1024: 0.50}  # the targets: the TorchRL rollout's share of the vector_env step's agent-steps/s


@dataclass
class Pair:
    """One batch size: agent-steps per second of both sides, summed over the alternating rounds."""

    scenario: str
    num_envs: int
    agents: int  # per formation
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


def time_pair(scenario: str, num_envs: int, seconds: float, rounds: int = 4) -> Pair:
    """``rounds`` alternating timings of ``vector_env`` steps and TorchRL rollouts, ``seconds / rounds`` each side."""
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
    pair = Pair(scenario, num_envs, m + 1)
    n = max(8, 2048 // num_envs)  # steps per timed chunk
    budget = seconds / (2.5 * rounds)
    for _ in range(rounds):
        start = time.perf_counter()
        while time.perf_counter() - start < budget:
            for k in range(n):
                venv.step(pool[k % 8])
            pair.vector_steps += n
        pair.vector_s += time.perf_counter() - start
        start = time.perf_counter()
        while time.perf_counter() - start < budget:
            env.rollout(n, policy, break_when_any_done=False)
            pair.torchrl_steps += n
        pair.torchrl_s += time.perf_counter() - start
        start = time.perf_counter()
        while time.perf_counter() - start < budget / 2:
            floor.rollout(n, policy, break_when_any_done=False)
            pair.floor_steps += n
        pair.floor_s += time.perf_counter() - start
    return pair


def run_torchrl_bench(seconds: float = 8.0, scenario: str = "paper-2", sizes: tuple[int, ...] = (1, 1024)) -> str:
    """The table of ``formation-env bench torchrl``: both sides per batch size, their ratio, and the target."""
    lines = [f"load average at start: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores (the machine may be shared)",
             f"{'scenario':10s} {'E':>5s} {'vector_env agent-steps/s':>25s} {'torchrl rollout':>16s} "
             f"{'no physics':>11s} {'ratio':>7s} {'target':>7s}"]
    for num_envs in sizes:
        pair = time_pair(scenario, num_envs, seconds)
        target = TARGETS.get(num_envs)
        verdict = "" if target is None else f"{target:6.0%} {'met' if pair.ratio >= target else 'NOT met'}"
        lines.append(f"{scenario:10s} {num_envs:5d} {pair.vector_rate:25,.0f} {pair.torchrl_rate:16,.0f} "
                     f"{pair.floor_rate:11,.0f} {pair.ratio:7.1%} {verdict}")
    return "\n".join(lines)
