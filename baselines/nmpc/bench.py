"""``formation-env bench nmpc``: closed-loop solve times of the fast NMPC against plain CasADi + IPOPT.

Everything runs in one process, in closed loop on the env (warm-started, as in use), so the ratios are
comparable even on a noisy machine:

1. paper-2 for ``steps`` control steps with ``solver="fast"`` (SQP-RTI on generated C + DAQP) and with
   ``solver="ipopt"`` (the same OCP, CasADi + IPOPT, default tolerances, warm start from the shifted solution):
   per-solve wall time of the solver (p50, p99, max; ``last_stats["solve_time"]``) and of the whole policy call
   (observation to action) for the leader and the pooled followers, the solver-time ratio, and the closed-loop
   cost (sum over the episode and agents of the env's stage costs);
2. the leader's scaling with the number of followers M = 1, 2, 5, 10, 20, 50 (followers on a
   ring, ``ring_scenario``), fast solver: per-solve p50 / p99 / max, the followers' p50, the steps flown, and the
   build time of the policies (code generation and C compilation of the leader's problem, which grows with M;
   "cached" when the compiled library was already on disk). An M whose build fails is reported as failed, never
   dropped;
3. ``nmpc-of`` against ``nmpc``: paper-2, fast solver, the two alternated episode by episode (``OF_REPEATS``
   each, same seed): the per-step compute of the paper NMPC (``solve_time``) against the offset-free NMPC's solve
   plus disturbance EKF (``solve_time + estimator_time``), p50 / p99 / max per role, and the ratio of the medians.
"""

from __future__ import annotations

import time

import numpy as np

import formation_env
from baselines.nmpc.policies import make_policies
from baselines.rollout import run_episode

TARGETS_MS = {"follower": 1.5, "leader-2": 2.0, "leader-5": 3.0}
SCALING_M = (1, 2, 5, 10, 20, 50)


def _times(traj, agents) -> np.ndarray:
    return 1e3 * np.array([s["solve_time"] for a in agents for s in traj.stats.get(a, []) if "solve_time" in s])


def _call_times(traj, cols) -> np.ndarray:
    """Wall time of the whole policy call (observation parsing + solve + action conversion) [ms]."""
    return 1e3 * np.asarray(traj.compute_time)[:, cols].ravel()


def _fallbacks(traj, agents) -> int:
    return sum(bool(s.get("fallback")) for a in agents for s in traj.stats.get(a, []))


def _stat(ms: np.ndarray) -> str:
    """p50 p99 max of solve times [ms]."""
    if ms.size == 0:
        return f"{'n/a':>7s} {'n/a':>7s} {'n/a':>7s}"
    return f"{np.percentile(ms, 50):7.3f} {np.percentile(ms, 99):7.3f} {ms.max():7.2f}"


RING_SPACING = 0.8
"""Arc length between neighbours on the scaling ring [m] (the ring radius grows beyond 1 m for M > 7)."""


def ring_scenario(m: int):
    """M followers on a ring around the leader (leader's scaling benchmark): radius max(1 m, M 0.8 m / 2 pi), so
    neighbours stay 0.8 m apart; sensing radius 1.5 x the ring radius; starts displaced by at most 0.1 m."""
    from formation_env.scenarios import DisplacedStart, custom_scenario

    radius = max(1.0, m * RING_SPACING / (2 * np.pi))
    ang = 2 * np.pi * np.arange(m) / m + np.pi / 2
    chi = (radius * np.stack([np.cos(ang), np.sin(ang), np.zeros(m)], axis=1)).round(6)
    return custom_scenario(f"ring-{m}", [tuple(c) for c in chi], sensing_radius=1.5 * radius,
                           initial_conditions=DisplacedStart(max_displacement=0.1))


def _episode(scenario, solver: str, steps: int, seed: int, env_options: dict, policy_kwargs: dict):
    env = formation_env.parallel_env(scenario, max_cycles=steps, **env_options)
    t0 = time.perf_counter()
    policies = make_policies(env, solver=solver, **policy_kwargs)
    build = time.perf_counter() - t0
    traj = run_episode(env, policies, seed=seed)
    return traj, build


