"""Sampling benchmarks of the RLlib path (``formation-env rllib bench``), each against a reference in the same run.

* ``env``: one env runner in this process samples with PPO's exploration forward pass (the modules of
  ``build_ppo_config``, untrained) on (a) ``FormationMultiAgentEnv`` with B formations per call and (b) RLlib's
  plain ``ParallelPettingZooEnv(formation_env.parallel_env(...))``, with one env and with B envs (RLlib's
  ``SyncVectorMultiAgentEnv``: Python copies). Agent steps per second of wall time, and the ratios.
* ``runners``: a local Ray instance with K remote env runners (``FormationEnvRunner``, one CPU each) sampling in
  parallel (``EnvRunnerGroup.foreach_env_runner``), for each K given: agent steps/s and the speed-up over the
  first K. The samples are thrown away (no learning), so this is the sampling throughput the learner sees.

Both report agent steps (one agent's transition), the unit RLlib trains on; one env step of
``FormationMultiAgentEnv`` holds B x (M + 1) of them. Wall time on a shared machine is noisy: compare the ratios.
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

from baselines.rllib.algorithm import build_ppo_config
from baselines.rllib.config import RLlibTrainConfig


def _pz_env_creator(env_config: dict) -> Any:
    """RLlib env creator of the reference: ``ParallelPettingZooEnv`` over one ``parallel_env``."""
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    import formation_env

    return ParallelPettingZooEnv(formation_env.parallel_env(env_config["scenario"],
                                                            max_cycles=env_config.get("max_cycles")))


def _pz_config(cfg: RLlibTrainConfig, num_envs: int):
    """``build_ppo_config`` on the reference env, with its raw observation spaces."""
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    import formation_env
    from baselines.rllib.module import FormationPPOModule

    probe = formation_env.parallel_env(cfg.scenario)
    config = build_ppo_config(cfg, env=_pz_env_creator, env_config={"scenario": cfg.scenario,
                                                                     "max_cycles": cfg.max_cycles})
    spec = config.rl_module_spec
    specs = {name: RLModuleSpec(module_class=FormationPPOModule, observation_space=probe.observation_space(agent),
                                action_space=probe.action_space(agent), model_config=s.model_config)
             for (name, s), agent in zip(spec.rl_module_specs.items(), ("leader", "follower_1"))}
    from ray.rllib.env.multi_agent_env_runner import MultiAgentEnvRunner

    return (config.rl_module(rl_module_spec=MultiRLModuleSpec(rl_module_specs=specs))
            .env_runners(env_runner_cls=MultiAgentEnvRunner, num_envs_per_env_runner=num_envs))


def _time_runner(runner: Any, agent_steps: int, warmup: int) -> tuple[float, float, int]:
    """(agent steps/s wall, agent steps/s CPU, agent steps) of ``runner.sample``."""
    runner.sample(num_timesteps=warmup, explore=True)
    t0, c0 = time.perf_counter(), time.process_time()
    episodes = runner.sample(num_timesteps=agent_steps, explore=True)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    n = sum(len(sa) for ep in episodes for sa in ep.agent_episodes.values())
    return n / wall, n / max(cpu, 1e-9), n


def env_bench(scenario: str = "paper-2", formations: int = 64, agent_steps: int = 30000, warmup: int = 3000,
              echo: Any = print) -> str:
    """The ``env`` benchmark (module docstring): a table and the ratios."""
    import torch

    from baselines.rllib.runner import FormationEnvRunner

    torch.set_num_threads(1)
    cfg = RLlibTrainConfig(scenario=scenario, formations_per_runner=formations, num_env_runners=0)
    rows = []
    runs = [(f"FormationMultiAgentEnv, B = {formations} per call", lambda: FormationEnvRunner(
                config=build_ppo_config(cfg))),
            ("ParallelPettingZooEnv, 1 env", lambda: _reference_runner(cfg, 1)),
            (f"ParallelPettingZooEnv, {formations} envs (SyncVectorMultiAgentEnv)",
             lambda: _reference_runner(cfg, formations))]
    for name, make in runs:
        echo(f"sampling: {name} ...")
        runner = make()
        wall, cpu, n = _time_runner(runner, agent_steps, warmup)
        runner.stop()
        rows.append((name, wall, cpu, n))
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    lines = [f"RLlib env-runner sampling, {scenario}, PPO exploration forward pass (untrained modules), one runner in "
             f"this process, torch 1 thread; load average at the end {load:.2f} on {os.cpu_count()} cores",
             f"{'env':58s} {'agent-steps/s':>14s} {'per CPU-s':>10s} {'agent steps':>12s}"]
    lines += [f"{name:58s} {wall:14,.0f} {cpu:10,.0f} {n:12,d}" for name, wall, cpu, n in rows]
    ref1, refb = rows[1][1], rows[2][1]
    lines.append(f"ratio FormationMultiAgentEnv / ParallelPettingZooEnv (1 env): {rows[0][1] / ref1:.1f}x; "
                 f"/ ParallelPettingZooEnv ({formations} envs): {rows[0][1] / refb:.1f}x")
    return "\n".join(lines)


def _reference_runner(cfg: RLlibTrainConfig, num_envs: int) -> Any:
    from ray.rllib.env.multi_agent_env_runner import MultiAgentEnvRunner

    return MultiAgentEnvRunner(config=_pz_config(cfg, num_envs))


def runners_bench(scenario: str = "paper-2", formations: int = 64, counts: Sequence[int] = (1, 2),
                  agent_steps: int = 30000, address: str | None = None, echo: Any = print) -> str:
    """The ``runners`` benchmark (module docstring): K remote env runners sampling in parallel."""
    import ray

    from baselines.rllib.train import init_ray

    init_ray(address, max(counts))
    cpus = ray.cluster_resources().get("CPU", 0)
    rows = []
    for k in counts:
        echo(f"sampling with {k} remote env runner(s) ...")
        cfg = RLlibTrainConfig(scenario=scenario, formations_per_runner=formations, num_env_runners=k)
        algo = build_ppo_config(replace(cfg)).build_algo()
        group = algo.env_runner_group
        per_runner = max(agent_steps // k, 1)
        group.foreach_env_runner(lambda r: len(r.sample(num_timesteps=2000, explore=True)), local_env_runner=False)
        t0 = time.perf_counter()
        counts_k = group.foreach_env_runner(
            lambda r, n=per_runner: sum(len(sa) for ep in r.sample(num_timesteps=n, explore=True)
                                        for sa in ep.agent_episodes.values()), local_env_runner=False)
        wall = time.perf_counter() - t0
        algo.stop()
        total = int(sum(counts_k))
        rows.append((k, total / wall, total, wall))
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    lines = [f"RLlib remote env runners sampling in parallel, {scenario}, B = {formations} formations per runner; "
             f"Ray cluster CPUs {cpus:g}; load average at the end {load:.2f}",
             f"{'runners':>8s} {'agent-steps/s':>14s} {'per runner':>11s} {'agent steps':>12s} {'wall s':>7s} "
             f"{'speed-up':>9s}"]
    base = rows[0][1]
    lines += [f"{k:8d} {rate:14,.0f} {rate / k:11,.0f} {n:12,d} {wall:7.2f} {rate / base:8.2f}x"
              for k, rate, n, wall in rows]
    return "\n".join(lines)
