"""The converged NMPC reference: the OCP in multiple shooting, solved by CasADi + IPOPT (``solver="ipopt"``).

Exact Hessian, IPOPT's default tolerances, warm start from the shifted primal and dual solution. It is the
reference the fast solver is checked against, the automatic choice where no C compiler exists, and a rung of the
fast solver's escalation ladder (``solver.OcpSolver``).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from baselines.nmpc.model import INPUT_DIM
from baselines.nmpc.ocp import OcpSpec, SolverOptions

NLPSOL_OPTIONS = ("jit", "compiler", "jit_options", "jit_cleanup", "jit_name", "jit_temp_suffix")
"""Keys of ``SolverOptions.ipopt_options`` that are CasADi ``nlpsol`` options, passed as they are (``jit``: compile
the NLP's functions); every other key is an IPOPT option (``ipopt.`` prefixed where it is not)."""


class IpoptNlp:
    """The OCP of ``spec`` as an IPOPT NLP in the variables (z_1..z_N, u_0..u_{N-1}, s_0..s_{N-1}).

    Args:
        spec: the OCP.
        options: solver options (slack weights, ``ipopt_options``).
        speed_limit: the planned speed limit v_lim [m/s].
        max_wall_time: IPOPT's own wall-time limit [s] (None: ``options.time_limit``).
        max_cpu_time: IPOPT's own CPU-time limit [s] (None: none; as the fast solver's rung, its real-time budget).
    """

    def __init__(self, spec: OcpSpec, options: SolverOptions, speed_limit: float, max_wall_time: float | None = None,
                 max_cpu_time: float | None = None):
        self.spec, self.options, self.speed_limit = spec, options, float(speed_limit)
        self.max_wall_time = options.time_limit if max_wall_time is None else max_wall_time
        self.max_cpu_time = max_cpu_time
        self.N, self.nu = spec.horizon, INPUT_DIM
        self.nU = self.N * self.nu
        self._build()
        self.reset()

    def _build(self) -> None:
        spec, N, nu = self.spec, self.N, self.nu
        Z = ca.SX.sym("Z", spec.nz, N)  # z_1..z_N
        U = ca.SX.sym("U", nu, N)
        S = ca.SX.sym("S", N)
        z0 = ca.SX.sym("z0", spec.nz)
        p = ca.SX.sym("p", spec.n_p)
        P = ca.SX.sym("P", spec.n_pk, N + 1)
        J = 0
        g, lbg, ubg = [], [], []
        zk = z0
        D = spec.limits.polytope()
        for k in range(N):
            r = spec.residual(zk, U[:, k], p, P[:, k])
            J += ca.dot(r, r)
            g.append(spec.dynamics(zk, U[:, k], p, P[:, k]) - Z[:, k])
            lbg += [0.0] * spec.nz
            ubg += [0.0] * spec.nz
            g.append(ca.mtimes(ca.DM(D), U[:, k]))
            lbg += [-np.inf] * 4
            ubg += [0.0] * 4
            v = Z[3:6, k]
            g.append(ca.dot(v, v) - S[k])
            lbg.append(-np.inf)
            ubg.append(self.speed_limit ** 2)
            zk = Z[:, k]
        rN = spec.terminal(zk, p, P[:, N])
        J += ca.dot(rN, rN)
        # the same soft-constraint penalty as the RTI's merit (whose QP objective is half the cost)
        J += 2 * (self.options.slack_l1 * ca.sum1(S) + 0.5 * self.options.slack_l2 * ca.dot(S, S))
        x = ca.vertcat(ca.vec(Z), ca.vec(U), S)
        self._nZ = spec.nz * N
        self._speed_rows = np.arange(N) * (spec.nz + 5) + spec.nz + 4
        nlp = {"x": x, "p": ca.vertcat(z0, p, ca.vec(P)), "f": J, "g": ca.vertcat(*g)}
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "error_on_fail": False,
                "ipopt.max_iter": 200}
        if self.max_wall_time:  # IPOPT stops itself at the solver's time limit (it needs > 0)
            opts["ipopt.max_wall_time"] = float(self.max_wall_time)
        if self.max_cpu_time:  # the real-time budget, in the process's CPU time
            opts["ipopt.max_cpu_time"] = float(self.max_cpu_time)
        opts.update({k if k.startswith("ipopt.") or k in NLPSOL_OPTIONS else f"ipopt.{k}": v
                     for k, v in self.options.ipopt_options.items()})
        self._nlp = ca.nlpsol(f"{spec.name}_ipopt", "ipopt", nlp, opts)
        self._lbg, self._ubg = np.array(lbg), np.array(ubg)
        self._lbx = np.concatenate([np.full(self._nZ, -np.inf), np.tile(spec.limits.lbu, N), np.zeros(N)])
        self._ubx = np.concatenate([np.full(self._nZ, np.inf), np.tile(spec.limits.ubu, N), np.full(N, np.inf)])

    def reset(self) -> None:
        """Forget the warm start."""
        self._x = None
        self._lam_g = None

    def solve(self, z0: np.ndarray, p: np.ndarray, P: np.ndarray,
              U_guess: np.ndarray) -> tuple[np.ndarray | None, dict]:
        """Solve from the stored warm start (or from ``U_guess`` and a constant state when there is none).

        Returns (U, info): U is None when IPOPT did not succeed; info has ``status`` (IPOPT's return status),
        ``iterations``, ``cost`` and ``lam`` (the speed-row multipliers, scaled to the RTI's half-cost QP).
        """
        N, nz = self.N, self.spec.nz
        if self._x is None:
            self._x = np.concatenate([np.tile(z0, N), U_guess, np.zeros(N)])
            self._lam_g = None
        args = dict(x0=self._x, p=np.concatenate([z0, p, P.ravel(order="F")]), lbx=self._lbx,
                    ubx=self._ubx, lbg=self._lbg, ubg=self._ubg)
        if self._lam_g is not None:
            args["lam_g0"] = self._lam_g
        sol = self._nlp(**args)
        st = self._nlp.stats()
        x = np.asarray(sol["x"]).ravel()
        lam_g = np.asarray(sol["lam_g"]).ravel()
        info = {"status": st.get("return_status", "?"), "iterations": st.get("iter_count", 0),
                "cost": float(sol["f"]), "lam": 0.5 * np.maximum(lam_g[self._speed_rows], 0.0)}
        if not (st.get("success", False) and np.all(np.isfinite(x))):
            self.reset()
            return None, info
        self._x, self._lam_g = x, lam_g
        return x[nz * N: nz * N + self.nU].copy(), info

    def shift(self, U_shifted: np.ndarray) -> None:
        """Shift the stored solution by one stage (states, slacks), with the caller's shifted plan."""
        if self._x is None:
            return
        nz, N = self.spec.nz, self.N
        Z = self._x[: nz * N].reshape(N, nz)
        S = self._x[self._nZ + self.nU:]
        Z = np.vstack([Z[1:], Z[-1:]])
        S = np.concatenate([S[1:], S[-1:]])
        self._x = np.concatenate([Z.ravel(), U_shifted, S])