def run_nmpc_bench(steps: int = 200, quick: bool = False, seed: int = 0, env_options: dict | None = None,
                   policy_kwargs: dict | None = None, ipopt: bool = True, scaling: tuple[int, ...] | None = None,
                   echo=None) -> str:
    """Run the benchmark and return its report (a plain-text table). ``quick``: 40 steps, M = 1, 2."""
    env_options = dict(env_options or {})
    policy_kwargs = dict(policy_kwargs or {})
    if quick:
        steps = min(steps, 40)
    scaling = scaling if scaling is not None else ((1, 2) if quick else SCALING_M)
    lines = [f"NMPC closed-loop benchmark: paper-2, {steps} steps (delta = 0.05 s), seed {seed}; "
             "per-solve wall time [ms]: p50 p99 max"]
    results = {}
    for solver in ("fast", "ipopt") if ipopt else ("fast",):
        traj, build = _episode("paper-2", solver, steps, seed, env_options, policy_kwargs)
        agents = traj.agents
        results[solver] = {
            "leader": _times(traj, agents[:1]), "follower": _times(traj, agents[1:]),
            "leader call": _call_times(traj, [0]), "follower call": _call_times(traj, list(range(1, len(agents)))),
            "cost": traj.closed_loop_cost, "build": build, "fallbacks": _fallbacks(traj, agents),
            "max_speed": float(np.max(traj.speed)), "final_err": float(np.asarray(traj.formation_error)[-1].max()),
        }
        if echo:
            echo(f"  {solver}: done")
    header = (f"{'solver':8s} {'role':9s} {'p50':>7s} {'p99':>7s} {'max':>7s}   "
              f"whole policy call: {'p50':>7s} {'p99':>7s} {'max':>7s}")
    lines += ["", header, "-" * len(header)]
    for solver, r in results.items():
        for role in ("leader", "follower"):
            lines.append(f"{solver:8s} {role:9s} {_stat(r[role])}                    {_stat(r[role + ' call'])}")
    lines.append("")
    for solver, r in results.items():
        lines.append(f"{solver:8s} closed-loop cost {r['cost']:10.3f}   fallbacks {r['fallbacks']:3d}   "
                     f"max speed {r['max_speed']:.4f} m/s   final max formation error {100 * r['final_err']:.2f} cm"
                     f"   build {r['build']:.1f} s")
    if "ipopt" in results:
        f, i = results["fast"], results["ipopt"]
        for role in ("leader", "follower"):
            ratio = np.median(i[role]) / np.median(f[role])
            lines.append(f"speed-up (median ipopt / median fast), {role}: {ratio:.1f}x")
        rel = (f["cost"] - i["cost"]) / abs(i["cost"])
        lines.append(f"closed-loop cost, fast relative to ipopt: {100 * rel:+.2f} %")
    lines += ["", *_offset_free_lines(steps, seed, env_options, echo)]
    lines += ["", *_scaling_lines(scaling, steps, seed, env_options, policy_kwargs, echo)]
    lines.append("")
    lines.append("targets [ms]: follower <= 1.5, leader-2 <= 2, leader-5 <= 3 (paper, ACADO on i7-8750H: 2.2, 4, 11)")
    return "\n".join(lines)


OF_REPEATS = 2
"""Episodes of each of nmpc and nmpc-of in the side-by-side row (alternated: nmpc, nmpc-of, nmpc, ...)."""


def _of_times(traj, agents) -> np.ndarray:
    """Per-step compute of the offset-free NMPC: solve plus EKF [ms]."""
    return 1e3 * np.array([s["solve_time"] + s.get("estimator_time", 0.0) for a in agents
                           for s in traj.stats.get(a, []) if "solve_time" in s])


