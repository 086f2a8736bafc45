"""``formation-env bench nmpc --sweep``: the region of attraction of the NMPC reference.

A *case* is a scenario (``paper-2`` or ``paper-5``) and a perturbation of its seeded nominal start
(``env.reset(seed=0)``, then ``env.true_states()``): attitude (yaw, pitch, roll), an added initial velocity, or a
displacement of a follower from its slot, for the leader or follower F1, one factor at a time at a few levels,
plus a few combined cases. Each case is flown in closed loop (``make_policies(env, solver=...)``, the env's
``initial_states`` reset option, reset seed 0, so sensor noise draws are identical across solvers) for
``max_time`` seconds (20 s) with each solver.

Success: the episode does not terminate (flip, collision, non-finite state) and every follower's formation error
(``info["formation_error"]`` = ||chi_hat_FL - chi_FL||, eq. 7) is below ``FORMATION_THRESHOLD`` (5 cm) at the end of
the flown window; the *time to formation* is the first time from which every follower stays below 5 cm to the end
of that window. Also reported per case and solver: the termination reason, the final max formation error, the max
tilt over the episode and the agents (angle between body z and inertial z, ``arccos R(q)[2, 2]`` from the true
states), the number of agent-steps whose ``last_stats["status"]`` is not a success status (``OK_STATUSES``) and
the fallback count, the per-role solve-time p50 / p99 / max (``last_stats["solve_time"]``), and a summary of any
other ``last_stats`` key the solver reports (e.g. an escalation rung), without depending on it.

Early stop (``EarlyStop``, on by default, stated in the table header): an episode that is in formation may stop
before ``max_time`` once, at ``t >= min_time``, every follower has been below 5 cm for ``hold`` seconds
continuously, every agent's tilt stayed below ``max_tilt_deg`` over that hold window, and no agent reported a
non-success status or a fallback over it. These conditions make a later departure unlikely but cannot exclude it:
a flip after the stop is not observed. ``early_stop=None`` (``--no-early-stop``) flies the full window.

Episodes run the env's public step loop here rather than ``baselines.rollout.run_episode`` so that they can stop
early and record the true attitude at every step; policies are reset before each episode as ``run_episode`` does.
"""

from __future__ import annotations

import csv
import math
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

import formation_env
from baselines.rollout import FORMATION_THRESHOLD  # success threshold on every follower's error (5 cm)
from formation_env.dynamics import QUAT, VEL, quat_multiply, rotation_matrix
from formation_env.scenarios import make_scenario
from formation_env.termination import termination_name

OK_STATUSES = ("ok",)
"""``last_stats["status"]`` values counted as a good step (``solver.OcpSolver``: a plan that passed its check)."""

KNOWN_STAT_KEYS = {"solve_time", "status", "fallback", "iterations", "cost", "fallbacks", "hover_fallbacks", "slow",
                   "solver", "detail", "degraded", "degraded_steps", "escalations", "fallbacks_total", "cost_shift",
                   "merit", "alpha", "ratio", "step_inf", "soft_qps"}
"""``last_stats`` keys reported in their own columns (or ignored: running counters, the cost); any other key is
summarised generically in the ``extra`` column."""

SCENARIOS = ("paper-2", "paper-5")


# ---------------------------------------------------------------------------------------------- attitude helpers


def quat_from_ypr(yaw_deg: float, pitch_deg: float = 0.0, roll_deg: float = 0.0) -> np.ndarray:
    """Unit quaternion ``(qx, qy, qz, qw)`` (scalar last, the env's convention, ``formation_env.dynamics``) of the
    body-to-inertial rotation ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (intrinsic z-y'-x'' angles) [deg]."""
    half = np.radians([yaw_deg, pitch_deg, roll_deg]) / 2.0
    cy, cp, cr = np.cos(half)
    sy, sp, sr = np.sin(half)
    q = np.array([
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    ])
    return q / np.linalg.norm(q)


def yaw_pitch_roll_deg(q: np.ndarray) -> tuple[float, float, float]:
    """Inverse of ``quat_from_ypr`` (from ``rotation_matrix``): (yaw, pitch, roll) [deg]."""
    rot = rotation_matrix(np.asarray(q, dtype=np.float64))
    yaw = math.degrees(math.atan2(rot[1, 0], rot[0, 0]))
    pitch = math.degrees(math.asin(float(np.clip(-rot[2, 0], -1.0, 1.0))))
    roll = math.degrees(math.atan2(rot[2, 1], rot[2, 2]))
    return yaw, pitch, roll


