"""Closed-loop episodes with per-agent policies, recorded for figures, tables and benchmarks."""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from formation_env.dynamics import rotation_matrix
from formation_env.termination import termination_name

Policy = Callable[[np.ndarray], np.ndarray]

FORMATION_THRESHOLD = 0.05
"""A team is "in formation" when every follower's formation error ||chi_hat - chi|| is below this [m]."""
HOLD_SECONDS = 5.0
"""[s] An episode counts as "reached and held" only when the team is in formation without a break for at least
this long at its end (``Trajectory.outcome``): a team that first crosses the band in the last seconds has not shown
that it holds it."""
OUTCOMES = ("held", "lost", "never")
"""``Trajectory.outcome``: reached and held (in formation for the last ``HOLD_SECONDS`` or more), reached and lost
(in formation at some step, not held to the end for that long), never reached."""


@dataclass
class Trajectory:
    """One recorded episode. Arrays are indexed by step k = 0 .. K (row 0 = after reset).

    Attributes:
        t: times [s] (K + 1,).
        positions: true positions (K + 1, M + 1, 3) [m] (row 0 of the agent axis is the leader).
        slots: desired follower positions x_L - chi_hat_{F_i L} (K + 1, M, 3) [m].
        formation_error: ||chi_hat_{F_i L} - chi_{F_i L}|| per follower (K + 1, M) [m].
        bearing_error: ||beta_hat_{F_i L} - beta_{F_i L}|| per follower (K + 1, M) (unit vectors).
        leader_error: ||e_LF|| of eq. 9a, the sum over the followers the leader sees (N_L: inside r) (K + 1,) [m].
        velocity_error: ||e_v|| per agent (K + 1, M + 1) [m/s].
        speed: ||v|| per agent (K + 1, M + 1) [m/s].
        connected: follower within the leader's radius (K + 1, M).
        rewards: per agent (K, M + 1).
        compute_time: wall time of each agent's policy call (K, M + 1) [s] (a batched call: its time / E).
        cpu_time: process CPU time of each agent's policy call (K, M + 1) [s] (all threads of the process).
        actions: (K, M + 1, 4) normalised actions.
        termination_reason: "" when the episode ran to its time limit.
        active: follower in the team (K + 1, M): False from the step in which it failed (env option
            ``failure_follower``); its entries above are then NaN (errors, speed), False (connected) or 0 (rewards,
            actions), and the figures below leave it out.
    """

    agents: list[str]
    t: np.ndarray
    positions: np.ndarray
    slots: np.ndarray
    formation_error: np.ndarray
    bearing_error: np.ndarray
    leader_error: np.ndarray
    velocity_error: np.ndarray
    speed: np.ndarray
    connected: np.ndarray
    rewards: np.ndarray
    compute_time: np.ndarray
    actions: np.ndarray
    termination_reason: str = ""
    stats: dict[str, list[dict]] = field(default_factory=dict)
    active: np.ndarray | None = None
    cpu_time: np.ndarray | None = None

    def team(self) -> np.ndarray:
        """``active``, or all True when the recording has none (K + 1, M)."""
        return np.ones(self.formation_error.shape, dtype=bool) if self.active is None else self.active

    def time_to_formation(self, threshold: float = FORMATION_THRESHOLD) -> float:
        """First time [s] from which every follower in the team stays within ``threshold`` to the end; inf if never."""
        inside = ((self.formation_error < threshold) | ~self.team()).all(axis=1)
        if not inside[-1]:
            return float("inf")
        outside = np.flatnonzero(~inside)
        first = 0 if outside.size == 0 else outside[-1] + 1
        return float(self.t[first])

    def outcome(self, threshold: float = FORMATION_THRESHOLD, hold_seconds: float = HOLD_SECONDS) -> str:
        """``"held"``: in formation (every follower in the team within ``threshold``) without a break for the last
        ``hold_seconds`` or more (up to the last step); ``"lost"``: in formation at some step, but not so; ``"never"``:
        at no step (``OUTCOMES``). An episode that ended early (a crash) is judged on the steps it flew."""
        inside = ((self.formation_error < threshold) | ~self.team()).all(axis=1)
        if not inside.any():
            return "never"
        ttf = self.time_to_formation(threshold)
        held = np.isfinite(ttf) and self.t[-1] - ttf >= hold_seconds - 1e-9
        return "held" if held else "lost"

    def final_rms_error(self, last_seconds: float = 10.0) -> float:
        """RMS formation error over followers and the last ``last_seconds`` of the episode [m]."""
        keep = self.t >= self.t[-1] - last_seconds
        errors = self.formation_error[keep][self.team()[keep]]
        return float(np.sqrt(np.mean(errors ** 2))) if errors.size else float("nan")

    @property
    def closed_loop_cost(self) -> float:
        """Sum over steps and agents of the stage costs (= minus the env's rewards)."""
        return float(-self.rewards.sum())


