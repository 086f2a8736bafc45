"""``formation-env bench env``: steps/s of ``parallel_env`` against MPE2's ``simple_spread`` (N = 6), same run.

MPE2 renames the module with each version of the env (``simple_spread_v3`` up to mpe2 1.1, ``simple_spread_v4``
from 1.2): ``find_simple_spread`` takes the newest ``simple_spread_v<N>`` it finds. When the reference run cannot
be made, the table says why: mpe2 not installed, no simple_spread module in it, or the import error itself.

Actions are drawn up front from seeded generators (a pool cycled through), so the timing measures the env's
``step`` (and the ``reset`` of episodes that end), not the action sampler. Two action regimes for ours:

* ``random``: uniform over the whole action box; the stiff quads flip within a few steps, so resets are frequent;
* ``random-small``: uniform in [-0.05, 0.05]^4 around hover, long episodes (the regime of training and control).
"""

from __future__ import annotations

import importlib
import pkgutil
import re
import time
from dataclasses import dataclass
from types import ModuleType

import numpy as np

import formation_env


@dataclass
class BenchRow:
    name: str
    agents: int
    steps_per_s: float
    resets: int

    @property
    def agent_steps_per_s(self) -> float:
        return self.steps_per_s * self.agents


def _time_env(env, action_pool: list[dict], seconds: float) -> tuple[float, int]:
    env.reset(seed=0)
    steps = resets = 0
    n_pool = len(action_pool)
    start = time.perf_counter()
    while True:
        for _ in range(200):
            if not env.agents:
                env.reset()
                resets += 1
            env.step(action_pool[steps % n_pool])
            steps += 1
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            return steps / elapsed, resets


def _ours(scenario: str, scale: float, seconds: float) -> BenchRow:
    env = formation_env.parallel_env(scenario)
    rng = np.random.default_rng(0)
    pool = [{a: rng.uniform(-scale, scale, 4).astype(np.float32) for a in env.possible_agents} for _ in range(512)]
    label = "random" if scale == 1.0 else "random-small"
    rate, resets = _time_env(env, pool, seconds)
    return BenchRow(f"formation {scenario} ({label})", len(env.possible_agents), rate, resets)


class ReferenceUnavailable(Exception):
    """The MPE2 reference run cannot be made; the message says why."""


def find_simple_spread() -> ModuleType:
    """The newest ``mpe2.simple_spread_v<N>`` module, or ``ReferenceUnavailable`` with the true reason."""
    try:
        import mpe2
    except ModuleNotFoundError as exc:
        if exc.name != "mpe2":
            raise ReferenceUnavailable(f"mpe2 is installed but does not import: {exc}") from exc
        raise ReferenceUnavailable("MPE2 not installed: pip install 'formation-env[bench]' for the reference run"
                                   ) from exc
    except Exception as exc:  # noqa: BLE001 - any import failure is reported as what it is
        raise ReferenceUnavailable(f"mpe2 is installed but does not import: {type(exc).__name__}: {exc}") from exc
    found = []
    for info in pkgutil.iter_modules(getattr(mpe2, "__path__", [])):
        match = re.fullmatch(r"simple_spread_v(\d+)", info.name)
        if match:
            found.append((int(match.group(1)), info.name))
    if not found:
        version = getattr(mpe2, "__version__", "?")
        raise ReferenceUnavailable(f"mpe2 {version} has no simple_spread_v<N> module")
    name = max(found)[1]
    try:
        return importlib.import_module(f"mpe2.{name}")
    except Exception as exc:  # noqa: BLE001
        raise ReferenceUnavailable(f"mpe2.{name} does not import: {type(exc).__name__}: {exc}") from exc


def _mpe(seconds: float) -> BenchRow:
    module = find_simple_spread()
    env = module.parallel_env(N=6, max_cycles=25)
    rng = np.random.default_rng(0)
    pool = [{a: int(rng.integers(5)) for a in env.possible_agents} for _ in range(512)]
    rate, resets = _time_env(env, pool, seconds)
    return BenchRow(f"mpe2 {module.__name__.rsplit('.', 1)[-1]} N=6 (random)", 6, rate, resets)


def run_env_bench(seconds: float = 3.0, batched: bool = True) -> str:
    """Run the benchmark and return its printed table."""
    formation_env.parallel_env("paper-5").reset(seed=0)  # compile the numba kernels outside the timing
    rows = [_ours(s, scale, seconds) for s in ("paper-2", "paper-5") for scale in (1.0, 0.05)]
    try:
        mpe = _mpe(seconds)
        rows.append(mpe)
        why = ""
    except ReferenceUnavailable as exc:
        mpe, why = None, str(exc)
    lines = [f"{'env':44s} {'agents':>6s} {'steps/s':>10s} {'agent-steps/s':>14s} {'resets':>7s} {'vs MPE2':>8s}"]
    for row in rows:
        ratio = f"{row.steps_per_s / mpe.steps_per_s:7.1f}x" if mpe else "      -"
        lines.append(f"{row.name:44s} {row.agents:6d} {row.steps_per_s:10,.0f} {row.agent_steps_per_s:14,.0f} "
                     f"{row.resets:7d} {ratio}")
    if mpe is None:
        lines.append(f"(no MPE2 reference run: {why})")
    if batched:
        from baselines.bench_vector import run_vector_bench

        lines.append(run_vector_bench(seconds))
    return "\n".join(lines)