def tilt_deg(states: np.ndarray) -> np.ndarray:
    """Tilt of each agent [deg]: the angle between its body z axis and inertial z, ``arccos R(q)[2, 2]``."""
    rot = rotation_matrix(np.asarray(states, dtype=np.float64)[..., QUAT])
    return np.degrees(np.arccos(np.clip(rot[..., 2, 2], -1.0, 1.0)))


# ---------------------------------------------------------------------------------------------- cases


@dataclass(frozen=True)
class AgentPerturbation:
    """A perturbation of one agent's nominal start.

    Attributes:
        agent: 0 = the leader, i = follower F_i.
        yaw_deg, pitch_deg, roll_deg: attitude applied on top of the nominal (level) attitude, ``quat_from_ypr``
            [deg].
        velocity: added initial velocity in the inertial frame [m/s].
        displacement_r: displacement from the follower's slot ``x_L - chi_hat_FL`` as a multiple of the
            scenario's sensing radius r (0 = keep the seeded start position). Followers only.
        direction: direction of that displacement: ``"+x"``, ``"-x"``, ``"+y"``, ``"-y"``, ``"+z"``, ``"-z"``
            (inertial axes), ``"out"`` (away from the leader), or ``"in+x"``, ``"in+z"``, ``"in-z"`` (the unit
            vector of ``-s + e`` with ``s`` the unit vector from the leader to the slot and ``e`` that axis: toward
            the leader and sideways, which keeps a 0.8 r displacement inside r of a 1 m slot).
    """

    agent: int
    yaw_deg: float = 0.0
    pitch_deg: float = 0.0
    roll_deg: float = 0.0
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    displacement_r: float = 0.0
    direction: str = "+x"

    def __post_init__(self) -> None:
        if self.agent < 0:
            raise ValueError(f"AgentPerturbation: agent must be >= 0 (0 = leader), got {self.agent}")
        if self.displacement_r and self.agent == 0:
            raise ValueError("AgentPerturbation: displacement_r is measured from a follower's slot; not for agent 0")
        if self.direction not in _AXES and self.direction not in ("out", "in+x", "in+z", "in-z"):
            raise ValueError(f"AgentPerturbation: unknown direction {self.direction!r}")


_AXES = {"+x": (1, 0, 0), "-x": (-1, 0, 0), "+y": (0, 1, 0), "-y": (0, -1, 0), "+z": (0, 0, 1), "-z": (0, 0, -1)}


def _direction(name: str, slot_from_leader: np.ndarray) -> np.ndarray:
    s = slot_from_leader / np.linalg.norm(slot_from_leader)
    if name == "out":
        return s
    if name.startswith("in"):
        d = -s + np.asarray(_AXES[name[2:]], dtype=float)
        return d / np.linalg.norm(d)
    return np.asarray(_AXES[name], dtype=float)


@dataclass(frozen=True)
class SweepCase:
    """One perturbed start: ``name`` (short label), ``scenario`` (built-in name), ``family`` (which factor),
    ``perturbations`` (one per perturbed agent)."""

    name: str
    scenario: str
    family: str
    perturbations: tuple[AgentPerturbation, ...]

    def initial_states(self, nominal: np.ndarray, scenario) -> np.ndarray:
        """The perturbed start (M + 1, 13) built from the nominal start ``nominal`` of ``scenario``."""
        states = np.array(nominal, dtype=np.float64)
        m = scenario.n_followers
        chi_hat = scenario.chi_hat_FL_array
        for p in self.perturbations:
            if p.agent > m:
                raise ValueError(f"case {self.name!r}: agent {p.agent} but {scenario.name} has {m} followers")
            row = states[p.agent]
            if p.displacement_r:
                slot_rel = -chi_hat[p.agent - 1]  # slot relative to the leader (R_hat = I, eq. 7)
                offset = p.displacement_r * scenario.sensing_radius * _direction(p.direction, slot_rel)
                row[0:3] = states[0, 0:3] + slot_rel + offset
            row[VEL] = row[VEL] + np.asarray(p.velocity, dtype=float)
            q = quat_multiply(quat_from_ypr(p.yaw_deg, p.pitch_deg, p.roll_deg), row[QUAT])
            row[QUAT] = q / np.linalg.norm(q)
        return states


