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


@dataclass
class SolverOptions:
    """Options of the NMPC solvers.

    Attributes:
        solver: "rti" (fast SQP-RTI, default), "ipopt" (converged reference) or "auto" (rti if a C compiler
            exists, else ipopt).
        compile: compile the RTI functions to C (default True when a compiler exists).
        qp_solver: conic plugin for the dense RTI QP ("daqp" default; "qpoases" also works).
        rti_iterations: QP iterations per control step (1 = real-time iteration).
        startup_iterations: iterations at the first call after construction / reset (untimed) and after a
            failure (timed): at v = 0 the linearised speed constraint has zero gradient.
        slack_l1, slack_l2: soft speed-limit penalties rho1, rho2 (units of cost per (m/s)^2 of excess).
        speed_margin: the planned speed limit is v_max (1 - speed_margin): a one-iteration RTI linearises
            ||v||^2 <= v_max^2 and otherwise overshoots it by up to ~0.3 %.
        time_limit: a solve slower than this [s] is reported and its result replaced by the shifted plan
            (None: no limit).
        ipopt_options: extra IPOPT options for ``solver="ipopt"``.
    """

    solver: str = "auto"
    compile: bool | None = None
    qp_solver: str = "daqp"
    rti_iterations: int = 1
    startup_iterations: int = 10
    slack_l1: float = 1e3
    slack_l2: float = 1e5
    time_limit: float | None = None
    speed_margin: float = 0.005
    ipopt_options: dict = field(default_factory=dict)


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


