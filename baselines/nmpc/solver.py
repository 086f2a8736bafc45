"""The receding-horizon runtime of one agent's NMPC: warm start, the escalation ladder, and honest statistics.

``OcpSolver(spec, options).solve(z0, p, P)`` returns the input u(k|k) to apply (always in U and finite) and fills
``last_stats``. Each control step climbs the ladder only as far as it must; every rung is counted:

1. ``rti``: one real-time iteration (a line-searched Gauss-Newton QP step, ``rti.CondensedRti``), used as is when
   the judge accepts it (a full step that the QP model predicted, inside the speed limit);
2. ``sqp``: more line-searched iterations, until converged or ``max_sqp_iterations``;
3. ``ipopt``: warm-started IPOPT (``ipopt.IpoptNlp``, built on first use), when the SQP did not converge;
4. ``shift``: the shifted previous plan, when no solver produced a plan (a failed QP and NLP, a non-finite
   input or result, an exception, a step over ``time_limit``);
5. ``hover``: the hover input, after N shifted steps or before any plan exists.

With ``solver="ipopt"`` the ladder is ipopt, shift, hover. ``status`` is ``"ok"`` only for a plan that passed its
rung's check (the judge or IPOPT's convergence). An SQP plan that neither converged nor was rescued by IPOPT, but
improved the merit over the shifted plan, is applied and reported ``"degraded (<reason>)"``; a fallback is
``"fallback_shift (<reason>)"`` or ``"fallback_hover (<reason>)"``. Solve times include every iteration of the call,
the first call's included (there are no untimed start-up iterations).

The real-time budget (``SolverOptions.budget``, in control periods of the process's CPU time; off by default, for
reproducibility; ``budget=1.0`` for one control period, both NMPCs) bounds a step: the SQP stops iterating at it,
IPOPT is started only while less than half of it is spent and stops itself after the other half (IPOPT's
``max_cpu_time``), so that a step stays within the budget plus at most one SQP iteration. CPU time, not wall time:
a budget in wall time binds whenever other processes share the cores, so the same seed flew differently on a loaded
machine; the process's CPU time is what the controller would get on a core of its own. It still varies with the CPU
and with what else runs (caches, two vCPUs on one physical core), so a closed loop in which the budget binds is not
reproducible bit for bit (the counts say where it bound); that is why it is off by default. Why a budget: under
a persistent model mismatch (an unmodelled 50 ms motor lag) the plant never follows the plan, the shifted plan starts
every step over the speed limit with a merit of 1e4-1e5 (the soft speed penalty), the first iteration is judged
untrusted, and the growing oscillation ends in 25 SQP iterations and IPOPT on step after step (about 200 ms per
step and agent). Every budget stop and every step over the budget is reported.
"""

from __future__ import annotations

import time

import numpy as np

from baselines.nmpc.ipopt import IpoptNlp
from baselines.nmpc.model import INPUT_DIM
from baselines.nmpc.ocp import OcpSpec, SolverOptions, _resolve_solver
from baselines.nmpc.rti import CondensedRti

RUNGS = ("rti", "sqp", "ipopt", "shift", "hover")
COUNTER_NAMES = ("solves", *RUNGS, "degraded", "slow", "fallbacks", "hover_fallbacks", "budget_stops", "over_budget")


def _zero_counters() -> dict[str, int]:
    return dict.fromkeys(COUNTER_NAMES, 0)