def start_geometry(states: np.ndarray, scenario) -> dict:
    """Whether a start keeps every follower inside the sensing radius r of the leader, and its min pair distance."""
    pos = states[:, 0:3]
    reach = np.linalg.norm(pos[1:] - pos[0], axis=1)
    diff = pos[:, None, :] - pos[None, :, :]
    dist = np.linalg.norm(diff, axis=-1) + np.diag(np.full(len(pos), np.inf))
    return {"inside_r": bool(reach.max() <= scenario.sensing_radius), "max_reach": float(reach.max()),
            "min_pair": float(dist.min())}


def _one(scenario: str, name: str, family: str, *perts: AgentPerturbation) -> SweepCase:
    return SweepCase(name, scenario, family, tuple(perts))


def quick_cases(scenarios: Sequence[str] = ("paper-2",)) -> list[SweepCase]:
    """The six starts of ``--quick``, by default on paper-2."""
    cases = []
    for s in scenarios:
        cases += [
            _one(s, "F1 yaw 20", "quick", AgentPerturbation(1, yaw_deg=20)),
            _one(s, "L yaw 40", "quick", AgentPerturbation(0, yaw_deg=40)),
            _one(s, "L yaw 60, F1 -30, F2 +45", "quick", AgentPerturbation(0, yaw_deg=60),
                 AgentPerturbation(1, yaw_deg=-30), AgentPerturbation(2, yaw_deg=45)),
            _one(s, "L roll 10", "quick", AgentPerturbation(0, roll_deg=10)),
            _one(s, "F1 roll 10", "quick", AgentPerturbation(1, roll_deg=10)),
            _one(s, "L vel +x 0.5", "quick", AgentPerturbation(0, velocity=(0.5, 0, 0))),
        ]
    return cases


def full_cases(scenarios: Sequence[str] = SCENARIOS) -> list[SweepCase]:
    """The full grid (one factor at a time, a few levels each, plus combined cases) on each scenario."""
    cases = []
    for s in scenarios:
        cases.append(_one(s, "nominal", "nominal"))
        cases += [_one(s, f"F1 yaw {a}", "F yaw", AgentPerturbation(1, yaw_deg=a)) for a in (45, 90, 135, 180)]
        cases += [_one(s, f"F1 roll {a}", "F roll/pitch", AgentPerturbation(1, roll_deg=a)) for a in (10, 20, 30)]
        cases.append(_one(s, "F1 pitch 30", "F roll/pitch", AgentPerturbation(1, pitch_deg=30)))
        for axis in ("+x", "-x", "+y", "+z", "-z"):
            vel = 0.5 * np.asarray(_AXES[axis], dtype=float)
            cases.append(_one(s, f"F1 vel {axis} 0.5", "F velocity", AgentPerturbation(1, velocity=tuple(vel))))
        for direction in ("in+x", "in+z", "in-z", "+x"):
            cases.append(_one(s, f"F1 disp 0.8r {direction}", "F displacement",
                              AgentPerturbation(1, displacement_r=0.8, direction=direction)))
        cases += [_one(s, f"L yaw {a}", "L yaw", AgentPerturbation(0, yaw_deg=a)) for a in (30, 60, 90)]
        cases += [_one(s, f"L roll {a}", "L roll", AgentPerturbation(0, roll_deg=a)) for a in (10, 20)]
        for axis in ("+x", "+y"):
            vel = 0.5 * np.asarray(_AXES[axis], dtype=float)
            cases.append(_one(s, f"L vel {axis} 0.5", "L velocity", AgentPerturbation(0, velocity=tuple(vel))))
        cases += [
            _one(s, "L yaw 60, F1 -30, F2 +45", "combined", AgentPerturbation(0, yaw_deg=60),
                 AgentPerturbation(1, yaw_deg=-30), AgentPerturbation(2, yaw_deg=45)),
            _one(s, "L roll 10, F1 yaw 90", "combined", AgentPerturbation(0, roll_deg=10),
                 AgentPerturbation(1, yaw_deg=90)),
            _one(s, "F1 roll 20 + vel +x 0.5", "combined", AgentPerturbation(1, roll_deg=20, velocity=(0.5, 0, 0))),
        ]
    return cases


