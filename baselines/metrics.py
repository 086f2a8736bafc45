"""The measured figures of one episode (``EpisodeMetrics``, ``episode_metrics``): what ``formation-env evaluate``, the
suite and the training's evaluations aggregate (``baselines.evaluate.summarise``). Every figure is read from the
env's infos and the recorded ``Trajectory``, never from a training reward; the column definitions are in
``baselines.evaluate``'s docstring.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from baselines.rollout import FORMATION_THRESHOLD, HOLD_SECONDS, Trajectory
from formation_env.rewards import input_error

FINAL_FRACTION = 0.25
"""The final share of an episode over which the final RMS error is taken (the last 10 s of the default 40 s)."""


@dataclass
class EpisodeMetrics:
    """The measured figures of one episode (see the module docstring).

    ``outcome`` is ``Trajectory.outcome`` (held / lost / never, the held-formation rule); ``reached`` is
    ``outcome == "held"`` in an episode without a crash. Compute: medians over the episode's steps [ms] of one
    follower policy call (mean over the followers of a step) and of the leader's, wall and CPU time, **without the
    first call of a policy** (its one-off start-up cost, in ``first_call_ms`` when this episode holds it, else NaN).
    Solver honesty (controllers that report ``last_stats`` with a ``status``, the NMPCs; NaN for the others):
    ``solver_not_ok_pct``, the share of their calls (leader and followers) not ``"ok"`` (degraded or a fallback), and
    ``budget_hit_pct``, the share that stopped at or ended over the real-time budget (``SolverOptions.budget``).
    ``train_seed`` names the training run of a seed-set controller (``""`` otherwise); ``wall_s`` the wall time
    the episode took to fly, env and every policy [s] (a batched episode: its share). ``compute_steps`` holds the
    per-step times the medians come from (not written to the CSVs; the tables pool them over episodes).
    """

    seed: int
    steps: int
    crashed: bool
    termination_reason: str
    reached: bool
    outcome: str
    time_to_formation: float
    final_rms: float
    mean_error: float
    connected: float
    speed_violations: float
    peak_speed: float
    peak_speed_time: float
    effort: float
    follower_compute_ms: float
    leader_compute_ms: float
    follower_cpu_ms: float = float("nan")
    leader_cpu_ms: float = float("nan")
    first_call_ms: float = float("nan")
    leader_velocity_error: float = float("nan")
    leader_velocity_error_final: float = float("nan")
    train_seed: str = ""
    wall_s: float = float("nan")
    solver_not_ok_pct: float = float("nan")
    budget_hit_pct: float = float("nan")
    compute_steps: dict[str, np.ndarray] = field(default_factory=dict, repr=False, compare=False)

    def row(self) -> dict[str, Any]:
        """The CSV row: every field but ``compute_steps``."""
        return {k: v for k, v in asdict(self).items() if k != "compute_steps"}


CSV_EPISODE_FIELDS = [f for f in EpisodeMetrics.__dataclass_fields__ if f != "compute_steps"]


def _step_times(times: np.ndarray, skip_first: bool) -> dict[str, np.ndarray]:
    """Per-step follower (mean over the followers called) and leader times [ms] of a (K, M + 1) array, the
    policy's first call (step 0) left out when ``skip_first``."""
    if times is None or times.size == 0:
        return {"follower": np.empty(0), "leader": np.empty(0)}
    times = times[1:] if skip_first else times
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a step with every follower failed: NaN
        follower = np.nanmean(times[:, 1:], axis=1) * 1e3
    return {"follower": follower[np.isfinite(follower)], "leader": times[:, 0] * 1e3}


def finite_mean(values: Sequence[float]) -> float:
    """The mean of the finite values; NaN when there is none."""
    finite = [v for v in values if math.isfinite(v)]
    return float(np.mean(finite)) if finite else float("nan")