class OcpSolver:
    """Receding-horizon solver of an ``OcpSpec`` with warm start, the escalation ladder and statistics.

    Call ``solve(z0, p, P)`` once per control step (``P`` has shape ``(n_pk, N + 1)``).

    Attributes:
        last_stats: the last step's ``status``, ``rung``, ``fallback`` / ``degraded`` (bool), ``solve_time`` [s],
            ``iterations``, ``cost`` (predicted cost of the applied plan), ``cost_shift`` (merit of the shifted
            previous plan at this step's state), ``merit``, ``speed_excess`` [m/s], ``alpha``, ``step_inf``,
            ``ratio``, ``soft_qps`` (QPs that needed the speed slacks), the episode counts ``fallbacks``,
            ``hover_fallbacks``, ``slow``, ``degraded_steps``, ``escalations`` (IPOPT rungs) and the cumulative
            ``fallbacks_total``.
        counters: per-episode counts of every rung and outcome (reset by ``reset()``); ``counters_total``: the
            same over the solver's lifetime.
    """

    def __init__(self, spec: OcpSpec, options: SolverOptions | None = None):
        self.spec = spec
        self.options = options or SolverOptions()
        self.solver, self.compiled = _resolve_solver(self.options)
        self.N = spec.horizon
        self.nu = INPUT_DIM
        self.nU = self.N * self.nu
        self.speed_limit = spec.v_max * (1.0 - self.options.speed_margin)
        # the real-time budget [s] of one step (fast solver only: the IPOPT reference is never cut)
        budget = self.options.budget
        self.budget = None if budget is None or spec.delta is None or self.solver != "rti" else budget * spec.delta
        self.build_info: dict = {}
        t0 = time.perf_counter()
        self._rti: CondensedRti | None = None
        self._ipopt: IpoptNlp | None = None
        if self.solver == "rti":
            self._rti = CondensedRti(spec, self.options, self.speed_limit, self.compiled, self.build_info)
            self.compiled = self._rti.compiled
        else:
            self._ipopt = IpoptNlp(spec, self.options, self.speed_limit)
        self.formulation = "condensed" if self._rti is not None else "nlp"
        self.build_info["total_build_time"] = time.perf_counter() - t0
        self.counters_total = _zero_counters()
        self.reset()

    # ------------------------------------------------------------------------------------------------ state
    def reset(self) -> None:
        """Start a new episode: forget the warm start and the episode's counts."""
        self.U = np.tile(self.spec.limits.u_hover, self.N)
        self.lam = np.zeros(self.N)
        self._plan_valid = 0  # how many stages of self.U are a real (shifted) plan
        if self._ipopt is not None:
            self._ipopt.reset()
        self._ipopt_warm = False
        self.counters = _zero_counters()
        self.last_stats: dict = {}

    def _count(self, name: str) -> None:
        self.counters[name] += 1
        self.counters_total[name] += 1

    def _ipopt_rung(self) -> tuple[IpoptNlp, float]:
        """The IPOPT NLP and the time spent building it now (built on the first escalation, about 1 s)."""
        if self._ipopt is not None:
            return self._ipopt, 0.0
        t0 = time.perf_counter()
        cpu_limit = None if self.budget is None else 0.5 * self.budget  # the half of the budget IPOPT may use
        self._ipopt = IpoptNlp(self.spec, self.options, self.speed_limit, self.options.time_limit, cpu_limit)
        build = time.perf_counter() - t0
        self.build_info["ipopt_build_time"] = build
        return self._ipopt, build

    # ------------------------------------------------------------------------------------------------ solve
    def solve(self, z0: np.ndarray, p: np.ndarray, P: np.ndarray) -> np.ndarray:
        """One control step: returns u(k|k) in U (always finite) and updates ``last_stats``."""
        z0 = np.asarray(z0, dtype=np.float64).reshape(self.spec.nz)
        p = np.asarray(p, dtype=np.float64).reshape(self.spec.n_p)
        P = np.asarray(P, dtype=np.float64).reshape(self.spec.n_pk, self.N + 1)
        self._count("solves")
        t0, cpu0 = time.perf_counter(), time.process_time()
        if not (np.isfinite(z0).all() and np.isfinite(p).all() and np.isfinite(P).all()):
            outcome = {"rung": "fallback", "reason": "non_finite_input"}
        else:
            try:
                outcome = self._climb(z0, p, P, t0, cpu0)
            except RuntimeError as err:  # casadi raises RuntimeError on evaluation errors
                outcome = {"rung": "fallback", "reason": f"error: {err}"[:200]}
        # a first escalation builds IPOPT (about 1 s, once): reported in build_info, not as solve time
        build_time = outcome.pop("build_time", 0.0)
        elapsed = time.perf_counter() - t0 - build_time
        limit = self.options.time_limit
        if outcome["rung"] != "fallback" and limit is not None and elapsed > limit:
            self._count("slow")
            outcome = {**outcome, "rung": "fallback", "reason": f"slow ({elapsed * 1e3:.1f} ms)"}
        if self.budget is not None:
            cpu = time.process_time() - cpu0 - build_time
            outcome["over_budget"] = cpu > self.budget
            if outcome["over_budget"]:
                self._count("over_budget")
                reason = f"over budget ({cpu * 1e3:.1f} > {self.budget * 1e3:.1f} ms CPU)"
                outcome["reason"] = f"{outcome['reason']}; {reason}" if outcome.get("reason") else reason
            if outcome.get("budget_stop"):
                self._count("budget_stops")
        u = self._apply(outcome)
        self.last_stats = self._stats(outcome, elapsed)
        self._advance()
        return u

    def fallback(self, reason: str) -> np.ndarray:
        """A control step without a solve (e.g. the caller found its observation unusable): the shifted plan or
        hover, counted and reported like any other fallback."""
        self._count("solves")
        outcome = {"rung": "fallback", "reason": reason}
        u = self._apply(outcome)
        self.last_stats = self._stats(outcome, 0.0)
        self._advance()
        return u

    def _climb(self, z0: np.ndarray, p: np.ndarray, P: np.ndarray, t0: float, cpu0: float) -> dict:
        """Climb the ladder; returns the outcome: ``rung``, the plan ``U`` / ``lam`` and the step's figures."""
        o = self.options
        deadline = None if o.time_limit is None else t0 + o.time_limit
        if self._rti is None:
            return self._try_ipopt(z0, p, P, {"reason": "", "iterations": 0})
        cpu_deadline = None if self.budget is None else cpu0 + self.budget
        res = self._rti.sqp(z0, p, P, self.U, self.lam, o.max_sqp_iterations, deadline, cpu_deadline)
        in_time = deadline is None or time.perf_counter() < deadline
        # the budget (CPU time): the SQP stops at it, and IPOPT (its own limit: the other half) starts only within
        # the first half, so that a step stays within the budget (plus at most one SQP iteration)
        in_budget = self.budget is None or time.process_time() - cpu0 < 0.5 * self.budget
        if res is not None and res.converged:
            self._ipopt_warm = False
            return {"rung": "rti" if res.iterations == 1 else "sqp", "U": res.U, "lam": res.lam, "sqp": res,
                    "iterations": res.iterations, "reason": ""}
        reason = "qp_failed" if res is None else res.reason
        base = {"reason": reason, "iterations": 0 if res is None else res.iterations, "sqp": res}
        if res is not None and res.budget_stop:
            base["budget_stop"] = True
        if o.escalate_ipopt and in_time and in_budget:
            outcome = self._try_ipopt(z0, p, P, base)
            if outcome["rung"] == "ipopt":
                return outcome
            base.update(reason=outcome["reason"], build_time=outcome["build_time"], iterations=outcome["iterations"])
            if self.budget is not None and "CpuTime" in outcome["reason"]:  # IPOPT stopped itself at the budget
                base["budget_stop"] = True
        elif o.escalate_ipopt and not in_budget:
            base.update(reason=f"{reason}; budget spent, no ipopt", budget_stop=True)
        self._ipopt_warm = False
        if res is not None and res.merit < res.merit_start:  # improves on the shifted plan: apply, degraded
            return {**base, "rung": "sqp", "degraded": True, "U": res.U, "lam": res.lam}
        return {**base, "rung": "fallback"}

    def _try_ipopt(self, z0: np.ndarray, p: np.ndarray, P: np.ndarray, base: dict) -> dict:
        nlp, build = self._ipopt_rung()
        base = {**base, "build_time": build}
        guess = self.U if base.get("sqp") is None else base["sqp"].U
        if self._rti is not None and not self._ipopt_warm:
            nlp.reset()  # its stored solution is stale: start from the SQP's plan
        U, info = nlp.solve(z0, p, P, guess)
        iterations = base.get("iterations", 0) + int(info["iterations"])
        if U is None:
            reason = f"{base['reason']}; ipopt: {info['status']}" if base["reason"] else f"ipopt: {info['status']}"
            return {**base, "rung": "fallback", "reason": reason, "iterations": iterations}
        self._ipopt_warm = True
        return {**base, "rung": "ipopt", "U": U, "lam": info["lam"], "iterations": iterations,
                "ipopt_cost": info["cost"], "reason": base["reason"]}

    # ------------------------------------------------------------------------------------------------ result
    def _apply(self, outcome: dict) -> np.ndarray:
        """Install the outcome's plan (or fall back) and return u(k|k)."""
        rung = outcome["rung"]
        if rung != "fallback":
            self._count(rung)
            if outcome.get("degraded"):
                self._count("degraded")
            self.U, self.lam = outcome["U"], outcome["lam"]
            self._plan_valid = self.N
            return self.spec.limits.project(self.U[: self.nu])
        self._count("fallbacks")
        self._ipopt_warm = False
        if self._ipopt is not None:
            self._ipopt.reset()
        if self._plan_valid > 1:  # self.U was shifted at the end of the previous call
            self._count("shift")
            outcome["rung"] = "shift"
            self._plan_valid -= 1
            return self.spec.limits.project(self.U[: self.nu])
        self._count("hover")
        self._count("hover_fallbacks")
        outcome["rung"] = "hover"
        self.U = np.tile(self.spec.limits.u_hover, self.N)
        self.lam = np.zeros(self.N)
        self._plan_valid = 0
        return self.spec.limits.u_hover.copy()

    def _stats(self, outcome: dict, elapsed: float) -> dict:
        rung, reason = outcome["rung"], outcome.get("reason", "")
        if rung in ("shift", "hover"):
            status = f"fallback_{rung} ({reason})"
        elif outcome.get("degraded"):
            status = f"degraded ({reason})"
        elif rung in ("rti", "sqp", "ipopt"):
            status = "ok"
        else:  # pragma: no cover - _apply resolves every fallback to shift or hover
            raise AssertionError(f"unresolved rung {rung!r}")
        res = outcome.get("sqp")
        if rung == "ipopt" and reason:
            reason = f"escalated: {reason}"
        c = self.counters
        stats = {"solver": self.solver, "status": status, "rung": rung, "fallback": rung in ("shift", "hover"),
                 "degraded": bool(outcome.get("degraded")), "solve_time": elapsed,
                 "iterations": int(outcome.get("iterations", 0)),
                 "fallbacks": c["fallbacks"], "hover_fallbacks": c["hover_fallbacks"], "slow": c["slow"],
                 "degraded_steps": c["degraded"], "escalations": c["ipopt"],
                 "fallbacks_total": self.counters_total["fallbacks"], "detail": reason}
        if self.budget is not None:
            stats.update(budget=self.budget, budget_stop=bool(outcome.get("budget_stop")),
                         over_budget=bool(outcome.get("over_budget")), budget_stops=c["budget_stops"],
                         over_budget_steps=c["over_budget"])
        if res is not None:
            stats.update(cost_shift=res.merit_start, merit=res.merit, speed_excess=res.speed_excess,
                         alpha=res.alpha, step_inf=res.step_inf, ratio=res.ratio, soft_qps=res.soft_qps)
        stats["cost"] = (outcome.get("ipopt_cost", float("nan")) if rung == "ipopt"
                         else res.cost if res is not None and rung in ("rti", "sqp") else float("nan"))
        return stats

    def _advance(self) -> None:
        """Warm start for the next step: shift plan, multipliers and the IPOPT iterate by one stage."""
        nu = self.nu
        self.U = np.concatenate([self.U[nu:], self.U[-nu:]])
        self.lam = np.concatenate([self.lam[1:], self.lam[-1:]])
        if self._ipopt is not None and (self._ipopt_warm or self._rti is None):
            self._ipopt.shift(self.U)