# ---------------------------------------------------------------------------------------------- flying a case


@dataclass(frozen=True)
class EarlyStop:
    """Stop an episode that is in formation before ``max_time`` (see the module docstring).

    Attributes:
        hold: every follower below the threshold for this long, continuously [s].
        min_time: never stop before this time [s].
        max_tilt_deg: every agent's tilt below this over the hold window [deg].
    """

    hold: float = 2.0
    min_time: float = 8.0
    max_tilt_deg: float = 5.0

    def describe(self) -> str:
        return (f"early stop: at t >= {self.min_time:g} s once every follower has been < 5 cm for {self.hold:g} s "
                f"with tilt < {self.max_tilt_deg:g} deg and only good steps (a flip after the stop is not seen)")


@dataclass
class CaseResult:
    """The outcome of one case with one solver (one CSV row; arrays of solve times kept for the aggregate)."""

    scenario: str
    case: str
    family: str
    solver: str
    success: bool
    termination: str
    t_end: float
    early_stopped: bool
    time_to_formation: float
    final_max_error_cm: float
    max_tilt_deg: float
    steps: int
    not_ok_steps: int
    fallbacks: int
    not_ok_statuses: str
    leader_p50_ms: float
    leader_p99_ms: float
    leader_max_ms: float
    follower_p50_ms: float
    follower_p99_ms: float
    follower_max_ms: float
    max_iterations: int
    extra: str
    inside_r: bool
    wall_s: float
    leader_times_ms: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    follower_times_ms: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)


CSV_FIELDS = [f.name for f in fields(CaseResult) if not f.name.endswith("_times_ms")]


def percentiles_ms(times_ms: np.ndarray) -> tuple[float, float, float]:
    """(p50, p99, max) of solve times [ms]; NaN when there are none."""
    if times_ms.size == 0:
        return float("nan"), float("nan"), float("nan")
    return float(np.percentile(times_ms, 50)), float(np.percentile(times_ms, 99)), float(times_ms.max())


def _extra_summary(stats: list[dict]) -> str:
    """Any ``last_stats`` key outside ``KNOWN_STAT_KEYS``: value counts for labels, the max for numbers."""
    values: dict[str, list] = {}
    for s in stats:
        for key, value in s.items():
            if key not in KNOWN_STAT_KEYS:
                values.setdefault(key, []).append(value)
    parts = []
    for key in sorted(values):
        vals = values[key]
        if all(isinstance(v, (int, float, np.number)) and not isinstance(v, bool) for v in vals):
            parts.append(f"{key} max {max(float(v) for v in vals):g}")
        else:
            counts = Counter(str(v) for v in vals)
            parts.append(f"{key} " + "/".join(f"{k}:{n}" for k, n in counts.most_common(4)))
    return "; ".join(parts)


def _good(stat: dict) -> bool:
    return str(stat.get("status", "ok")) in OK_STATUSES and not stat.get("fallback", False)


@dataclass
class _Flight:
    """What one closed-loop episode recorded: per-step follower errors [m] and agent tilts [deg] (row 0 = reset),
    the per-agent ``last_stats``, the termination reason, whether it stopped early, and its wall time [s]."""

    errors: np.ndarray
    tilts: np.ndarray
    stats: dict[str, list[dict]]
    reason: str
    stopped: bool
    wall_s: float


