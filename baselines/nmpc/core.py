"""A generic NMPC core shared by the leader and follower controllers.

The optimal control problem (OCP) of one agent, over N stages with inputs u_0..u_{N-1} (physical, eq. 2)::

    min  sum_k ||r(z_k, u_k, p, p_k)||^2 + ||r_N(z_N, p, p_N)||^2 + 2 sum_k (rho1 s_k + rho2 s_k^2 / 2)
    s.t. z_{k+1} = F(z_k, u_k, p, p_k),   z_0 given                 (dynamics, eq. 2, plus the error propagation)
         u_k in U                                                   (eq. 4)
         ||v(z_{k+1})||^2 - v_max^2 <= s_k,  s_k >= 0               (speed limit, eq. 3, softened with a slack)

``z`` is the quadrotor state augmented with the propagated formation errors (eqs. 15 / 18); ``r`` stacks the
square-root-weighted error vectors so that ``||r||^2`` is the paper's stage cost (eqs. 12 / 17, squared weighted
norms). Two solvers, selected by ``SolverOptions.solver``:

* ``"rti"`` (``make_policies(solver="fast")``): a real-time iteration (SQP-RTI, Diehl et al. 2005) of the condensed
  (single-shooting) problem: one Gauss-Newton QP in the 4N inputs per control step. The residual Jacobian (forward
  sensitivities through the stage Jacobians), the constraint rows and the bounds come from CasADi-generated C, and H
  = J^T J (plus curvature) and g = J^T r from a small C kernel that uses J's block-triangular structure; both are
  compiled once with the system C compiler and cached on disk by the SHA-256 of the generated source; the dense QP
  is solved by DAQP through ``casadi.conic`` (speed rows hard; only if that QP is infeasible, again with the N
  slacks); Python only copies arrays through CasADi's zero-copy function buffers. Two curvature terms are added to
  Gauss-Newton because plain Gauss-Newton fails on them: the speed constraint's ``2 lambda_k Jv_k^T Jv_k`` (it
  drifts past v_max otherwise) and, for the leader, the curvature of ||v_L|| in eq. 13 (see ``OcpSpec``). Warm
  start: shift plan and multipliers by one stage. The very first call runs ``startup_iterations`` untimed iterations
  (at v = 0 the linearised speed constraint has no gradient); later restarts after a failure are timed.
* ``"ipopt"``: the same OCP in multiple shooting, solved to convergence by CasADi + IPOPT (exact Hessian,
  default tolerances, warm start from the shifted primal and dual solution): the reference the fast solver is
  checked against, and the automatic choice where no C compiler exists.

Measured alternatives (this machine, follower, per QP): HPIPM on the multiple-shooting QP through
``casadi.conic`` converged in 7 interior-point iterations but cost 1.3-1.6 ms (0.13 ms per iteration plus
0.4 ms of interface), and needs ``inf`` lowered from 1e8 to converge; DAQP on the condensed QP with eq. 4's
polytope as 80 general rows cost 3.3 ms; with the torque bound as a box at the iterate's thrust (below) and
only the N speed rows general, 0.3-0.8 ms, and about half of that with the slacks dropped (the fast path
below; DAQP's cost is dominated by its O(n^3) set-up). numpy's multithreaded BLAS for J^T J was 4x slower than
single-threaded on the shared two cores, hence the assembly in C; CasADi's own sparse J^T J took 0.25 ms
(follower) where the kernel takes 0.1 ms.

Failure handling (both solvers): a failed QP/NLP, a non-finite input or result, or a solve over ``time_limit``
keeps the shifted previous plan (``status="fallback_shift (...)"``); after N such steps, or before any plan
exists, hover (``status="fallback_hover (...)"``). Every returned input is projected into U and finite. The
counts are in ``last_stats`` / ``counters``.
"""

from __future__ import annotations

import ctypes
import time
import warnings

import casadi as ca
import numpy as np

