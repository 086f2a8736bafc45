"""The fast NMPC solver: a condensed Gauss-Newton SQP with a merit line search (``solver="rti"``).

Each control step starts from the shifted previous plan and takes one real-time iteration (SQP-RTI, Diehl et al.
2005): one Gauss-Newton QP in the 4N scaled input steps of the single-shooting (condensed) problem. The residual
Jacobian (forward sensitivities through the stage Jacobians), the constraint rows and the bounds come from
CasADi-generated C; H = J^T J (plus curvature) and g = J^T r from a small C kernel that uses J's block-triangular
structure (``codegen.gn_qp_kernel``); the dense QP is solved by DAQP through ``casadi.conic`` (speed rows hard; only
if that QP is infeasible, again with the N slacks). Two curvature terms are added to Gauss-Newton because plain
Gauss-Newton fails on them: the speed constraint's ``2 lambda_k Jv_k^T Jv_k`` (it drifts past v_max otherwise)
and, for the leader, the curvature of ||v_L|| in eq. 13 (see ``OcpSpec``).

Globalisation (``sqp``): a full Gauss-Newton step far from the last solution (a large yaw or tilt error, a new
start) can diverge while every QP reports success. Every step is therefore line-searched on the exact-penalty merit

    phi(U) = ||r(U)||^2 + 2 sum_k (rho1 s_k + rho2 s_k^2 / 2),   s_k = max(0, ||v_{k+1}||^2 - v_lim^2)

(the soft QP's own penalty: single shooting has no dynamics defects), backtracking from alpha = 1 until the
Armijo condition phi(U + alpha dU) <= phi(U) - eta alpha pred holds, pred being the decrease the QP model predicts.
One iteration is accepted as the real-time step when it is judged good: a full step (alpha = 1) whose actual
decrease matches the model's (ratio >= ``accept_ratio``) or which the model says is converged, and no speed
excess beyond the planning margin. Otherwise the SQP iterates (each step line-searched) until it converges or
reaches ``max_sqp_iterations``; the caller (``solver.OcpSolver``) escalates further when it does not converge.

Measured alternatives (this machine, follower, per QP): HPIPM on the multiple-shooting QP through
``casadi.conic`` converged in 7 interior-point iterations but cost 1.3-1.6 ms (0.13 ms per iteration plus
0.4 ms of interface), and needs ``inf`` lowered from 1e8 to converge; DAQP on the condensed QP with eq. 4's
polytope as 80 general rows cost 3.3 ms; with eq. 4 as a box (first a box at the iterate's thrust, now
exactly, in the coordinates w = (T, s_x, s_y, tau_z), tau_xy = T a_l / 4 s_xy) and only the N speed rows
general, 0.3-0.8 ms, and about half of that with the slacks dropped (the fast path
below; DAQP's cost is dominated by its O(n^3) set-up). numpy's multithreaded BLAS for J^T J was 4x slower than
single-threaded on the shared two cores, hence the assembly in C; CasADi's own sparse J^T J took 0.25 ms
(follower) where the first kernel took 0.1 ms.

Where the time goes, and what the QP data's structure saves (same-process A/B against the code
before, one nominal paper-2 follower / paper-5 leader state, medians of 3000 interleaved calls, the machine shared):
the QP data 256 -> 95 us (follower) and 539 -> 155 us (leader-5), H and g 94-101 -> 51-56 us (both), DAQP
about 130 us unchanged (now the largest part). What makes the difference, in ``_build_qp_data``:

* the products A_k S_k and Rz_k S_k go column by column through one generated function per stage-matrix sparsity
  (``_ColumnProducts``: unrolled over the nonzeros, the same sums in the same order as CasADi's sparse product,
  which spends most of its time on index arithmetic);
* the leader's mu = d cost / d s is differentiated through value-only stage functions (``_stage_function``);
* J, Jc and the speed rows leave packed, as their dense nonzero blocks (no transposes, no padding, no products with
  diag(scale): the input Jacobians are taken in the scaled units), and ``codegen.gn_qp_kernel`` unpacks them;
* the sensitivities leave out the position (``_live_states``), and the input-only residual rows (e_u) stay out of
  J's dense column tails (one 4 x 4 block each instead of a third of the rows of every product);
* the kernel forms H in 4 x 4 column tiles on 2-wide vectors;
* [A B] of the RK4 step is one reverse-mode Jacobian (22 % fewer operations than forward mode).
"""

from __future__ import annotations

import ctypes
import math
import time
import warnings
from dataclasses import dataclass

import casadi as ca
import numpy as np

from baselines.nmpc.buffers import BufferedFunction
from baselines.nmpc.codegen import GnQpArgs, compile_function, gn_qp_kernel
from baselines.nmpc.model import INPUT_DIM
from baselines.nmpc.ocp import OcpSpec, SolverOptions


