"""The optimal control problem of one agent (``OcpSpec``) and the options of its solvers (``SolverOptions``).

The OCP, over N stages with inputs u_0..u_{N-1} (physical, eq. 2)::

    min  sum_k ||r(z_k, u_k, p, p_k)||^2 + ||r_N(z_N, p, p_N)||^2 + 2 sum_k (rho1 s_k + rho2 s_k^2 / 2)
    s.t. z_{k+1} = F(z_k, u_k, p, p_k),   z_0 given                 (dynamics, eq. 2, plus the error propagation)
         u_k in U                                                   (eq. 4)
         ||v(z_{k+1})||^2 - v_max^2 <= s_k,  s_k >= 0               (speed limit, eq. 3, softened with a slack)

``z`` is the quadrotor state augmented with the propagated formation errors (eqs. 15 / 18); ``r`` stacks the
square-root-weighted error vectors so that ``||r||^2`` is the paper's stage cost (eqs. 12 / 17, squared weighted
norms).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from baselines.nmpc.codegen import find_compiler
from baselines.nmpc.model import InputLimits


@dataclass(frozen=True)
class OcpSpec:
    """Everything that defines one agent's OCP (built by ``follower.py`` / ``leader.py``).

    Attributes:
        name: identifier used for generated code (a hash is appended).
        nz, n_p, n_pk: augmented state size, global parameter size, per-stage parameter size.
        horizon: N.
        dynamics: ``F(z, u, p, p_k) -> z_next`` (SX Function).
        residual: ``r(z, u, p, p_k) -> r`` (SX Function), stage cost ||r||^2.
        terminal: ``r_N(z, p, p_N) -> r`` (SX Function), terminal cost ||r_N||^2.
        limits: the input set U (eq. 4).
        v_max: speed limit of eq. 3 on v = z[3:6].
        dynamics_s, speed_smoothing: optional ``F(z, u, p, p_k, s)`` whose only dependence on the speed is
            through ``s = sqrt(||v||^2 + eps^2)`` (eps = speed_smoothing); ``dynamics`` must equal it with that
            s. The condensed RTI then adds the exact curvature of s (weighted by d cost / d s >= 0) to the
            Gauss-Newton Hessian: the leader's eq. 13 has a large residual whose dependence on ||v_L|| plain
            Gauss-Newton misses, and its closed loop diverges without it.
        delta: the control period [s] (the unit of ``SolverOptions.budget``); None: unknown (no budget).
    """

    name: str
    nz: int
    n_p: int
    n_pk: int
    horizon: int
    dynamics: ca.Function
    residual: ca.Function
    terminal: ca.Function
    limits: InputLimits
    v_max: float
    dynamics_s: ca.Function | None = None
    speed_smoothing: float | None = None
    delta: float | None = None


@dataclass(frozen=True)
class SolverOptions:
    """Options of the NMPC solvers (immutable; ``dataclasses.replace`` makes a variant).

    Attributes:
        solver: "rti" (fast globalised SQP-RTI), "ipopt" (converged reference) or "auto" (default: rti if a C
            compiler exists, else ipopt).
        compile: compile the RTI functions to C (default True when a compiler exists).
        qp_solver: conic plugin for the dense RTI QP ("daqp" default; "qpoases" also works).
        max_sqp_iterations: QP iterations allowed in one control step when the first (real-time) iteration is
            judged poor (``rti.py``); 1 gives a plain RTI with no extra iterations.
        line_search: backtrack each step on the merit function (False: full Gauss-Newton steps, as a plain RTI).
        armijo: sufficient-decrease fraction eta of the line search (phi must fall by eta alpha pred).
        min_step: smallest step length alpha tried by the line search.
        accept_ratio: a full step is trusted when its actual merit decrease is at least this fraction of the
            QP model's prediction.
        kkt_tol: the SQP has converged when the model predicts a merit decrease below kkt_tol (1 + phi).
        escalate_ipopt: when the SQP does not converge, solve the step with warm-started IPOPT (built on first
            use) before falling back to the shifted plan.
        slack_l1, slack_l2: soft speed-limit penalties rho1, rho2 (cost per (m/s)^2 of excess).
        speed_margin: the planned speed limit is v_max (1 - speed_margin): a one-iteration RTI linearises
            ||v||^2 <= v_max^2 and otherwise overshoots it by up to ~0.3 %.
        time_limit: wall-time budget of one control step [s] (None: no limit). The SQP stops iterating at it,
            IPOPT is given it as ``max_wall_time``, and a step that still exceeds it is reported (``slow``) and
            replaced by the shifted plan.
        budget: real-time budget of one control step of the fast solver, in control periods of the process's CPU
            time (1.0: one period delta; default None: no budget, the unbounded ladder). The SQP stops iterating at
            it; IPOPT is started only while less than half of it is spent and stops itself after the other half
            (``max_cpu_time``); the step then applies the best plan it has (an SQP plan that improved on the
            shifted one, reported degraded, else the shifted plan). Every step that stopped at the budget or ended
            over it is reported (``last_stats``: ``budget_stop``, ``over_budget``; counts ``budget_stops``,
            ``over_budget_steps``; the suite reports their share per cell). Unlike ``time_limit`` it does not discard
            a plan that arrives late. Off by default because a closed loop in which it binds depends on the machine
            and its load, CPU time included (two vCPUs that share a core slow each other's iterations): with it on,
            the same NMPC cell flown by 1 and by 2 worker processes beside two trainings gave different episodes.
            The paper's closed loops of ``formation-env paper`` (seed 0) never reach the IPOPT rung, so the budget
            leaves them bit for bit as without it.
        ipopt_options: extra IPOPT options (for ``solver="ipopt"`` and the IPOPT rung).
    """

    solver: str = "auto"
    compile: bool | None = None
    qp_solver: str = "daqp"
    max_sqp_iterations: int = 25
    line_search: bool = True
    armijo: float = 1e-4
    min_step: float = 1.0 / 64.0
    accept_ratio: float = 0.5
    kkt_tol: float = 1e-4
    escalate_ipopt: bool = True
    slack_l1: float = 1e3
    slack_l2: float = 1e5
    time_limit: float | None = None
    speed_margin: float = 0.005
    budget: float | None = None
    ipopt_options: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.solver not in ("rti", "ipopt", "auto"):
            raise ValueError(f"SolverOptions.solver: unknown solver {self.solver!r}; use 'rti', 'ipopt' or 'auto'")
        if not isinstance(self.max_sqp_iterations, int) or self.max_sqp_iterations < 1:
            raise ValueError(f"SolverOptions.max_sqp_iterations must be an int >= 1, got {self.max_sqp_iterations!r}")
        for name in ("armijo", "min_step", "accept_ratio", "kkt_tol", "slack_l1", "slack_l2", "speed_margin"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value >= 0):
                raise ValueError(f"SolverOptions.{name} must be a finite number >= 0, got {value!r}")
        if not 0 < self.min_step <= 1:
            raise ValueError(f"SolverOptions.min_step must be in (0, 1], got {self.min_step!r}")
        if self.time_limit is not None and not (np.isfinite(self.time_limit) and self.time_limit >= 0):
            raise ValueError(f"SolverOptions.time_limit must be None or a finite number >= 0 [s], "
                             f"got {self.time_limit!r}")
        if self.budget is not None and (isinstance(self.budget, bool) or not isinstance(self.budget, (int, float))
                                        or not np.isfinite(self.budget) or self.budget <= 0):
            raise ValueError(f"SolverOptions.budget must be None or a finite number > 0 [control periods], "
                             f"got {self.budget!r}")


def _resolve_solver(options: SolverOptions) -> tuple[str, bool]:
    has_cc = find_compiler() is not None
    solver = options.solver
    if solver == "auto":
        solver = "rti" if has_cc else "ipopt"
        if not has_cc:
            warnings.warn("no C compiler found ($CC, gcc, cc, clang): the NMPC uses CasADi + IPOPT (slower); "
                          "install a C compiler for the fast solver", stacklevel=3)
    if solver not in ("rti", "ipopt"):
        raise ValueError(f"unknown solver {options.solver!r}; use 'rti', 'ipopt' or 'auto'")
    do_compile = has_cc if options.compile is None else bool(options.compile)
    if do_compile and not has_cc:
        warnings.warn("no C compiler: the RTI functions run in CasADi's virtual machine (slower)", stacklevel=3)
        do_compile = False
    return solver, do_compile