from baselines.nmpc.codegen import compile_function, gn_kernel
from baselines.nmpc.model import INPUT_DIM
from baselines.nmpc.ocp import OcpSpec, SolverOptions, _resolve_solver


class OcpSolver:
    """Receding-horizon solver of an ``OcpSpec`` with warm start, fallbacks and statistics.

    Call ``solve(z0, p, P)`` once per control step (``P`` has shape ``(n_pk, N + 1)``); it returns the input
    u(k|k) to apply (in U, finite) and fills ``last_stats``.
    """

    def __init__(self, spec: OcpSpec, options: SolverOptions | None = None):
        self.spec = spec
        self.options = options or SolverOptions()
        self.solver, self.compiled = _resolve_solver(self.options)
        self.formulation = "nlp"
        self.N = spec.horizon
        self.nu = INPUT_DIM
        self.nU = self.N * self.nu
        self.speed_limit = spec.v_max * (1.0 - self.options.speed_margin)
        self.build_info: dict = {}
        t0 = time.perf_counter()
        if self.solver == "rti":
            self._build_rti()
        else:
            self._build_ipopt()
        self.build_info["total_build_time"] = time.perf_counter() - t0
        self.counters = {"solves": 0, "fallbacks": 0, "hover_fallbacks": 0, "slow": 0}
        self.reset()

    # ------------------------------------------------------------------------------------------------ build
    def _build_rti(self):
        self.formulation = "condensed"
        self._build_condensed()

    def _build_condensed(self):
        """Single-shooting (condensed) Gauss-Newton QP in the scaled input steps, for DAQP.

        Variables w = dU / u_scale (N nu). The QP is assembled in C (generated code + ``gn_kernel``): forward
        sensitivities through the stage Jacobians give the residual Jacobian J and the velocity Jacobians Jv_k; then
        H = J^T J + sum_k Jv_k^T W_k Jv_k (Gauss-Newton plus the exact curvature of the speed constraint and of
        eq. 13's speed), g = J^T r, the linearised speed rows 2 v_k^T Jv_k dU <= v_lim^2 - ||v_k||^2, and the box
        of eq. 4 with |tau_xy| <= T a_l / 4 taken at the iterate's thrust (the applied input is projected into U
        exactly). The speed rows are first hard (N nu variables); if DAQP finds that QP infeasible, the same QP
        with one slack per stage (penalty rho1 s + rho2 s^2 / 2, exact for multipliers below rho1) is solved.
        Python only copies arrays through CasADi's function buffers and calls DAQP (no numpy BLAS on the hot
        path: its threads compete for the two cores).
        """
        spec, N, nu = self.spec, self.N, self.nu
        nz = spec.nz
        o = self.options
        z = ca.SX.sym("z", nz)
        u = ca.SX.sym("u", nu)
        ps = ca.SX.sym("p", spec.n_p)
        pk = ca.SX.sym("pk", spec.n_pk)
        eps = spec.speed_smoothing
        ds = ca.SX.sym("ds", 1)
        if eps is not None:  # speed enters only through s = ||v||_eps (+ ds, to differentiate the cost by s)
            zn = spec.dynamics_s(z, u, ps, pk, ca.sqrt(ca.dot(z[3:6], z[3:6]) + eps ** 2) + ds)
        else:
            zn = spec.dynamics(z, u, ps, pk)
        fj = ca.Function("fj", [z, u, ps, pk, ds], [zn, ca.jacobian(zn, z), ca.jacobian(zn, u)])
        r = spec.residual(z, u, ps, pk)
        rj = ca.Function("rj", [z, u, ps, pk], [r, ca.jacobian(r, z), ca.jacobian(r, u)])
        rN = spec.terminal(z, ps, pk)
        tj = ca.Function("tj", [z, ps, pk], [rN, ca.jacobian(rN, z)])
        z0 = ca.MX.sym("z0", nz)
        U = ca.MX.sym("U", nu * N)
        p = ca.MX.sym("p", spec.n_p)
        P = ca.MX.sym("P", spec.n_pk, N + 1)
        lam = ca.MX.sym("lam", N)
        dS = ca.MX.sym("dS", N)
        scale = ca.DM(np.tile(spec.limits.u_scale, N))
        res, jrows, crow, cval, curv, jvs, vs = [], [], [], [], [], [], []
        zk = z0
        S = None
        for k in range(N):
            uk = U[k * nu:(k + 1) * nu]
            rk, Rz, Ru = rj(zk, uk, p, P[:, k])
            pad = ca.MX(rk.shape[0], nu * (N - k - 1))
            block = ca.horzcat(ca.mtimes(Rz, S), Ru, pad) if S is not None else ca.horzcat(Ru, pad)
            res.append(rk)
            jrows.append(block)
            zk, A, B = fj(zk, uk, p, P[:, k], dS[k])
            S = ca.horzcat(ca.mtimes(A, S), B) if S is not None else B
            v = zk[3:6]
            Jv = ca.horzcat(S[3:6, :], ca.MX(3, nu * (N - k - 1)))
            cval.append(ca.dot(v, v))
            crow.append(2 * ca.mtimes(v.T, Jv))
            vs.append(v)
            jvs.append(Jv)
        rN_, RzN = tj(zk, p, P[:, N])
        res.append(rN_)
        jrows.append(ca.mtimes(RzN, S))
        r_all = ca.vertcat(*res)
        # Curvature added to Gauss-Newton, per predicted velocity v = v_{k+1} (one 3x3 weight W_k per stage):
        #   speed constraint ||v||^2 <= v_max^2 with multiplier lam_k:           a_k I,  a_k = 2 lam_k;
        #   eq. 13's smoothed speed s = rho = sqrt(||v||^2 + eps^2) used by stage k+1, weighted by
        #   mu = d cost / d s >= 0 (reverse AD; the QP objective is half the cost):  b_k (I - v v^T / rho^2),
        #   b_k = mu / (2 rho).
        # W_k = c1^2 (I - ...) in factored form L = c1 I + c2 v v^T (L^2 = W_k), rows L Jv_k (3 per stage).
        mu = ca.gradient(ca.dot(r_all, r_all), dS) if eps is not None else None
        for k in range(N):
            a_k = 2 * ca.fmax(lam[k], 0)
            v, Jv = vs[k], jvs[k]
            if mu is None or k + 1 >= N:
                curv.append(ca.sqrt(a_k) * Jv)
                continue
            rho2 = ca.dot(v, v) + eps ** 2
            b_k = 0.5 * ca.fmax(mu[k + 1], 0) / ca.sqrt(rho2)
            c1 = ca.sqrt(a_k + b_k)
            c_par = ca.sqrt(a_k + b_k * eps ** 2 / rho2)  # eigenvalue^(1/2) along v
            c2 = -b_k / (rho2 * (c_par + c1) + 1e-30)  # (c_par - c1) / ||v||^2, cancellation-free
            L = c1 * ca.MX.eye(3) + c2 * ca.mtimes(v, v.T)
            curv.append(ca.mtimes(L, Jv))
        Dsc = ca.diag(scale)
        J = ca.mtimes(ca.vertcat(*jrows), Dsc)  # sparse (block lower triangular): products exploit it
        Jc = ca.mtimes(ca.vertcat(*curv), Dsc)
        Arow = ca.mtimes(ca.vertcat(*crow), Dsc)
        uba = self.speed_limit ** 2 - ca.vertcat(*cval)
        # box of eq. 4 in scaled step units, torque bound at the iterate's thrust
        lbU = ca.DM(np.tile(spec.limits.lbu, N))
        ubU = ca.DM(np.tile(spec.limits.ubu, N))
        T = ca.fmax(U[0::nu], 0)
        bnd = T * spec.limits.lever
        lb, ub = [], []
        for k in range(N):
            lb += [lbU[4 * k], ca.fmax(lbU[4 * k + 1], -bnd[k]), ca.fmax(lbU[4 * k + 2], -bnd[k]), lbU[4 * k + 3]]
            ub += [ubU[4 * k], ca.fmin(ubU[4 * k + 1], bnd[k]), ca.fmin(ubU[4 * k + 2], bnd[k]), ubU[4 * k + 3]]
        lbx = (ca.vertcat(*lb) - U) / scale
        ubx = (ca.vertcat(*ub) - U) / scale
        # evaluate at dS = 0 (dS only exists to differentiate the cost by the smoothed speed)
        J, Jc, Arow, uba, lbx, ubx, r_all = ca.substitute([J, Jc, Arow, uba, lbx, ubx, r_all], [dS], [ca.MX(N, 1)])
        # J and Jc leave as dense column-major blocks; H = J^T J + Jc^T Jc and g = J^T r are formed by a small C
        # kernel (gn_kernel) that uses their block-lower-triangular structure: column j (input stage j // 4) is
        # zero above row rs[j] (resp. cs[j]), so every entry of H is one contiguous dot product.
        qp_data = ca.Function(f"{spec.name}_ss", [z0, U, p, P, lam],
                              [ca.densify(J), ca.densify(Jc), r_all, ca.densify(Arow), uba, lbx, ubx,
                               ca.dot(r_all, r_all)],
                              ["z0", "U", "p", "P", "lam"], ["J", "Jc", "r", "a", "uba", "lbx", "ubx", "cost"])
        nr_stage = res[0].shape[0]
        self._nr, self._nc = r_all.shape[0], Jc.shape[0]
        stage_of_col = np.arange(nu * N) // nu
        self._rs = np.ascontiguousarray(stage_of_col * nr_stage, dtype=np.int32)
        self._cs = np.ascontiguousarray(stage_of_col * 3, dtype=np.int32)
        if self.compiled:
            try:
                qp_data = compile_function(qp_data, self.build_info)
            except RuntimeError as err:  # pragma: no cover - depends on the machine
                warnings.warn(f"{err}; running the RTI in CasADi's virtual machine", stacklevel=3)
                self.compiled = False
        self._qp_data = qp_data
        nU = nu * N
        nw = nU + N
        self._scale = np.tile(spec.limits.u_scale, N)
        self._in = {"z0": np.zeros(nz), "U": np.zeros(nU), "p": np.zeros(spec.n_p),
                    "P": np.zeros(spec.n_pk * (N + 1)), "lam": np.zeros(N)}
        self._out = {name: np.zeros(qp_data.nnz_out(i)) for i, name in enumerate(qp_data.name_out())}
        self._data_buf, _ = qp_data.buffer()
        self._data_names = (qp_data.name_in(), qp_data.name_out())
        opts = {"error_on_fail": False}
        # fast path: the speed rows as hard constraints (nU variables); when that QP is infeasible (the speed
        # cannot be brought under the limit in time), the soft QP with one slack per stage (nU + N variables).
        self._qp_hard = ca.conic("qp_hard", o.qp_solver,
                                 {"h": ca.Sparsity.dense(nU, nU), "a": ca.Sparsity.dense(N, nU)}, opts)
        self._qp_soft = ca.conic("qp_soft", o.qp_solver,
                                 {"h": ca.Sparsity.dense(nw, nw), "a": ca.Sparsity.dense(N, nw)}, opts)
        self._qin_hard = {name: self._out[name] for name in ("a", "uba", "lbx", "ubx")}
        self._qin_hard["h"] = np.zeros(nU * nU)
        self._qin_hard["g"] = np.zeros(nU)
        self._kernel = gn_kernel(self.build_info) if self.compiled else None
        if self._kernel is not None:
            ptr = ctypes.POINTER
            self._kargs = (ctypes.c_int(self._nr), ctypes.c_int(self._nc), ctypes.c_int(nU),
                           self._out["J"].ctypes.data_as(ptr(ctypes.c_double)),
                           self._out["r"].ctypes.data_as(ptr(ctypes.c_double)),
                           self._rs.ctypes.data_as(ptr(ctypes.c_int)),
                           self._out["Jc"].ctypes.data_as(ptr(ctypes.c_double)),
                           self._cs.ctypes.data_as(ptr(ctypes.c_int)),
                           self._qin_hard["h"].ctypes.data_as(ptr(ctypes.c_double)),
                           self._qin_hard["g"].ctypes.data_as(ptr(ctypes.c_double)))
        self._qin_hard["lba"] = np.full(N, -np.inf)
        self._qin_soft = {"h": np.zeros(nw * nw), "g": np.zeros(nw), "a": np.zeros(N * nw), "uba": np.zeros(N),
                          "lba": np.full(N, -np.inf), "lbx": np.zeros(nw), "ubx": np.zeros(nw)}
        self._qp_bufs = {}
        for key, qp, qin in (("hard", self._qp_hard, self._qin_hard), ("soft", self._qp_soft, self._qin_soft)):
            for i, name in enumerate(qp.name_in()):
                if name not in qin:
                    qin[name] = np.zeros(qp.nnz_in(i))
            qout = {name: np.zeros(qp.nnz_out(i)) for i, name in enumerate(qp.name_out())}
            buf, _ = qp.buffer()
            self._qp_bufs[key] = (buf, qin, qout, qp.name_in(), qp.name_out())
        self._soft_count = 0

    def _solve_condensed(self, z0, p, P, iterations):
        cost = float("nan")
        for _ in range(iterations):
            U_new, cost = self._condensed_iteration(z0, p, P)
            if U_new is None:
                return None, {"status": "qp_failed", "iterations": 1, "cost": cost}
            self.U = U_new
        return self.U.copy(), {"status": "ok", "iterations": iterations, "cost": cost}

    def _condensed_iteration(self, z0, p, P):
        """One Gauss-Newton QP step of the condensed formulation; returns (U_new, cost) or (None, cost)."""
        ins = self._in
        ins["z0"][:] = z0
        ins["U"][:] = self.U
        ins["p"][:] = p
        ins["P"][:] = P.ravel(order="F")
        ins["lam"][:] = self.lam
        # (re)bind the buffers each call: CasADi's FunctionBuffer does not always see in-place updates
        buf = self._data_buf
        for i, name in enumerate(self._data_names[0]):
            buf.set_arg(i, memoryview(ins[name]))
        for i, name in enumerate(self._data_names[1]):
            buf.set_res(i, memoryview(self._out[name]))
        buf._eval()
        cost = float(self._out["cost"][0])
        self._hessian()
        dw, lam = self._qp_solve("hard")
        if dw is None:  # infeasible with hard speed rows: the soft QP (exact penalty rho1, rho2)
            self._soft_count += 1
            self._fill_soft()
            dw, lam = self._qp_solve("soft")
            if dw is None:
                return None, cost
        self.lam = np.maximum(lam, 0.0)
        return self.U + dw[: self.nU] * self._scale, cost

    def _hessian(self) -> None:
        """H = J^T J + Jc^T Jc and g = J^T r into the hard QP's buffers (C kernel, or numpy without a compiler)."""
        if self._kernel is not None:
            self._kernel(*self._kargs)
            return
        out, nU = self._out, self.nU
        J = out["J"].reshape(nU, self._nr).T
        Jc = out["Jc"].reshape(nU, self._nc).T
        self._qin_hard["h"][:] = (J.T @ J + Jc.T @ Jc).ravel(order="F")
        self._qin_hard["g"][:] = J.T @ out["r"]

    def _qp_solve(self, key):
        buf, qin, qout, names_in, names_out = self._qp_bufs[key]
        for i, name in enumerate(names_in):
            buf.set_arg(i, memoryview(qin[name]))
        for i, name in enumerate(names_out):
            buf.set_res(i, memoryview(qout[name]))
        buf._eval()
        dw = qout["x"]
        if not np.all(np.isfinite(dw)) or not buf.stats().get("success", True):
            return None, None
        return dw, qout["lam_a"]

    def _fill_soft(self) -> None:
        nU, N, o = self.nU, self.N, self.options
        nw = nU + N
        out, q = self._out, self._qin_soft
        H = q["h"].reshape(nw, nw, order="F")  # views into the buffers
        A = q["a"].reshape(N, nw, order="F")
        H[:nU, :nU] = self._qin_hard["h"].reshape(nU, nU, order="F")
        H[nU:, nU:] = np.eye(N) * o.slack_l2
        q["g"][:nU] = self._qin_hard["g"]
        q["g"][nU:] = o.slack_l1
        A[:, :nU] = out["a"].reshape(N, nU, order="F")
        A[:, nU:] = -np.eye(N)
        q["uba"][:] = out["uba"]
        q["lbx"][:nU] = out["lbx"]
        q["ubx"][:nU] = out["ubx"]
        q["lbx"][nU:] = 0.0
        q["ubx"][nU:] = np.inf

    def _build_ipopt(self):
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
        # the same soft-constraint penalty as the RTI QP (whose objective is half the cost)
        J += 2 * (self.options.slack_l1 * ca.sum1(S) + 0.5 * self.options.slack_l2 * ca.dot(S, S))
        x = ca.vertcat(ca.vec(Z), ca.vec(U), S)
        self._nZ = spec.nz * N
        nlp = {"x": x, "p": ca.vertcat(z0, p, ca.vec(P)), "f": J, "g": ca.vertcat(*g)}
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "error_on_fail": False,
                "ipopt.max_iter": 200}
        opts.update({k if k.startswith("ipopt.") or k in ("jit",) else f"ipopt.{k}": v
                     for k, v in self.options.ipopt_options.items()})
        self._nlp = ca.nlpsol(f"{spec.name}_ipopt", "ipopt", nlp, opts)
        self._lbg = np.array(lbg)
        self._ubg = np.array(ubg)
        lbx = np.concatenate([np.full(self._nZ, -np.inf), np.tile(spec.limits.lbu, N), np.zeros(N)])
        ubx = np.concatenate([np.full(self._nZ, np.inf), np.tile(spec.limits.ubu, N), np.full(N, np.inf)])
        self._lbx, self._ubx = lbx, ubx
        self._rollout_fn = None

    # ------------------------------------------------------------------------------------------------ runtime
    def reset(self) -> None:
        """Forget the warm start (the next call runs the start-up iterations again)."""
        self.U = np.tile(self.spec.limits.u_hover, self.N)
        self.lam = np.zeros(self.N)
        self._plan_valid = 0  # how many stages of self.U are a real (shifted) plan
        self._x_ipopt = None
        self._lam_g = None
        self._first = True
        self._untimed_startup = True
        self.last_stats: dict = {}

    def solve(self, z0: np.ndarray, p: np.ndarray, P: np.ndarray) -> np.ndarray:
        """One control step: returns u(k|k) in U (always finite) and updates ``last_stats``."""
        z0 = np.asarray(z0, dtype=np.float64).reshape(self.spec.nz)
        p = np.asarray(p, dtype=np.float64).reshape(self.spec.n_p)
        P = np.asarray(P, dtype=np.float64).reshape(self.spec.n_pk, self.N + 1)
        self.counters["solves"] += 1
        stats: dict = {"solver": self.solver, "fallback": False}
        elapsed = 0.0
        U_new = None
        U_prev, lam_prev = self.U.copy(), self.lam.copy()  # the shifted previous plan, kept for fallbacks
        if not (np.all(np.isfinite(z0)) and np.all(np.isfinite(p)) and np.all(np.isfinite(P))):
            info = {"status": "non_finite_input", "iterations": 0, "cost": float("nan")}
        else:
            try:
                t0 = time.perf_counter()
                if self._first and self.solver == "rti":
                    self.lam = np.zeros(self.N)
                    U_keep = self.U.copy()
                    for _ in range(self.options.startup_iterations):  # untimed (zero gradient at v = 0)
                        if self._solve_condensed(z0, p, P, 1)[0] is None:
                            self.U = U_keep
                            break
                if self._untimed_startup:
                    t0 = time.perf_counter()
                if self.solver == "rti":
                    U_new, info = self._solve_condensed(z0, p, P, self.options.rti_iterations)
                else:
                    U_new, info = self._solve_ipopt(z0, p, P)
                elapsed = time.perf_counter() - t0
            except RuntimeError as err:  # casadi raises RuntimeError on evaluation errors
                U_new, info = None, {"status": f"error: {err}"[:200], "iterations": 0, "cost": float("nan")}
        ok = U_new is not None and bool(np.all(np.isfinite(U_new)))
        if ok and self.options.time_limit is not None and elapsed > self.options.time_limit:
            ok = False
            self.counters["slow"] += 1
            info["status"] = f"slow ({elapsed * 1e3:.1f} ms)"
        self._first = False
        self._untimed_startup = False
        if ok:
            self.U = U_new
            self._plan_valid = self.N
            u = self.spec.limits.project(self.U[: self.nu])
            stats["status"] = info["status"]
        else:
            self.counters["fallbacks"] += 1
            stats["fallback"] = True
            self.U, self.lam = U_prev, lam_prev
            self._x_ipopt = None
            self._lam_g = None
            self._first = True
            if self._plan_valid > 1:
                # self.U was shifted at the end of the previous call: it is the shifted previous plan
                self._plan_valid -= 1
                u = self.spec.limits.project(self.U[: self.nu])
                stats["status"] = f"fallback_shift ({info['status']})"
            else:
                self.counters["hover_fallbacks"] += 1
                self.U = np.tile(self.spec.limits.u_hover, self.N)
                self._plan_valid = 0
                u = self.spec.limits.u_hover.copy()
                stats["status"] = f"fallback_hover ({info['status']})"
        stats.update(solve_time=elapsed, iterations=info.get("iterations", 0), cost=info.get("cost", float("nan")),
                     fallbacks=self.counters["fallbacks"], hover_fallbacks=self.counters["hover_fallbacks"],
                     slow=self.counters["slow"])
        self.last_stats = stats
        self._advance()
        return u

    def _advance(self) -> None:
        """Warm start for the next step: shift plan, multipliers and iterate by one stage."""
        nu = self.nu
        self.U = np.concatenate([self.U[nu:], self.U[-nu:]])
        self.lam = np.concatenate([self.lam[1:], self.lam[-1:]])
        if self._x_ipopt is not None:
            nz, N = self.spec.nz, self.N
            Z = self._x_ipopt[: nz * N].reshape(N, nz)
            S = self._x_ipopt[self._nZ + self.nU:]
            Z = np.vstack([Z[1:], Z[-1:]])
            S = np.concatenate([S[1:], S[-1:]])
            self._x_ipopt = np.concatenate([Z.ravel(), self.U, S])

    def _solve_ipopt(self, z0, p, P):
        N, nz = self.N, self.spec.nz
        if self._x_ipopt is None:
            Z = np.tile(z0, N)
            self._x_ipopt = np.concatenate([Z, self.U, np.zeros(N)])
        args = dict(x0=self._x_ipopt, p=np.concatenate([z0, p, P.ravel(order="F")]), lbx=self._lbx,
                    ubx=self._ubx, lbg=self._lbg, ubg=self._ubg)
        if self._lam_g is not None:
            args["lam_g0"] = self._lam_g
        sol = self._nlp(**args)
        st = self._nlp.stats()
        x = np.asarray(sol["x"]).ravel()
        info = {"status": st.get("return_status", "?"), "iterations": st.get("iter_count", 0),
                "cost": float(sol["f"])}
        if not st.get("success", False):
            return None, info
        self._x_ipopt = x
        self._lam_g = np.asarray(sol["lam_g"]).ravel()
        return x[nz * N: nz * N + self.nU].copy(), info
