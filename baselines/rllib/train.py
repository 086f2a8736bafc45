"""The RLlib training loop: ``train(cfg, out, iterations, resume=..., address=...)``.

Starts (or joins) Ray, builds PPO from ``RLlibTrainConfig`` (``baselines.rllib.config``), runs ``algo.train()``
until the run has ``iterations`` iterations in total, writes one ``metrics.csv`` row and one progress line per
iteration and a checkpoint every ``checkpoint_every`` iterations and at the end (also on Ctrl-C). ``resume=True``
continues from the newest complete checkpoint of ``out`` (naming the broken ones it skipped) and refuses settings
that differ from the run's (``RLlibTrainConfig.mismatches``).
"""

from __future__ import annotations

import csv
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from baselines.files import write_atomic
from baselines.rllib.algorithm import build_ppo_config
from baselines.rllib.checkpoints import (
    CheckpointError,
    load_run_config,
    newest_valid,
    prune,
    read_marker,
    save_checkpoint,
)
from baselines.rllib.config import CONFIG_FILE, RLlibTrainConfig

METRICS_FILE = "metrics.csv"
FORMATION_KEYS = ("episodes", "length", "terminated", "leader_env_return", "follower_env_return",
                  "leader_velocity_error", "formation_error", "final_formation_error")
CSV_FIELDS = ("iteration", "agent_steps", "wall_s", "cpu_s", "iteration_s", "sample_s", "learn_s",
              "agent_steps_per_s", *(f"formation_{k}" for k in FORMATION_KEYS), "leader_vf_explained_var",
              "follower_vf_explained_var", "leader_entropy", "follower_entropy")
KEEP_CHECKPOINTS = 3


@dataclass
class TrainResult:
    """What a run produced: its last checkpoint, iterations done, and the wall / CPU time of this call [s]."""

    checkpoint: Path
    iterations: int
    agent_steps: int
    wall_s: float
    cpu_s: float
    interrupted: bool = False


def check_out_dir(out: Path, resume: bool) -> None:
    """``out`` must be creatable and writable; an existing run there needs ``resume`` (never overwritten)."""
    if out.exists() and not out.is_dir():
        raise CheckpointError(f"--out {out} exists and is not a folder")
    if not resume and (out / CONFIG_FILE).exists():
        raise CheckpointError(f"{out} already holds a run ({CONFIG_FILE}); use --resume to continue it or choose "
                              "another --out")
    if resume and not (out / CONFIG_FILE).exists():
        raise CheckpointError(f"nothing to resume in {out}: no {CONFIG_FILE}")
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise CheckpointError(f"--out {out} is not writable: {exc.strerror or exc}") from exc


def init_ray(address: str | None, num_env_runners: int) -> None:
    """Join the cluster at ``address`` (or ``RAY_ADDRESS``), else start a local Ray instance sized to this
    machine (at least one CPU per env runner)."""
    import ray

    if ray.is_initialized():
        return
    address = address or os.environ.get("RAY_ADDRESS")
    if address:
        ray.init(address=address, log_to_driver=False)
    else:
        ray.init(num_cpus=max(os.cpu_count() or 1, num_env_runners), include_dashboard=False, log_to_driver=False)


def _metric(result: dict, *keys: str, default: float = math.nan) -> float:
    value: Any = result
    for key in keys:
        if not isinstance(value, dict) or key not in value:
            return default
        value = value[key]
    try:
        return float(value)
    except (TypeError, ValueError):
        return default


def metrics_row(result: dict, iteration: int, agent_steps: int, wall: float, cpu: float, iteration_s: float
                ) -> dict[str, float]:
    """One ``metrics.csv`` row from an ``algo.train()`` result."""
    er = result.get("env_runners", {})
    sampled = sum(float(v) for v in (er.get("num_agent_steps_sampled") or {}).values())
    row = {"iteration": iteration, "agent_steps": agent_steps, "wall_s": round(wall, 2), "cpu_s": round(cpu, 2),
           "iteration_s": round(iteration_s, 3), "sample_s": _metric(result, "timers", "env_runner_sampling_timer"),
           "learn_s": _metric(result, "timers", "learner_update_timer"),
           "agent_steps_per_s": round(sampled / iteration_s, 1) if iteration_s > 0 else math.nan}
    for key in FORMATION_KEYS:
        row[f"formation_{key}"] = _metric(er, "formation", key)
    for module in ("leader", "follower"):
        row[f"{module}_vf_explained_var"] = _metric(result, "learners", module, "vf_explained_var")
        row[f"{module}_entropy"] = _metric(result, "learners", module, "entropy")
    return row