def _fly(env, policies: dict, states0: np.ndarray, steps_max: int, early_stop: EarlyStop | None,
         seed: int = 0) -> _Flight:
    base = getattr(env, "unwrapped", env)
    agents = list(base.possible_agents)
    delta = base.scenario.delta
    hold_steps = 0 if early_stop is None else int(round(early_stop.hold / delta))
    for policy in policies.values():
        if hasattr(policy, "reset"):
            policy.reset()
    t0 = time.perf_counter()
    obs, infos = env.reset(seed=seed, options={"initial_states": states0})
    errors = [[infos[a]["formation_error"] for a in agents[1:]]]
    tilts = [tilt_deg(base.true_states())]
    good = [True]  # per step: every agent's status good (row 0 = reset)
    stats: dict[str, list[dict]] = {a: [] for a in agents}
    reason, stopped = "", False
    for k in range(1, steps_max + 1):
        actions, step_good = {}, True
        for agent in agents:
            actions[agent] = policies[agent](obs[agent])
            last = getattr(policies[agent], "last_stats", None)
            if last:
                stats[agent].append(dict(last))
                step_good &= _good(last)
        obs, _, _, _, infos = env.step(actions)
        errors.append([infos[a]["formation_error"] for a in agents[1:]])
        tilts.append(tilt_deg(base.true_states()))
        good.append(step_good)
        reason = termination_name(infos[agents[0]]["termination_reason"])  # "" while flying
        if reason or not base.agents:
            break
        if early_stop is not None and k * delta >= early_stop.min_time and k >= hold_steps:
            window = slice(k - hold_steps, k + 1)
            if (np.max(errors[window]) < FORMATION_THRESHOLD and np.max(tilts[window]) < early_stop.max_tilt_deg
                    and all(good[window])):
                stopped = k < steps_max
                break
    return _Flight(np.asarray(errors, dtype=float), np.asarray(tilts, dtype=float), stats, reason, stopped,
                   time.perf_counter() - t0)


def _time_to_formation(flight: _Flight, delta: float) -> float:
    """First time [s] from which every follower stays below the threshold to the end; inf if not at the end."""
    inside = (flight.errors < FORMATION_THRESHOLD).all(axis=1)
    if flight.reason or not inside[-1]:
        return float("inf")
    outside = np.flatnonzero(~inside)
    return delta * float(0 if outside.size == 0 else outside[-1] + 1)


def fly_case(case: SweepCase, solver: str, env, policies: dict, nominal: np.ndarray, max_time: float = 20.0,
             early_stop: EarlyStop | None = EarlyStop(), seed: int = 0) -> CaseResult:
    """Fly one case in closed loop on ``env`` (built with ``max_cycles > max_time / delta``) and judge it."""
    base = getattr(env, "unwrapped", env)
    scenario = base.scenario
    agents = list(base.possible_agents)
    states0 = case.initial_states(nominal, scenario)
    flight = _fly(env, policies, states0, int(round(max_time / scenario.delta)), early_stop, seed)
    ttf = _time_to_formation(flight, scenario.delta)
    all_stats = [s for a in agents for s in flight.stats[a]]
    lead_ms = 1e3 * np.array([s["solve_time"] for s in flight.stats[agents[0]] if "solve_time" in s])
    fol_ms = 1e3 * np.array([s["solve_time"] for a in agents[1:] for s in flight.stats[a] if "solve_time" in s])
    bad = Counter(str(s.get("status", "?")) for s in all_stats if str(s.get("status", "ok")) not in OK_STATUSES)
    lp, fp = percentiles_ms(lead_ms), percentiles_ms(fol_ms)
    steps = len(flight.errors) - 1
    return CaseResult(
        scenario=scenario.name, case=case.name, family=case.family, solver=solver,
        success=(not flight.reason) and math.isfinite(ttf), termination=flight.reason or "none",
        t_end=steps * scenario.delta, early_stopped=flight.stopped, time_to_formation=ttf,
        final_max_error_cm=100.0 * float(flight.errors[-1].max()), max_tilt_deg=float(flight.tilts.max()),
        steps=steps, not_ok_steps=sum(bad.values()), fallbacks=sum(bool(s.get("fallback")) for s in all_stats),
        not_ok_statuses="/".join(f"{status[:40]}:{n}" for status, n in bad.most_common(3)),
        leader_p50_ms=lp[0], leader_p99_ms=lp[1], leader_max_ms=lp[2],
        follower_p50_ms=fp[0], follower_p99_ms=fp[1], follower_max_ms=fp[2],
        max_iterations=max((int(s.get("iterations", 0)) for s in all_stats), default=0),
        extra=_extra_summary(all_stats), inside_r=start_geometry(states0, scenario)["inside_r"],
        wall_s=flight.wall_s, leader_times_ms=lead_ms, follower_times_ms=fol_ms,
    )


# ---------------------------------------------------------------------------------------------- the sweep


@dataclass
class SweepReport:
    """All results of a sweep, the settings it ran with, per-solver build and wall times [s], the number of
    (case, solver) runs planned, and whether the sweep was interrupted (Ctrl-C) before all of them ran."""

    results: list[CaseResult]
    solvers: tuple[str, ...]
    max_time: float
    early_stop: EarlyStop | None
    build_s: dict[str, float]
    wall_s: dict[str, float]
    planned: int = 0
    interrupted: bool = False