def run_episode(
    env,
    policies: Mapping[str, Policy],
    seed: int | None = None,
    options: dict | None = None,
    progress: Callable[[int], None] | None = None,
) -> Trajectory:
    """Run ``policies`` (one per agent, each fed only its own observation) until the episode ends.

    Args:
        env: a ``formation_env.parallel_env``.
        policies: ``{agent: policy}``; a policy with a ``reset()`` method is reset first, one with ``last_stats``
            has those recorded per step in ``Trajectory.stats``.
        seed: passed to ``env.reset``.
        options: passed to ``env.reset``.
        progress: called with 1 after every step (e.g. a tqdm bar's ``update``).
    """
    base = env.unwrapped if hasattr(env, "unwrapped") else env
    agents = list(base.possible_agents)
    for policy in policies.values():
        if hasattr(policy, "reset"):
            policy.reset()
    obs, infos = env.reset(seed=seed, options=options)
    chi_hat = base.scenario.chi_hat_FL_array
    beta_hat = chi_hat / np.linalg.norm(chi_hat, axis=1, keepdims=True)
    layouts = {a: base.observation_layout(a) for a in agents[1:]}
    rec: dict[str, list] = {k: [] for k in ("t", "pos", "form", "bear", "lead", "vel", "speed", "conn", "rew",
                                             "ct", "cpu", "act", "active")}
    stats: dict[str, list[dict]] = {a: [] for a in agents}
    nan_info = {"formation_error": np.nan, "velocity_error": np.nan, "speed": np.nan, "connected": False}
    in_team = dict.fromkeys(agents, True)

    def record(obs, infos) -> None:
        for a in agents[1:]:  # a failed follower leaves the team (and then the dicts)
            in_team[a] = in_team[a] and a in infos and str(infos[a]["termination_reason"]) != "failed"
        infos = {a: (infos[a] if in_team[a] else nan_info) for a in agents}
        rec["active"].append([in_team[a] for a in agents[1:]])
        positions = base.positions()
        rec["t"].append(base.time)
        rec["pos"].append(positions)
        rec["form"].append([infos[a]["formation_error"] for a in agents[1:]])
        beta = np.array([layouts[a].get(obs[a], "beta_FL") if in_team[a] else np.full(3, np.nan)
                         for a in agents[1:]], dtype=np.float64)
        rec["bear"].append(np.linalg.norm(beta_hat - beta, axis=1))
        states = base.true_states()
        rot_L = rotation_matrix(states[0, 6:10])
        chi_LF = (positions[1:] - positions[0]) @ rot_L  # R_L^T (x_F - x_L), row-wise
        seen = np.array([infos[a]["connected"] for a in agents[1:]], dtype=bool)  # N_L of eq. 9a
        rec["lead"].append(np.linalg.norm(np.sum((-chi_hat - chi_LF)[seen], axis=0)))
        rec["vel"].append([infos[a]["velocity_error"] for a in agents])
        rec["speed"].append([infos[a]["speed"] for a in agents])
        rec["conn"].append([infos[a]["connected"] for a in agents[1:]])

    record(obs, infos)
    reason = ""
    hover = np.zeros(4, dtype=np.float32)
    while base.agents:
        actions, times, cpu = {}, [], []
        for agent in agents:
            if agent not in base.agents:  # failed: no policy call, no action
                times.append(np.nan)
                cpu.append(np.nan)
                continue
            start, start_cpu = time.perf_counter(), time.process_time()
            actions[agent] = policies[agent](obs[agent])
            times.append(time.perf_counter() - start)
            cpu.append(time.process_time() - start_cpu)
            last = getattr(policies[agent], "last_stats", None)
            if last:
                stats[agent].append(dict(last))
        obs, rewards, terms, truncs, infos = env.step(actions)
        rec["rew"].append([rewards.get(a, 0.0) for a in agents])
        rec["ct"].append(times)
        rec["cpu"].append(cpu)
        rec["act"].append([actions.get(a, hover) for a in agents])
        record(obs, infos)
        reason = termination_name(infos[agents[0]]["termination_reason"])
        if progress is not None:
            progress(1)
    positions = np.array(rec["pos"])
    return Trajectory(
        agents=agents,
        t=np.array(rec["t"]),
        positions=positions,
        slots=positions[:, :1] - chi_hat[None],
        formation_error=np.array(rec["form"]),
        bearing_error=np.array(rec["bear"]),
        leader_error=np.array(rec["lead"]),
        velocity_error=np.array(rec["vel"]),
        speed=np.array(rec["speed"]),
        connected=np.array(rec["conn"], dtype=bool),
        rewards=np.array(rec["rew"]).reshape(-1, len(agents)),
        compute_time=np.array(rec["ct"]).reshape(-1, len(agents)),
        actions=np.array(rec["act"], dtype=np.float32).reshape(-1, len(agents), 4),
        termination_reason=reason,
        stats=stats,
        active=np.array(rec["active"], dtype=bool),
        cpu_time=np.array(rec["cpu"]).reshape(-1, len(agents)),
    )