def progress_line(row: dict[str, float], total: int) -> str:
    return (f"iter {int(row['iteration']):4d}/{total} | {int(row['agent_steps']):>10,d} agent steps | "
            f"{row['agent_steps_per_s']:7.0f} steps/s | episode len {row['formation_length']:6.1f} | "
            f"crashed {100 * row['formation_terminated']:5.1f} % | e_vL {row['formation_leader_velocity_error']:.3f} "
            f"m/s | formation err {row['formation_formation_error']:.3f} m | wall {row['wall_s']:.0f} s")


def train(cfg: RLlibTrainConfig, out: str | Path, iterations: int, resume: bool = False,
          address: str | None = None, log: Callable[[str], None] = print, time_limit_s: float | None = None
          ) -> TrainResult:
    """Train until the run in ``out`` has ``iterations`` iterations (module docstring), or until this call has
    used ``time_limit_s`` seconds of wall time (then it checkpoints and stops after the current iteration)."""
    out = Path(out)
    if iterations < 1:
        raise ValueError(f"iterations must be >= 1, got {iterations}")
    check_out_dir(out, resume)
    start_iteration, agent_steps, restore = 0, 0, None
    if resume:
        saved = load_run_config(out)
        problems = cfg.mismatches(saved)
        if problems:
            raise CheckpointError("--resume with settings that differ from the run's: " + "; ".join(problems))
        restore, skipped = newest_valid(out)
        for path, why in skipped:
            log(f"skipping broken checkpoint {path}: {why}")
        if restore is None:
            raise CheckpointError(f"nothing to resume in {out}: no complete checkpoint"
                                  + (f" ({len(skipped)} broken)" if skipped else ""))
        meta = read_marker(restore)
        start_iteration, agent_steps = int(meta["iteration"]), int(meta["agent_steps"])
        if start_iteration >= iterations:
            log(f"{out} already has {start_iteration} iterations (>= {iterations}); nothing to do")
            return TrainResult(restore, start_iteration, agent_steps, 0.0, 0.0)
    else:
        write_atomic(out / CONFIG_FILE, cfg.to_json().encode())
    init_ray(address, cfg.num_env_runners)
    algo = build_ppo_config(cfg).build_algo()
    if restore is not None:
        try:
            algo.restore_from_path(str(restore.resolve()))
        except Exception as exc:  # RLlib raises many kinds on a corrupt file
            algo.stop()
            raise CheckpointError(f"could not restore {restore}: {type(exc).__name__}: {exc}") from exc
        log(f"resumed from {restore} (iteration {start_iteration}, {agent_steps:,d} agent steps)")
    csv_path = out / METRICS_FILE
    new_csv = not csv_path.exists()
    wall0, cpu0 = time.perf_counter(), time.process_time()
    iteration, last = start_iteration, restore
    interrupted = False

    def checkpoint() -> Path:
        meta = {"iteration": iteration, "agent_steps": agent_steps, "config": json_config(cfg),
                "modules": list(cfg.modules), "scenario": cfg.scenario, "leader": cfg.leader}
        path = save_checkpoint(algo, out, iteration, meta)
        prune(out, KEEP_CHECKPOINTS)
        return path

    try:
        with csv_path.open("a", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=list(CSV_FIELDS))
            if new_csv:
                writer.writeheader()
            while iteration < iterations:
                t0 = time.perf_counter()
                result = algo.train()
                iteration += 1
                er = result.get("env_runners", {})
                agent_steps += int(sum(float(v) for v in (er.get("num_agent_steps_sampled") or {}).values()))
                row = metrics_row(result, iteration, agent_steps, time.perf_counter() - wall0,
                                  time.process_time() - cpu0, time.perf_counter() - t0)
                writer.writerow(row)
                fh.flush()
                log(progress_line(row, iterations))
                out_of_time = time_limit_s is not None and time.perf_counter() - wall0 >= time_limit_s
                if iteration % cfg.checkpoint_every == 0 or iteration == iterations or out_of_time:
                    last = checkpoint()
                if out_of_time and iteration < iterations:
                    log(f"time limit of {time_limit_s:.0f} s reached after {iteration} iterations")
                    break
    except KeyboardInterrupt:
        interrupted = True
        if iteration > start_iteration:
            last = checkpoint()
            log(f"interrupted: checkpoint {last} saved")
    finally:
        algo.stop()
    return TrainResult(last, iteration, agent_steps, time.perf_counter() - wall0, time.process_time() - cpu0,
                       interrupted)


def json_config(cfg: RLlibTrainConfig) -> dict[str, Any]:
    import json

    return json.loads(cfg.to_json())
