"""The batched rows of ``formation-env bench env``: ``vector_env`` against a plain ``parallel_env`` loop, same run.

Every figure is wall time of the whole step (actions validated and clipped, dynamics, broadcast, sensing,
observations, rewards, infos, and the automatic resets of formations that end), with actions drawn up front from a
seeded generator in the ``random-small`` regime of the plain rows (uniform in [-0.05, 0.05]^4 around hover). The
reference is a Python loop over ``parallel_env`` copies (one dict per step each; 64 copies, so that even a short
budget covers many episodes and reaches the steady rate of resets; more copies only make the loop slower), timed
in the same process, so the ratio holds even on a busy machine; the load average is printed beside it, and
``cpu-ns/ag`` is the process CPU time (all threads) per agent-step, which a shared machine inflates less. The last
rows time ``vector_env("paper-2", 64)`` (the parallel kernel) in fresh processes with and without ``import torch``
before ``import formation_env``, alternated, and print the ratio of the medians (``formation_env.world``,
"Threads": torch's OpenMP pool once made it 10x slower).
"""

from __future__ import annotations

import importlib.util
import json
import os
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass

import numpy as np

import formation_env
from formation_env.formations import ring_scenario

SCALE = 0.05
LOOP_COPIES = 64  # the loop's rate per agent-step does not grow with more copies; 64 reach the steady reset rate
_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))  # the checkout the child processes import


@dataclass
class BatchedRow:
    name: str
    formations: int
    agents: int  # per formation
    steps_per_s: float  # vector steps (each steps every formation)
    resets: int
    cpu_s_per_step: float = float("nan")  # process CPU time (all threads) per step

    @property
    def cpu_ns_per_agent_step(self) -> float:
        return 1e9 * self.cpu_s_per_step / (self.formations * self.agents)

    @property
    def agent_steps_per_s(self) -> float:
        return self.steps_per_s * self.formations * self.agents

    @property
    def ns_per_agent_step(self) -> float:
        return 1e9 / self.agent_steps_per_s


def time_vector(scenario, num_envs: int, seconds: float, scale: float = SCALE, copy: bool = True) -> BatchedRow:
    """Vector steps per second of ``vector_env(scenario, num_envs, copy=copy)`` (autoresets included)."""
    venv = formation_env.vector_env(scenario, num_envs, seed=0, copy=copy)
    m = venv.n_followers
    rng = np.random.default_rng(0)
    pool = [{"leader": rng.uniform(-scale, scale, (num_envs, 4)).astype(np.float32),
             "followers": rng.uniform(-scale, scale, (num_envs, m, 4)).astype(np.float32)} for _ in range(8)]
    venv.reset()
    venv.step(pool[0])  # compile outside the timing
    steps = resets = 0
    start, cpu = time.perf_counter(), time.process_time()
    while True:
        for _ in range(max(1, 2048 // num_envs)):
            _, _, terminated, truncated, _ = venv.step(pool[steps % 8])
            resets += int(np.count_nonzero(terminated | truncated))
            steps += 1
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            name = scenario if isinstance(scenario, str) else scenario.name
            label = f"vector_env {name} x{num_envs}" + ("" if copy else " copy=False")
            return BatchedRow(label, num_envs, m + 1, steps / elapsed, resets,
                              (time.process_time() - cpu) / steps)


def time_loop(scenario, n_copies: int, seconds: float, scale: float = SCALE) -> BatchedRow:
    """The same formations as ``n_copies`` ``parallel_env`` objects stepped in a Python loop (dict actions)."""
    envs = [formation_env.parallel_env(scenario) for _ in range(n_copies)]
    agents = envs[0].possible_agents
    rng = np.random.default_rng(0)
    pool = [{a: rng.uniform(-scale, scale, 4).astype(np.float32) for a in agents} for _ in range(512)]
    warm = formation_env.parallel_env(scenario)  # compile outside the timing
    warm.reset(seed=0)
    warm.step(pool[0])
    for i, env in enumerate(envs):
        env.reset(seed=i)
    steps = resets = 0
    start, cpu = time.perf_counter(), time.process_time()
    while True:
        for i, env in enumerate(envs):
            if not env.agents:
                env.reset()
                resets += 1
            env.step(pool[(steps + i) % 512])
        steps += 1
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            name = scenario if isinstance(scenario, str) else scenario.name
            return BatchedRow(f"parallel_env {name} loop x{n_copies}", n_copies, len(agents), steps / elapsed, resets,
                              (time.process_time() - cpu) / steps)


TORCH_CASE = ("paper-2", 64)  # the batched step (parallel kernel, E >= 32) that torch's OpenMP pool slowed 10x
_TORCH_CHILD = """
import json, sys
if sys.argv[1] == "torch":
    import torch  # noqa: F401 - first, as an RL program does
from baselines.bench_vector import time_vector
row = time_vector(sys.argv[2], int(sys.argv[3]), float(sys.argv[4]))
import numba
print(json.dumps({"rate": row.agent_steps_per_s, "cpu_ns": row.cpu_ns_per_agent_step,
                  "layer": numba.threading_layer()}))
"""


def time_with_and_without_torch(seconds: float, rounds: int = 3) -> dict[str, list[float]] | str:
    """``vector_env(*TORCH_CASE)`` agent-steps/s in fresh processes, without and with ``import torch`` before
    ``import formation_env``, alternated ``rounds`` times; returns the rates per case (``"without"``, ``"with"``),
    the process CPU ns per agent-step (``"cpu_without"``, ``"cpu_with"``) and the threading layer numba ran
    (``"layer"``), or why it could not run."""
    if importlib.util.find_spec("torch") is None:
        return "torch is not installed"
    rates: dict[str, list] = {"without": [], "with": [], "cpu_without": [], "cpu_with": [], "layer": []}
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [_ROOT, os.environ.get("PYTHONPATH")]))}
    for _ in range(rounds):
        for case, arg in (("without", "none"), ("with", "torch")):
            out = subprocess.run([sys.executable, "-c", _TORCH_CHILD, arg, *map(str, TORCH_CASE), str(seconds)],
                                 capture_output=True, text=True, env=env, check=False)
            if out.returncode != 0:
                return f"the {case}-torch process failed: {out.stderr.strip().splitlines()[-1:]}"
            result = json.loads(out.stdout.strip().splitlines()[-1])
            rates[case].append(result["rate"])
            rates[f"cpu_{case}"].append(result["cpu_ns"])
            rates["layer"].append(result["layer"])
    return rates