def run_sweep(cases: Sequence[SweepCase], solvers: Sequence[str] = ("fast", "ipopt"), max_time: float = 20.0,
              early_stop: EarlyStop | None = EarlyStop(), csv_path: str | Path | None = None,
              echo: Callable[[str], None] | None = None, env_options: dict | None = None,
              seed: int = 0) -> SweepReport:
    """Fly every case with every solver; CSV rows (``CSV_FIELDS``) are written and flushed as cases finish.

    ``seed``: the nominal start every case perturbs is ``env.reset(seed=seed)``'s, and the episodes reset with it
    (0, the default, is the sweep of docs/nmpc.md; another seed gives another displaced start of the followers).

    An interrupt (Ctrl-C) ends the sweep early: the report then holds the runs finished so far and says so
    (``interrupted``), and the CSV keeps their rows."""
    from baselines.nmpc import SolverOptions, make_policies
    from baselines.nmpc.policies import SOLVER_ALIASES

    solvers = tuple(solvers)
    results: list[CaseResult] = []
    interrupted = False
    build_s = dict.fromkeys(solvers, 0.0)
    wall_s = dict.fromkeys(solvers, 0.0)
    writer = handle = None
    if csv_path is not None:
        handle = open(csv_path, "w", newline="")  # noqa: SIM115 - kept open while the sweep runs
        writer = csv.DictWriter(handle, fieldnames=CSV_FIELDS)
        writer.writeheader()
    try:
        for scenario in dict.fromkeys(c.scenario for c in cases):
            flights = {}
            for solver in solvers:
                delta = make_scenario(scenario).delta
                env = formation_env.parallel_env(scenario, max_cycles=int(round(max_time / delta)) + 1,
                                                 **(env_options or {}))
                t0 = time.perf_counter()
                # never a real-time budget: the sweep measures the region of attraction of the converged ladder,
                # which must not depend on the machine's speed (SolverOptions.budget)
                policies = make_policies(env, options=SolverOptions(solver=SOLVER_ALIASES[solver], budget=None))
                build_s[solver] += time.perf_counter() - t0
                env.reset(seed=seed)
                flights[solver] = (env, policies, env.unwrapped.true_states())
            for case in (c for c in cases if c.scenario == scenario):
                for solver in solvers:
                    env, policies, nominal = flights[solver]
                    result = fly_case(case, solver, env, policies, nominal, max_time, early_stop, seed)
                    wall_s[solver] += result.wall_s
                    results.append(result)
                    if writer is not None:
                        writer.writerow({k: getattr(result, k) for k in CSV_FIELDS})
                        handle.flush()
                    if echo:
                        echo(f"  {scenario} {case.name:28s} {solver:6s} {_cell(result):34s} ({result.wall_s:.1f} s)")
    except KeyboardInterrupt:
        interrupted = True
        if echo:
            echo(f"  interrupted after {len(results)} of {len(cases) * len(solvers)} runs")
    finally:
        if handle is not None:
            handle.close()
    return SweepReport(results, solvers, max_time, early_stop, build_s, wall_s, len(cases) * len(solvers),
                       interrupted)


def _cell(r: CaseResult) -> str:
    if r.success:
        return f"yes {r.time_to_formation:5.2f} s {r.max_tilt_deg:5.1f} deg"
    if r.termination != "none":
        return f"NO {r.termination} {r.t_end:.2f} s {r.max_tilt_deg:5.1f} deg"
    return f"NO err {r.final_max_error_cm:.1f} cm {r.max_tilt_deg:5.1f} deg"