def _packed(blocks: list[tuple[int, int, int, list]]) -> tuple[ca.MX, np.ndarray]:
    """Blocks (first row, rows, first column, [column-major parts side by side]) as one vector of their dense
    nonzeros, and the table (first row, rows, first column, columns) per block that ``codegen.gn_qp_kernel`` /
    ``_unpack_index`` read."""
    vectors, table = [], []
    for row0, rows, col0, parts in blocks:
        vectors += [ca.vec(ca.densify(part)) for part in parts]
        table.append((row0, rows, col0, sum(part.shape[1] for part in parts)))
    return ca.vertcat(*vectors) if vectors else ca.MX(0, 1), np.ascontiguousarray(table, dtype=np.int32).reshape(-1, 4)


def _stage_function(name: str, inputs: list, values: list, jacobians: list, split: bool):
    """``(*inputs) -> (*values, *jacobians)`` as one Function, or (``split``) as a wrapper of two, one for the values
    and one for the Jacobians: the reverse-mode derivative of the values (``mu`` = d cost / d s of the leader)
    then runs through the values alone, where that of the joint function would differentiate the Jacobians as
    well (with zero seeds, at the cost of a second-order sweep through the RK4 integrator)."""
    if not split:
        return ca.Function(name, inputs, [*values, *jacobians])
    value_f = ca.Function(f"{name}_value", inputs, values)
    jacobian_f = ca.Function(f"{name}_jac", inputs, jacobians)

    def call(*args):
        return (*value_f.call(list(args)), *jacobian_f.call(list(args)))
    return call


class _ColumnProducts:
    """M X for a stage matrix M (fixed sparsity) and a dense X, as a loop over X's columns of one generated function
    of M's sparsity (``map``, M shared): each column product is unrolled over M's nonzeros, where the generic
    sparse product (``casadi_mtimes``) spends most of its time on index arithmetic. Same sums in the same order."""

    def __init__(self):
        self._column: dict[tuple, ca.Function] = {}
        self._maps: dict[tuple, ca.Function] = {}

    def __call__(self, M: ca.MX, X: ca.MX) -> ca.MX:
        sp = M.sparsity()
        key = (sp.size1(), sp.size2(), tuple(sp.colind()), tuple(sp.row()))
        if key not in self._column:
            Ms, x = ca.SX.sym("M", sp), ca.SX.sym("x", sp.size2())
            self._column[key] = ca.Function(f"col{len(self._column)}", [Ms, x], [ca.mtimes(Ms, x)])
        n = X.shape[1]
        if (key, n) not in self._maps:
            self._maps[key, n] = self._column[key].map(n, [True, False], [False])
        return self._maps[key, n](M, X)


def _live_states(A: ca.SX, outputs: list[ca.SX], needed) -> list[int]:
    """The states whose sensitivities the condensed QP needs: those that the ``outputs`` (Jacobians by the state)
    or the ``needed`` states depend on, directly or through the dynamics (``A`` = d z_next / d z), in order.

    The others (the position, which no cost, constraint or other state depends on) have exactly zero effect on J,
    the curvature rows and the speed rows; leaving them out of the forward sensitivities S_k = d z_k / dU removes
    their rows from every product A_k S_k."""
    dep_a = np.array(ca.DM(A.sparsity(), 1)) != 0  # dep_a[i, j]: z_next[i] depends on z[j]
    live = set(needed)
    for jac in outputs:
        live |= set(np.flatnonzero((np.array(ca.DM(jac.sparsity(), 1)) != 0).any(axis=0)).tolist())
    while True:
        grown = live | set(np.flatnonzero(dep_a[sorted(live)].any(axis=0)).tolist())
        if grown == live:
            return sorted(live)
        live = grown


def _unpack_index(table: np.ndarray, ld: int) -> np.ndarray:
    """Flat column-major indices (leading dimension ``ld``) of the packed blocks' entries, in packed order."""
    index = [(row0 + np.arange(rows))[None, :] + ld * (col0 + np.arange(cols))[:, None]
             for row0, rows, col0, cols in table]
    return np.concatenate([i.ravel() for i in index]) if index else np.zeros(0, dtype=np.intp)


@dataclass
class SqpResult:
    """Outcome of ``CondensedRti.sqp`` for one control step.

    Attributes:
        U: the plan after the last accepted step (physical inputs, N * 4); the start plan if no step was taken.
        lam: speed-row multipliers after the last accepted step.
        converged: the last step passed the judge (see the module docstring).
        iterations: QP iterations taken.
        reason: why it is not converged ("" when converged).
        merit_start, merit: phi at the start plan (the shifted previous plan) and at ``U``.
        cost: ||r(U)||^2 (the predicted cost of the plan, without the speed penalty).
        speed_excess: max_k ||v_{k+1}|| - v_max over the plan [m/s] (positive: the plan violates eq. 3).
        alpha: the last step length; step_inf: max |dU / u_scale| of the last step; ratio: its actual over
            predicted merit decrease; pred: its predicted decrease; soft_qps: QPs that needed the slacks.
        budget_stop: the iterations stopped at ``cpu_deadline`` (the real-time budget).
    """

    U: np.ndarray
    lam: np.ndarray
    converged: bool
    iterations: int
    reason: str
    merit_start: float
    merit: float
    cost: float
    speed_excess: float
    alpha: float = 1.0
    step_inf: float = 0.0
    ratio: float = 1.0
    pred: float = 0.0
    soft_qps: int = 0
    budget_stop: bool = False