def _offset_free_lines(steps, seed, env_options, echo) -> list[str]:
    """nmpc (solve) against nmpc-of (solve + EKF), alternated in this process (see the module docstring)."""
    from baselines.nmpc.offset_free import make_offset_free_policies

    times: dict[str, dict[str, list]] = {name: {"leader": [], "follower": [], "ekf": []}
                                         for name in ("nmpc", "nmpc-of")}
    for _ in range(OF_REPEATS):
        for name, factory in (("nmpc", make_policies), ("nmpc-of", make_offset_free_policies)):
            env = formation_env.parallel_env("paper-2", max_cycles=steps, **env_options)
            traj = run_episode(env, factory(env), seed=seed)
            timer = _times if name == "nmpc" else _of_times
            times[name]["leader"].append(timer(traj, traj.agents[:1]))
            times[name]["follower"].append(timer(traj, traj.agents[1:]))
            times[name]["ekf"].append(1e3 * np.array([s.get("estimator_time", np.nan) for a in traj.agents
                                                      for s in traj.stats.get(a, [])]))
            if echo:
                echo(f"  {name}: done")
    lines = [f"nmpc-of against nmpc (paper-2, fast, {steps} steps, {OF_REPEATS} alternated episodes each): per-step "
             "compute [ms], nmpc: solve, nmpc-of: solve + EKF",
             f"{'':8s} {'role':9s} {'p50':>7s} {'p99':>7s} {'max':>7s}"]
    for role in ("leader", "follower"):
        for name in ("nmpc", "nmpc-of"):
            lines.append(f"{name:8s} {role:9s} {_stat(np.concatenate(times[name][role]))}")
        ratio = np.median(np.concatenate(times["nmpc-of"][role])) / np.median(np.concatenate(times["nmpc"][role]))
        lines.append(f"ratio of the medians (nmpc-of / nmpc), {role}: {ratio:.2f}x")
    ekf = np.concatenate(times["nmpc-of"]["ekf"])
    lines.append(f"nmpc-of EKF alone: p50 {np.nanmedian(ekf):.3f} ms, max {np.nanmax(ekf):.3f} ms")
    return lines


def _scaling_lines(scaling, steps, seed, env_options, policy_kwargs, echo) -> list[str]:
    """The leader's solve time against the number of followers M (fast solver), with the build time per M."""
    lines = [f"leader scaling (fast, ring of M followers, {steps} steps): per-solve [ms], build = make_policies [s]",
             f"{'M':>3s} {'p50':>7s} {'p99':>7s} {'max':>7s}   {'fol p50':>7s} {'steps':>5s} {'build':>8s}  note",
             "-" * 72]
    ref = None
    for m in scaling:
        try:
            traj, build, info = _scaling_episode(m, steps, seed, env_options, policy_kwargs)
        except Exception as exc:  # a failed build or episode is reported, never dropped
            lines.append(f"{m:3d} {'FAILED':>7s}: {type(exc).__name__}: {str(exc)[:120]}")
            if echo:
                echo(f"  M={m}: FAILED ({exc})")
            continue
        lead, fol = _times(traj, traj.agents[:1]), _times(traj, traj.agents[1:])
        flown = traj.compute_time.shape[0]
        notes = [f"leader code {info.get('cached', '?')}"]
        if traj.termination_reason:
            notes.append(f"terminated: {traj.termination_reason}")
        if lead.size and ref is None:
            ref = (m, np.median(lead))
        elif lead.size:
            notes.append(f"p50 {np.median(lead) / ref[1]:.1f}x M={ref[0]}")
        fol_p50 = f"{np.median(fol):7.3f}" if fol.size else f"{'n/a':>7s}"
        lines.append(f"{m:3d} {_stat(lead)}   {fol_p50} {flown:5d} {build:8.1f}  {', '.join(notes)}")
        if echo:
            echo(f"  M={m}: done (build {build:.1f} s)")
    return lines


def _scaling_episode(m: int, steps: int, seed: int, env_options: dict, policy_kwargs: dict):
    env = formation_env.parallel_env(ring_scenario(m), max_cycles=steps, **env_options)
    t0 = time.perf_counter()
    policies = make_policies(env, solver="fast", **policy_kwargs)
    build = time.perf_counter() - t0
    info = dict(getattr(policies[env.possible_agents[0]], "build_info", {}) or {})
    return run_episode(env, policies, seed=seed), build, info