def _solver_shares(traj: Trajectory) -> tuple[float, float]:
    """(not-ok share, budget-hit share) [%] of the policy calls that reported a solver ``status`` (the budget share of
    those that flew with a budget); NaN without any."""
    stats = [s for items in traj.stats.values() for s in items if "status" in s]
    budgeted = [s for s in stats if "budget" in s]
    not_ok = 100.0 * sum(s["status"] != "ok" for s in stats) / len(stats) if stats else float("nan")
    hits = (100.0 * sum(bool(s["budget_stop"] or s["over_budget"]) for s in budgeted) / len(budgeted) if budgeted
            else float("nan"))
    return not_ok, hits


def median_or_nan(values: np.ndarray) -> float:
    """The median; NaN for an empty array."""
    return float(np.median(values)) if values.size else float("nan")


def episode_metrics(traj: Trajectory, env: Any, seed: int, final_fraction: float = FINAL_FRACTION,
                    first_call: bool = False, train_seed: str = "") -> EpisodeMetrics:
    """Measure one recorded episode of ``env`` (the env that flew it, for the agents' parameters).

    ``first_call``: this episode's step 0 was the first call of its policies (then it is left out of the compute
    figures and reported as ``first_call_ms``, the sum over the agents' first calls)."""
    base = getattr(env, "unwrapped", env)
    followers = base.possible_agents[1:]
    steps = traj.actions.shape[0]
    ttf = traj.time_to_formation(FORMATION_THRESHOLD)
    crashed = bool(traj.termination_reason)
    outcome = traj.outcome(FORMATION_THRESHOLD, HOLD_SECONDS)
    final_seconds = final_fraction * base.max_cycles * base.scenario.delta
    v_max = np.array([base.agent_params(a).v_max for a in followers])
    effort = []
    for j, agent in enumerate(followers, start=1):
        u = base.action_to_input(agent, traj.actions[:, j].astype(np.float64))
        effort.append(np.sum(input_error(u, base.agent_params(agent)) ** 2, axis=-1))
    team = traj.team()  # followers in the team (a failed follower is left out from its failure on)
    speed = np.where(team, traj.speed[:, 1:], np.nan)
    skip = first_call and steps > 1
    wall = _step_times(traj.compute_time, skip)
    cpu = _step_times(traj.cpu_time, skip) if traj.cpu_time is not None else _step_times(np.empty(0), False)
    first = float(np.nansum(traj.compute_time[0]) * 1e3) if first_call and steps else float("nan")
    reached = outcome == "held" and not crashed
    not_ok_pct, budget_pct = _solver_shares(traj)
    return EpisodeMetrics(
        seed=seed,
        steps=steps,
        crashed=crashed,
        termination_reason=traj.termination_reason,
        reached=reached,
        outcome=outcome,
        time_to_formation=float(ttf) if reached else float("nan"),
        final_rms=float("nan") if crashed else traj.final_rms_error(final_seconds),
        mean_error=float(np.mean(traj.formation_error[team])),
        connected=float(np.mean((traj.connected | ~team).all(axis=1))),
        speed_violations=float(np.sum((speed[1:] > v_max) & team[1:]) / max(1, np.sum(team[1:]))),
        peak_speed=float(np.nanmax(speed)),
        peak_speed_time=float(traj.t[np.nanargmax(np.nanmax(speed, axis=1))]),
        effort=float(np.mean(np.asarray(effort).T[team[1:]])),
        follower_compute_ms=median_or_nan(wall["follower"]),
        leader_compute_ms=median_or_nan(wall["leader"]),
        follower_cpu_ms=median_or_nan(cpu["follower"]),
        leader_cpu_ms=median_or_nan(cpu["leader"]),
        first_call_ms=first,
        leader_velocity_error=float(np.mean(traj.velocity_error[1:, 0])),
        leader_velocity_error_final=float(np.mean(traj.velocity_error[1:, 0][traj.t[1:] >= traj.t[-1] - final_seconds
                                                                               ])),
        train_seed=train_seed,
        solver_not_ok_pct=not_ok_pct,
        budget_hit_pct=budget_pct,
        compute_steps={f"{role}_{kind}": times[role].astype(np.float32)
                       for kind, times in (("wall", wall), ("cpu", cpu)) for role in ("follower", "leader")},
    )