def torch_lines(seconds: float, rounds: int = 3) -> list[str]:
    """The benchmark rows of ``time_with_and_without_torch``: each run, the medians and their ratio."""
    name, e = TORCH_CASE
    head = (f"with import torch first (vector_env {name} x{e}, fresh processes, alternated, {rounds} each; "
            f"load average {os.getloadavg()[0]:.2f}):")
    rates = time_with_and_without_torch(seconds, rounds)
    if isinstance(rates, str):
        return [head, f"  not run: {rates}"]
    med = {case: statistics.median(rates[case]) for case in ("without", "with")}
    lines = [head]
    for case in ("without", "with"):
        runs = " ".join(f"{r:,.0f}" for r in rates[case])
        cpu = statistics.median(rates[f"cpu_{case}"])
        lines.append(f"  {case + ' torch':14s} median {med[case]:12,.0f} agent-steps/s, {cpu:6.0f} cpu-ns/agent-step"
                     f"  (runs: {runs})")
    cpu_ratio = statistics.median(rates["cpu_with"]) / statistics.median(rates["cpu_without"])
    lines.append(f"  ratio with/without torch: {med['with'] / med['without']:.2f} agent-steps/s, {cpu_ratio:.2f} "
                 f"cpu-ns/agent-step  (numba threading layer: {', '.join(sorted(set(rates['layer'])))})")
    return lines


def _line(row: BatchedRow, ref: BatchedRow | None = None) -> str:
    ratio = f"{row.agent_steps_per_s / ref.agent_steps_per_s:8.1f}x" if ref is not None else "        -"
    return (f"{row.name:40s} {row.formations * row.agents:7d} {row.steps_per_s:10,.1f} {row.agent_steps_per_s:14,.0f} "
            f"{row.ns_per_agent_step:9.0f} {row.cpu_ns_per_agent_step:9.0f} {row.resets:7d} {ratio}")


HEADER = (f"{'batched (wall time, random-small)':40s} {'agents':>7s} {'steps/s':>10s} {'agent-steps/s':>14s} "
          f"{'ns/agent':>9s} {'cpu-ns/ag':>9s} {'resets':>7s} {'vs loop':>9s}")


def run_vector_bench(seconds: float = 3.0, torch_rounds: int = 3) -> str:
    """The batched rows: headline (paper-5 x 1024 against the loop), cost as B and M grow, 50 followers, and the
    step with and without torch imported first (``torch_rounds`` alternated pairs of processes; 0 skips them)."""
    load = os.getloadavg()[0]
    lines = ["", f"load average at start: {load:.2f} on {os.cpu_count()} cores (the machine may be shared)", HEADER]
    loop = time_loop("paper-5", LOOP_COPIES, seconds)
    headline = time_vector("paper-5", 1024, seconds)
    lines += [_line(loop), _line(headline, loop)]
    lines.append("cost per agent-step as B grows (paper-5):")
    for b in (1, 16, 256):
        lines.append(_line(time_vector("paper-5", b, seconds), loop))
    lines.append("few formations (the SB3 recipe steps paper-2 x 2 with copy=False: no allocation per step):")
    lines += [_line(time_vector("paper-2", 2, seconds), loop), _line(time_vector("paper-2", 2, seconds, copy=False),
                                                                     loop)]
    lines.append("cost per agent-step as M grows (ring_scenario(M), B = 256):")
    for m in (2, 5, 10, 20, 50):
        lines.append(_line(time_vector(ring_scenario(m), 256, seconds), loop))
    ring50 = ring_scenario(50)
    single = time_loop(ring50, 1, seconds)
    lines.append("50 followers (ring_scenario(50)) in both envs:")
    lines += [_line(single), _line(time_vector(ring50, 1, seconds), single), _line(time_vector(ring50, 64, seconds),
                                                                                  single)]
    if torch_rounds > 0:
        lines += torch_lines(seconds, torch_rounds)
    lines.append(f"headline: paper-5 x 1024: {headline.agent_steps_per_s:,.0f} agent-steps/s, "
                 f"{headline.agent_steps_per_s / loop.agent_steps_per_s:.1f}x the parallel_env loop (same run)")
    return "\n".join(lines)