class CondensedRti:
    """The condensed Gauss-Newton QP of an ``OcpSpec`` and its globalised SQP (see the module docstring).

    Args:
        spec: the OCP.
        options: solver options (QP plugin, slack weights, line search and judge settings).
        speed_limit: the planned speed limit v_lim [m/s] (v_max less the margin).
        compiled: compile the generated functions to C.
        build_info: dict that receives build statistics (compile times, cache hits).
    """

    def __init__(self, spec: OcpSpec, options: SolverOptions, speed_limit: float, compiled: bool,
                 build_info: dict):
        self.spec, self.options, self.speed_limit = spec, options, float(speed_limit)
        self._limit_sq = self.speed_limit ** 2
        self.N, self.nu = spec.horizon, INPUT_DIM
        self.nU = self.N * self.nu
        self.compiled = compiled
        lim = spec.limits
        # decision variables w = (T, s_x, s_y, tau_z) per stage, u = (T, T a_l / 4 s_x, T a_l / 4 s_y, tau_z):
        # eq. 4's polytope |tau_xy| <= T a_l / 4 is exactly the box |s| <= 1, 0 <= T <= T_max (``_input_map``)
        self._lb_w = np.array([0.0, -1.0, -1.0, -lim.tau_z_max])
        self._ub_w = np.array([lim.thrust_max, 1.0, 1.0, lim.tau_z_max])
        self._scale = np.tile([lim.hover_thrust, 1.0, 1.0, lim.tau_z_max], self.N)
        self._lb_all, self._ub_all = np.tile(self._lb_w, self.N), np.tile(self._ub_w, self.N)
        self._lb_u_all, self._ub_u_all = np.tile(lim.lbu, self.N), np.tile(lim.ubu, self.N)
        qp_data, merit = self._build_qp_data(), self._build_merit()
        if self.compiled:
            try:
                qp_data = compile_function(qp_data, build_info)
                merit = compile_function(merit, {})
            except RuntimeError as err:  # pragma: no cover - depends on the machine
                warnings.warn(f"{err}; running the RTI in CasADi's virtual machine", stacklevel=3)
                self.compiled = False
        self._data = BufferedFunction(qp_data)
        shared = {name: self._data.ins[name] for name in ("z0", "p", "P")}
        self._merit = BufferedFunction(merit, shared)
        # the dense J, Jc and speed rows A (N x nU, the hard QP's "a") that the packed blocks are unpacked into;
        # their structural zeros are never written
        self._dense = {"J": np.zeros(self._nr * self.nU), "Jc": np.zeros(self._nc * self.nU),
                       "a": np.zeros(self.N * self.nU), "Jh": np.zeros(self._nh * self.nU)}
        self._build_qps()
        self._kernel = gn_qp_kernel(build_info) if self.compiled else None
        self._kargs = self._kernel_args() if self._kernel is not None else None
        self._unpack: dict[str, np.ndarray] | None = None  # numpy: the packed blocks' places (built on first use)

    def _kernel_args(self) -> ctypes.pointer:
        """A pointer to the ``GnQpArgs`` of this problem (the buffers are only ever written in place)."""
        ptr, dbl, cint = ctypes.POINTER, ctypes.c_double, ctypes.c_int
        out, dense, h = self._data.outs, self._dense, self._qp["hard"].ins

        def ints(a):
            return a.ctypes.data_as(ptr(cint))

        def dbls(a):
            return a.ctypes.data_as(ptr(dbl))

        args = GnQpArgs(nr=self._nr, nc=self._nc, n=self.nU, na=self.N, nbj=len(self._jtable),
                        nbc=len(self._ctable), nba=len(self._atable), nbh=len(self._htable),
                        tj=ints(self._jtable), tc=ints(self._ctable), ta=ints(self._atable), th=ints(self._htable),
                        rs=ints(self._rs), cs=ints(self._cs), Jp=dbls(out["Jb"]), Cp=dbls(out["Jcb"]),
                        Ap=dbls(out["ab"]), Hp=dbls(out["Jhb"]), r=dbls(out["r"]), rh=dbls(out["rh"]),
                        J=dbls(dense["J"]), C=dbls(dense["Jc"]), A=dbls(dense["a"]), H=dbls(h["h"]), g=dbls(h["g"]))
        self._kargs_keep = args  # the pointer does not keep the structure alive
        return ctypes.pointer(args)

    # ------------------------------------------------------------------------------------------------ inputs
    def _input_map(self, w):
        """u(w) = (T, T a_l / 4 s_x, T a_l / 4 s_y, tau_z) for w = (T, s_x, s_y, tau_z) (CasADi, one stage)."""
        lever = self.spec.limits.lever
        return ca.vertcat(w[0], lever * w[0] * w[1], lever * w[0] * w[2], w[3])

    def to_w(self, U: np.ndarray) -> np.ndarray:
        """Physical plan (N * 4) -> w coordinates, projected into the box (i.e. U into eq. 4's set)."""
        lim = self.spec.limits
        W = np.maximum(np.asarray(U, dtype=np.float64), self._lb_u_all)
        np.minimum(W, self._ub_u_all, out=W)
        plan = W.reshape(-1, INPUT_DIM)  # a view: the thrust is clipped, the torques are divided in place
        bound = np.maximum(plan[:, 0] * lim.lever, 1e-12)[:, None]
        s = plan[:, 1:3] / bound
        np.minimum(np.maximum(s, -1.0, out=s), 1.0, out=s)
        plan[:, 1:3] = s
        return W

    def to_u(self, W: np.ndarray) -> np.ndarray:
        """w coordinates (N * 4) -> physical plan (inside eq. 4's set)."""
        plan = np.asarray(W, dtype=np.float64).reshape(-1, INPUT_DIM)
        U = plan.copy()
        U[:, 1:3] *= (plan[:, 0] * self.spec.limits.lever)[:, None]
        return U.reshape(-1)

    # ------------------------------------------------------------------------------------------------ build
    def _build_qp_data(self) -> ca.Function:
        """The condensed QP data at a plan U: Jacobians, residuals, speed rows and the box of eq. 4.

        The plan is in w coordinates (``_input_map``), where eq. 4 is a box; QP variables dW / scale (N nu),
        scale = (m g, 1, 1, tau_z_max). Forward sensitivities through the stage Jacobians give the residual
        Jacobian J and the velocity Jacobians Jv_k; H = J^T J + sum_k Jv_k^T W_k Jv_k (Gauss-Newton plus the exact
        curvature of the speed constraint and of eq. 13's speed), g = J^T r, the linearised speed rows
        2 v_k^T Jv_k dU <= v_lim^2 - ||v_k||^2, and eq. 4 exactly, as the box of w.
        """
        spec, N, nu = self.spec, self.N, self.nu
        nz = spec.nz
        z = ca.SX.sym("z", nz)
        w = ca.SX.sym("w", nu)
        u = self._input_map(w)
        ps = ca.SX.sym("p", spec.n_p)
        pk = ca.SX.sym("pk", spec.n_pk)
        eps = spec.speed_smoothing
        ds = ca.SX.sym("ds", 1)
        if eps is not None:  # speed enters only through s = ||v||_eps (+ ds, to differentiate the cost by s)
            zn = spec.dynamics_s(z, u, ps, pk, ca.sqrt(ca.dot(z[3:6], z[3:6]) + eps ** 2) + ds)
        else:
            zn = spec.dynamics(z, u, ps, pk)
        # the input Jacobians are taken in the QP's scaled step units (columns times the stage's scale), so the
        # sensitivities, J, the curvature and the speed rows come out scaled without a product with diag(scale)
        dw = ca.diag(ca.DM(self._scale[:nu]))
        r = spec.residual(z, u, ps, pk)
        rN = spec.terminal(z, ps, pk)
        # the sensitivities are propagated only for the states that matter (see ``_live_states``: not the position)
        live = _live_states(ca.jacobian(zn, z), [ca.jacobian(r, z), ca.jacobian(rN, z)], range(3, 6))
        zl, znl = z[live], zn[live]
        iv = live.index(3)  # v = z[3:6] is rows iv .. iv + 2 of the sensitivities
        # [A B] in one reverse-mode sweep per live state: about 22 % fewer operations than forward mode through the
        # RK4 substeps (6,910 against 8,925 for the follower, 7,433 against 9,532 for the leader-5)
        AB = ca.jacobian(znl, ca.vertcat(zl, w), {"allow_forward": False})
        fj = _stage_function("fj", [z, w, ps, pk, ds], [zn], [AB[:, :len(live)], ca.mtimes(AB[:, len(live):], dw)],
                             split=eps is not None)
        # residual rows that depend on the state ("state rows") and those that depend on the input alone (e_u):
        # the latter touch only their own stage's columns of J, so they are kept out of J (whose columns are
        # dense tails) and added to H as one small block per stage
        on_state = (np.array(ca.DM(ca.jacobian(r, z).sparsity(), 1)) != 0).any(axis=1)
        rows_z, rows_u = np.flatnonzero(on_state).tolist(), np.flatnonzero(~on_state).tolist()
        rz, ru = r[rows_z], r[rows_u]
        rj = _stage_function("rj", [z, w, ps, pk], [r], [ca.jacobian(rz, zl), ca.mtimes(ca.jacobian(rz, w), dw),
                                                          ca.mtimes(ca.jacobian(ru, w), dw)], split=eps is not None)
        tj = _stage_function("tj", [z, ps, pk], [rN], [ca.jacobian(rN, zl)], split=eps is not None)
        z0 = ca.MX.sym("z0", nz)
        U = ca.MX.sym("U", nu * N)
        p = ca.MX.sym("p", spec.n_p)
        P = ca.MX.sym("P", spec.n_pk, N + 1)
        lam = ca.MX.sym("lam", N)
        dS = ca.MX.sym("dS", N)
        scale = ca.DM(self._scale)
        res, res_z, res_u, jblocks, hblocks, ablocks, cval, cblocks, jvs, vs = [], [], [], [], [], [], [], [], [], []
        nrz, nru = len(rows_z), len(rows_u)
        zk = z0
        S = None  # d z_k / dU of the live states, dense
        row = 0
        by_columns = _ColumnProducts()
        for k in range(N):
            uk = U[k * nu:(k + 1) * nu]
            rk, Rz, Ru, Ruu = rj(zk, uk, p, P[:, k])
            # stage k's state rows of J: [Rz_k S_k, Ru_k] (its columns 0 .. nu (k + 1) - 1; zero to the right);
            # its input-only rows: Ruu_k in columns nu k .. nu (k + 1) - 1
            parts = [Ru] if S is None else [by_columns(Rz, S), Ru]
            res.append(rk)
            res_z.append(rk[rows_z])
            res_u.append(rk[rows_u])
            jblocks.append((row, nrz, 0, parts))
            if nru:
                hblocks.append((nru * k, nru, nu * k, [Ruu]))
            row += nrz
            zk, A, B = fj(zk, uk, p, P[:, k], dS[k])
            S = ca.densify(B) if S is None else ca.horzcat(by_columns(A, S), ca.densify(B))
            v = zk[3:6]
            Jv = S[iv:iv + 3, :]  # d v_{k+1} / dU: 3 x nu (k + 1)
            cval.append(ca.dot(v, v))
            ablocks.append((k, 1, 0, [ca.mac(2 * v.T, Jv, ca.MX.zeros(1, Jv.shape[1]))]))
            vs.append(v)
            jvs.append(Jv)
        rN_, RzN = tj(zk, p, P[:, N])
        res.append(rN_)
        jblocks.append((row, rN_.shape[0], 0, [by_columns(RzN, S)]))
        r_all = ca.vertcat(*res)  # the residuals in their order (for the cost and mu)
        r_state = ca.vertcat(*res_z, rN_)  # in the order of J's rows
        r_input = ca.vertcat(*res_u)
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
                cblocks.append((3 * k, 3, 0, [ca.sqrt(a_k) * Jv]))
                continue
            rho2 = ca.dot(v, v) + eps ** 2
            b_k = 0.5 * ca.fmax(mu[k + 1], 0) / ca.sqrt(rho2)
            c1 = ca.sqrt(a_k + b_k)
            c_par = ca.sqrt(a_k + b_k * eps ** 2 / rho2)  # eigenvalue^(1/2) along v
            c2 = -b_k / (rho2 * (c_par + c1) + 1e-30)  # (c_par - c1) / ||v||^2, cancellation-free
            L = c1 * ca.MX.eye(3) + c2 * ca.mtimes(v, v.T)
            cblocks.append((3 * k, 3, 0, [ca.mac(L, Jv, ca.MX.zeros(3, Jv.shape[1]))]))
        # J, Jc and the speed rows leave packed: their nonzero blocks one after the other, each dense column-major
        # (no transposes, no padding); the kernel (codegen.gn_qp_kernel) unpacks them into the dense matrices the
        # QP reads (whose structural zeros are never written) and forms H and g (see ``_hessian``).
        Jb, self._jtable = _packed(jblocks)
        Jcb, self._ctable = _packed(cblocks)
        Ab, self._atable = _packed(ablocks)
        Jhb, self._htable = _packed(hblocks)
        uba = self.speed_limit ** 2 - ca.vertcat(*cval)
        # eq. 4 is the box lb_w <= w <= ub_w in these coordinates: in scaled step units
        lbx = (ca.DM(np.tile(self._lb_w, N)) - U) / scale
        ubx = (ca.DM(np.tile(self._ub_w, N)) - U) / scale
        # evaluate at dS = 0 (dS only exists to differentiate the cost by the smoothed speed)
        Jb, Jcb, Ab, Jhb, uba, lbx, ubx, r_all, r_state, r_input = ca.substitute(
            [Jb, Jcb, Ab, Jhb, uba, lbx, ubx, r_all, r_state, r_input], [dS], [ca.MX(N, 1)])
        # H = J^T J + Jc^T Jc and g = J^T r use the block-lower-triangular structure: column j (input stage
        # j // 4) is zero above row rs[j] (resp. cs[j]), so every entry of H is one contiguous dot product.
        nr_stage = nrz
        self._nr, self._nc, self._nh = r_state.shape[0], 3 * N, nru * N
        stage_of_col = np.arange(nu * N) // nu
        self._rs = np.ascontiguousarray(stage_of_col * nr_stage, dtype=np.int32)
        self._cs = np.ascontiguousarray(stage_of_col * 3, dtype=np.int32)
        return ca.Function(f"{spec.name}_ss", [z0, U, p, P, lam],
                           [Jb, Jcb, r_state, Ab, Jhb, r_input, uba, lbx, ubx, ca.dot(r_all, r_all)],
                           ["z0", "U", "p", "P", "lam"],
                           ["Jb", "Jcb", "r", "ab", "Jhb", "rh", "uba", "lbx", "ubx", "cost"])

    def _build_merit(self) -> ca.Function:
        """phi's parts at a plan U, without derivatives: the cost ||r||^2 and the predicted ||v_{k+1}||^2."""
        spec, N, nu = self.spec, self.N, self.nu
        z0 = ca.SX.sym("z0", spec.nz)
        U = ca.SX.sym("U", nu * N)
        p = ca.SX.sym("p", spec.n_p)
        P = ca.SX.sym("P", spec.n_pk, N + 1)
        zk, cost, vsq = z0, 0, []
        for k in range(N):
            uk = self._input_map(U[k * nu:(k + 1) * nu])
            rk = spec.residual(zk, uk, p, P[:, k])
            cost += ca.dot(rk, rk)
            zk = spec.dynamics(zk, uk, p, P[:, k])
            vsq.append(ca.dot(zk[3:6], zk[3:6]))
        rN = spec.terminal(zk, p, P[:, N])
        cost += ca.dot(rN, rN)
        return ca.Function(f"{spec.name}_merit", [z0, U, p, P], [cost, ca.vertcat(*vsq)],
                           ["z0", "U", "p", "P"], ["cost", "vsq"])

    def _build_qps(self) -> None:
        """DAQP through ``casadi.conic``: the hard QP (speed rows as constraints, nU variables) and, for when it is
        infeasible (the speed cannot be brought under the limit in time), the soft QP with one slack per stage
        (nU + N variables; penalty rho1 s + rho2 s^2 / 2, exact for multipliers below rho1)."""
        N, nU, o = self.N, self.nU, self.options
        nw = nU + N
        opts = {"error_on_fail": False}
        hard = ca.conic("qp_hard", o.qp_solver, {"h": ca.Sparsity.dense(nU, nU), "a": ca.Sparsity.dense(N, nU)}, opts)
        soft = ca.conic("qp_soft", o.qp_solver, {"h": ca.Sparsity.dense(nw, nw), "a": ca.Sparsity.dense(N, nw)}, opts)
        out = self._data.outs
        hard_in = {name: out[name] for name in ("uba", "lbx", "ubx")}
        hard_in["a"] = self._dense["a"]
        hard_in.update(h=np.zeros(nU * nU), g=np.zeros(nU), lba=np.full(N, -np.inf))
        soft_in = {"h": np.zeros(nw * nw), "g": np.zeros(nw), "a": np.zeros(N * nw), "uba": np.zeros(N),
                   "lba": np.full(N, -np.inf), "lbx": np.zeros(nw), "ubx": np.zeros(nw)}
        self._qp = {"hard": BufferedFunction(hard, hard_in), "soft": BufferedFunction(soft, soft_in)}

    # ------------------------------------------------------------------------------------------------ runtime
    def penalty(self, vsq: np.ndarray) -> float:
        """The merit's speed penalty 2 sum_k (rho1 s_k + rho2 s_k^2 / 2), s_k = max(0, ||v_{k+1}||^2 - v_lim^2)."""
        if vsq.max() <= self._limit_sq:  # the usual case: inside the limit (NaN goes on, and gives NaN)
            return 0.0
        s = np.maximum(vsq - self._limit_sq, 0.0)
        return float(2.0 * (self.options.slack_l1 * s.sum() + 0.5 * self.options.slack_l2 * (s @ s)))

    def set_problem(self, z0: np.ndarray, p: np.ndarray, P: np.ndarray) -> None:
        """The initial state and the parameters of this control step (shared by every evaluation)."""
        ins = self._data.ins
        ins["z0"][:] = z0
        ins["p"][:] = p
        ins["P"][:] = P.ravel(order="F")

    def merit(self, U: np.ndarray) -> tuple[float, float, np.ndarray]:
        """(phi, cost, predicted ||v||^2 per stage) of plan U (w coordinates) for the problem of ``set_problem``."""
        self._merit.ins["U"][:] = U
        out = self._merit()
        cost = float(out["cost"][0])
        return cost + self.penalty(out["vsq"]), cost, out["vsq"]

    def _hessian(self) -> None:
        """Unpack J, Jc and the speed rows A (into the hard QP's "a"); H = J^T J + Jc^T Jc and g = J^T r into the
        hard QP's inputs (C kernel, or numpy without a compiler)."""
        if self._kernel is not None:
            self._kernel(self._kargs)
        else:
            self._hessian_numpy()

    def _hessian_numpy(self) -> None:
        """``_hessian`` in numpy (no compiler or no kernel)."""
        out, dense, nU, q = self._data.outs, self._dense, self.nU, self._qp["hard"].ins
        if self._unpack is None:
            self._unpack = {"J": _unpack_index(self._jtable, self._nr), "Jc": _unpack_index(self._ctable, self._nc),
                            "a": _unpack_index(self._atable, self.N), "Jh": _unpack_index(self._htable, self._nh)}
        for name, packed in (("J", "Jb"), ("Jc", "Jcb"), ("a", "ab"), ("Jh", "Jhb")):
            dense[name][self._unpack[name]] = out[packed]
        J = dense["J"].reshape(nU, self._nr).T
        Jc = dense["Jc"].reshape(nU, self._nc).T
        Jh = dense["Jh"].reshape(nU, self._nh).T
        q["h"][:] = (J.T @ J + Jc.T @ Jc + Jh.T @ Jh).ravel(order="F")
        q["g"][:] = J.T @ out["r"] + Jh.T @ out["rh"]

    def _fill_soft(self) -> None:
        nU, N, o = self.nU, self.N, self.options
        nw = nU + N
        out, hard, q = self._data.outs, self._qp["hard"].ins, self._qp["soft"].ins
        H = q["h"].reshape(nw, nw, order="F")  # views into the buffers
        A = q["a"].reshape(N, nw, order="F")
        H[:nU, :nU] = hard["h"].reshape(nU, nU, order="F")
        H[nU:, nU:] = np.eye(N) * o.slack_l2
        q["g"][:nU] = hard["g"]
        q["g"][nU:] = o.slack_l1
        A[:, :nU] = self._dense["a"].reshape(N, nU, order="F")
        A[:, nU:] = -np.eye(N)
        q["uba"][:] = out["uba"]
        q["lbx"][:nU] = out["lbx"]
        q["ubx"][:nU] = out["ubx"]
        q["lbx"][nU:] = 0.0
        q["ubx"][nU:] = np.inf

    def _qp_step(self, key: str) -> tuple[np.ndarray, np.ndarray, float] | None:
        """Solve one QP; (x, lam_a, objective) or None when it failed or returned non-finite values."""
        qp = self._qp[key]
        out = qp()
        if not (np.isfinite(out["x"]).all() and qp.stats().get("success", True)):
            return None
        return out["x"], out["lam_a"], float(out["cost"][0])

    def _qp_data(self, U: np.ndarray, lam: np.ndarray) -> tuple[float, np.ndarray]:
        """Evaluate the QP data at U; returns (cost, predicted ||v||^2 per stage)."""
        ins = self._data.ins
        ins["U"][:] = U
        ins["lam"][:] = lam
        out = self._data()
        return float(out["cost"][0]), self._limit_sq - out["uba"]

    def iterate(self, U: np.ndarray, lam: np.ndarray, line_search: bool = True) -> dict | None:
        """One line-searched Gauss-Newton step from plan U (w coordinates; problem from ``set_problem``).

        The QP has hard speed rows when the plan keeps the speed limit, else the slacks: then dU = 0 is feasible
        and the model's decrease of phi is never negative. Returns None when the QP failed, else a dict with the
        new plan ``U``, multipliers ``lam``, ``alpha`` (0: no step taken), ``phi0`` / ``phi`` (merit before /
        after), ``pred`` (model decrease of the full step), ``ratio`` (actual / predicted decrease),
        ``step_inf``, ``vsq`` and ``cost`` (after), ``soft``, ``converged`` (the model predicts a decrease below
        ``kkt_tol`` (1 + phi0)) and ``accepted`` (a step with sufficient decrease, or a converged null step).
        """
        o = self.options
        cost0, vsq0 = self._qp_data(U, lam)
        phi0 = cost0 + self.penalty(vsq0)
        self._hessian()
        soft = bool(vsq0.max() > self._limit_sq)
        step = None if soft else self._qp_step("hard")
        if step is None:  # over the limit, or the hard rows are infeasible: the soft QP (exact penalty)
            soft = True
            self._fill_soft()
            step = self._qp_step("soft")
            if step is None:
                return None
        x, lam_qp, objective = step
        dU = x[: self.nU] * self._scale
        # model of phi after the full step: cost + 2 * (QP objective) (the QP objective is half the cost model,
        # and includes half the slack penalty for the soft QP; the hard QP's linearised speed rows hold)
        pred = max(phi0 - (cost0 + 2.0 * objective), 0.0)
        tol = 1e-12 * (1.0 + abs(phi0))
        converged = pred <= o.kkt_tol * (1.0 + abs(phi0))
        alpha, accepted = 1.0, False
        while True:
            U_try = U + dU if alpha == 1.0 else U + alpha * dU
            np.minimum(np.maximum(U_try, self._lb_all, out=U_try), self._ub_all, out=U_try)  # DAQP's box, rounding
            phi, cost, vsq = self.merit(U_try)
            if np.isfinite(phi) and (not line_search or phi <= phi0 - o.armijo * alpha * pred + tol):
                accepted = True
                break
            if converged:  # stationary: no decrease left to find
                break
            alpha *= 0.5
            if alpha < o.min_step:
                break
        if not accepted:
            result = {"U": U, "lam": lam, "alpha": 0.0, "phi": phi0, "ratio": 0.0, "step_inf": 0.0, "vsq": vsq0,
                      "cost": cost0}
            accepted = converged
        else:
            ratio = (phi0 - phi) / (alpha * pred) if pred > tol else 1.0
            result = {"U": U_try, "lam": np.maximum(lam + alpha * (lam_qp[: self.N] - lam), 0.0), "alpha": alpha,
                      "phi": phi, "ratio": float(ratio), "step_inf": alpha * float(np.abs(x[: self.nU]).max()),
                      "vsq": vsq, "cost": cost}
        result.update(phi0=phi0, pred=pred, soft=soft, converged=converged, accepted=accepted)
        return result

    def speed_excess(self, vsq: np.ndarray) -> float:
        """max_k ||v_{k+1}|| - v_max of a plan [m/s] (negative: inside the speed limit of eq. 3)."""
        return math.sqrt(max(float(vsq.max()), 0.0)) - self.spec.v_max

    def _trusted(self, it: dict) -> bool:
        """The judge of a single real-time iteration: converged, or a full step that the model predicted and that
        keeps the speed within the planning margin."""
        o = self.options
        within = self.speed_excess(it["vsq"]) <= o.speed_margin * self.spec.v_max
        return it["converged"] or (it["alpha"] == 1.0 and it["ratio"] >= o.accept_ratio and within)

    @staticmethod
    def _past(deadline: float | None, cpu_deadline: float | None) -> bool:
        return ((deadline is not None and time.perf_counter() > deadline)
                or (cpu_deadline is not None and time.process_time() > cpu_deadline))

    def sqp(self, z0: np.ndarray, p: np.ndarray, P: np.ndarray, U: np.ndarray, lam: np.ndarray,
            max_iterations: int, deadline: float | None = None, cpu_deadline: float | None = None
            ) -> SqpResult | None:
        """Globalised SQP from plan U: the real-time iteration alone if the judge trusts it, else more
        line-searched iterations until converged, ``max_iterations``, a failed line search, ``deadline`` (a
        ``time.perf_counter()`` value) or ``cpu_deadline`` (a ``time.process_time()`` value: the real-time budget).
        None when the first QP fails."""
        o = self.options
        self.set_problem(z0, p, P)
        it = self.iterate(self.to_w(U), lam, o.line_search)
        if it is None:
            return None
        first, n, soft = it, 1, int(it["soft"])
        good = self._trusted(it)
        while not good and it["accepted"] and n < max_iterations:
            if self._past(deadline, cpu_deadline):
                break
            nxt = self.iterate(it["U"], it["lam"], o.line_search)
            if nxt is None:
                break
            it, n, soft = nxt, n + 1, soft + int(nxt["soft"])
            good = it["converged"]
        reason, budget_stop = "", False
        if not good:
            if not it["accepted"]:
                reason = f"line search found no decrease (iteration {n})"
            elif deadline is not None and time.perf_counter() > deadline:
                reason = f"time limit reached after {n} iterations"
            elif cpu_deadline is not None and time.process_time() > cpu_deadline:
                reason, budget_stop = f"budget reached after {n} iterations", True
            else:
                reason = f"not converged after {n} iterations (predicted decrease {it['pred']:.3g})"
        return SqpResult(U=self.to_u(it["U"]), lam=it["lam"].copy(), converged=good, iterations=n, reason=reason,
                         merit_start=first["phi0"], merit=it["phi"], cost=it["cost"],
                         speed_excess=self.speed_excess(it["vsq"]), alpha=it["alpha"], step_inf=it["step_inf"],
                         ratio=it["ratio"], pred=it["pred"], soft_qps=soft,
                         budget_stop=budget_stop)