def format_report(report: SweepReport) -> str:
    """The summary table (cases x solvers), the per-(case, solver) details and the aggregate."""
    res, solvers = report.results, report.solvers
    by = {(r.scenario, r.case, r.solver): r for r in res}
    keys = list(dict.fromkeys((r.scenario, r.case) for r in res))
    stop = report.early_stop.describe() if report.early_stop else "no early stop: every episode flies the full window"
    lines = [f"NMPC region-of-attraction sweep: {len(keys)} cases x solvers {', '.join(solvers)}; "
             f"success = no termination and every follower < {100 * FORMATION_THRESHOLD:g} cm at the end "
             f"(by t = {report.max_time:g} s)",
             stop,
             "cell: yes <time to formation> <max tilt> | NO <termination reason or final error> <max tilt>; "
             "'!r' = the start leaves the sensing radius r", ""]
    if report.interrupted:
        lines.insert(0, f"INTERRUPTED: only {len(res)} of {report.planned} (case, solver) runs finished; "
                        "the tables below are partial")
    head = f"{'scenario':8s} {'case':28s} " + " ".join(f"{s:34s}" for s in solvers)
    lines += [head, "-" * len(head)]
    for sc, case in keys:
        cells = [_cell(by[sc, case, s]) if (sc, case, s) in by else "-" for s in solvers]
        flag = "" if all(by[sc, case, s].inside_r for s in solvers if (sc, case, s) in by) else " !r"
        lines.append(f"{sc:8s} {(case + flag):28s} " + " ".join(f"{c:34s}" for c in cells))
    lines += ["", "details: solve time [ms] p50/p99/max per role; !ok = agent-steps with a status not in "
              f"{OK_STATUSES}; fb = fallbacks",
              f"{'scenario':8s} {'case':28s} {'solver':6s} {'ok':3s} {'term':9s} {'t_end':>6s} {'ttf':>6s} "
              f"{'err cm':>7s} {'tilt':>6s} {'!ok':>4s} {'fb':>4s} {'it':>3s} {'leader p50/p99/max':>20s} "
              f"{'follower p50/p99/max':>21s}  statuses / extra"]
    for r in res:
        lead = f"{r.leader_p50_ms:.2f}/{r.leader_p99_ms:.2f}/{r.leader_max_ms:.1f}"
        fol = f"{r.follower_p50_ms:.2f}/{r.follower_p99_ms:.2f}/{r.follower_max_ms:.1f}"
        note = "; ".join(x for x in (r.not_ok_statuses, r.extra) if x)
        lines.append(f"{r.scenario:8s} {r.case:28s} {r.solver:6s} {'yes' if r.success else 'NO':3s} "
                     f"{r.termination:9s} {r.t_end:6.2f} {r.time_to_formation:6.2f} {r.final_max_error_cm:7.2f} "
                     f"{r.max_tilt_deg:6.1f} {r.not_ok_steps:4d} {r.fallbacks:4d} {r.max_iterations:3d} "
                     f"{lead:>20s} {fol:>21s}  {note}")
    lines.append("")
    lines += aggregate_lines(report)
    return "\n".join(lines)


def aggregate_lines(report: SweepReport) -> list[str]:
    res, solvers = report.results, report.solvers
    lines = []
    for s in solvers:
        mine = [r for r in res if r.solver == s]
        ok = sum(r.success for r in mine)
        lp = percentiles_ms(np.concatenate([r.leader_times_ms for r in mine] or [np.zeros(0)]))
        fp = percentiles_ms(np.concatenate([r.follower_times_ms for r in mine] or [np.zeros(0)]))
        lines.append(f"{s:6s}: succeeds on {ok} of {len(mine)} cases; solve time over the sweep [ms] p50/p99/max: "
                     f"leader {lp[0]:.3f}/{lp[1]:.3f}/{lp[2]:.2f}, follower {fp[0]:.3f}/{fp[1]:.3f}/{fp[2]:.2f}; "
                     f"build {report.build_s[s]:.1f} s, flying {report.wall_s[s]:.0f} s")
    if "fast" in solvers and "ipopt" in solvers:
        by = {(r.scenario, r.case, r.solver): r for r in res}
        keys = list(dict.fromkeys((r.scenario, r.case) for r in res))
        keys = [k for k in keys if (*k, "fast") in by and (*k, "ipopt") in by]  # both ran (an interrupt may cut)
        ref = [k for k in keys if by[(*k, "ipopt")].success]
        both = [k for k in ref if by[(*k, "fast")].success]
        extra = [k for k in keys if by[(*k, "fast")].success and not by[(*k, "ipopt")].success]
        lines.append(f"fast succeeds on {len(both)} of the {len(ref)} cases where IPOPT does"
                     + (f"; and on {len(extra)} where IPOPT does not" if extra else ""))
        missed = [f"{sc} {c}" for sc, c in ref if (sc, c) not in both]
        if missed:
            lines.append("  fast fails where IPOPT succeeds: " + "; ".join(missed))
    return lines
