"""The Gauss-Newton C kernel (``codegen.gn_kernel``) against numpy: H = J^T J + C^T C and g = J^T r.

The kernel reads only the rows of each column below its first structural nonzero (``rs`` / ``cs``) and forms H in
4 x 4 tiles of columns; these tests use random blocks of the condensed QP's shape, sizes that are not multiples of
the tile or the vector width, and garbage above the structural zeros (which the kernel must never read).
"""

import ctypes

import numpy as np
import pytest

pytest.importorskip("casadi")

from baselines.nmpc import codegen  # noqa: E402

pytestmark = pytest.mark.skipif(codegen.find_compiler() is None, reason="needs a C compiler")


def _structured(rng, rows, n, per_stage, nu=4):
    """A column-major (rows x n) matrix whose column j is zero above row per_stage * (j // nu); the start rows."""
    starts = np.minimum(per_stage * (np.arange(n) // nu), rows).astype(np.int32)
    M = rng.standard_normal((rows, n))
    for j, s in enumerate(starts):
        M[:s, j] = 0.0
    return M, starts


def _kernel_result(kernel, J, r, rs, C, cs):
    """Run the kernel on copies of J and C whose structural zeros are overwritten with NaN (they must not be read)."""
    n = J.shape[1]
    Jg, Cg = J.copy(), C.copy()
    for j in range(n):
        Jg[: rs[j], j] = np.nan
        Cg[: cs[j], j] = np.nan
    Jf, Cf = np.asfortranarray(Jg).ravel(order="F"), np.asfortranarray(Cg).ravel(order="F")
    H, g = np.zeros(n * n), np.zeros(n)
    dp, ip = ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_int)
    kernel(J.shape[0], C.shape[0], n, Jf.ctypes.data_as(dp), r.ctypes.data_as(dp), rs.ctypes.data_as(ip),
           Cf.ctypes.data_as(dp), cs.ctypes.data_as(ip), H.ctypes.data_as(dp), g.ctypes.data_as(dp))
    return H.reshape(n, n, order="F"), g


@pytest.mark.parametrize("nr, nc, n, per_stage", [(243, 60, 80, 12), (243, 60, 80, 0), (57, 13, 18, 3),
                                                  (8, 3, 5, 2), (1, 1, 1, 0)])
def test_kernel_equals_normal_equations(nr, nc, n, per_stage):
    kernel = codegen.gn_kernel()
    assert kernel is not None
    rng = np.random.default_rng(nr * 1000 + n)
    J, rs = _structured(rng, nr, n, per_stage)
    C, cs = _structured(rng, nc, n, max(per_stage // 4, 0))
    r = rng.standard_normal(nr)
    H, g = _kernel_result(kernel, J, r, rs, C, cs)
    H_ref = J.T @ J + C.T @ C
    scale = 1.0 + np.abs(H_ref).max()
    np.testing.assert_allclose(H, H_ref, rtol=0, atol=1e-12 * scale)
    np.testing.assert_array_equal(H, H.T)
    np.testing.assert_allclose(g, J.T @ r, rtol=0, atol=1e-12 * (1.0 + np.abs(J.T @ r).max()))


# ------------------------------------------------------------------------------------ the condensed QP's data
def _reference_qp(rti, z0, p, P, W, lam):
    """H, g and the speed rows A from CasADi's own Jacobians of an independent single-shooting simulation
    (follower: H = J^T J + sum_k 2 lam_k Jv_k^T Jv_k in the QP's scaled step units)."""
    import casadi as ca

    spec, N, nu = rti.spec, rti.N, rti.nu
    U = ca.SX.sym("U", nu * N)
    z, res, vel = ca.DM(z0), [], []
    for k in range(N):
        u = rti._input_map(U[k * nu:(k + 1) * nu])
        res.append(spec.residual(z, u, p, P[:, k]))
        z = spec.dynamics(z, u, p, P[:, k])
        vel.append(z[3:6])
    res.append(spec.terminal(z, p, P[:, N]))
    r, v = ca.vertcat(*res), ca.vertcat(*vel)
    f = ca.Function("ref", [U], [r, ca.jacobian(r, U), v, ca.jacobian(v, U)])
    r_, J, v_, Jv = (np.array(x) for x in f(W))
    J, Jv = J * rti._scale, Jv * rti._scale
    H = J.T @ J
    A = np.zeros((N, nu * N))
    for k in range(N):
        Jk = Jv[3 * k:3 * k + 3]
        H += 2 * max(lam[k], 0.0) * Jk.T @ Jk
        A[k] = 2 * v_[3 * k:3 * k + 3, 0] @ Jk
    return H, J.T @ r_[:, 0], A


def _qp_inputs(rti):
    q = rti._qp["hard"].ins
    return q["h"].reshape(rti.nU, rti.nU, order="F").copy(), q["g"].copy(), q["a"].reshape(rti.N, rti.nU,
                                                                                           order="F").copy()


def test_condensed_qp_data_equals_casadi_jacobians():
    """The packed blocks, their unpacking (C kernel and numpy) and H, g, A against CasADi's Jacobians."""
    from baselines.nmpc import FollowerNmpc, NmpcWeights
    from formation_env.dynamics import QuadrotorParams, hover_state

    ctrl = FollowerNmpc(QuadrotorParams(), [0.0, -1.0, 0.0], NmpcWeights(q_A=1000.0))
    rti = ctrl.solver._rti
    assert rti._kernel is not None
    rng = np.random.default_rng(3)
    xi = hover_state((0.3, 1.35, 0.15))
    xi[3:6] = [0.4, -0.2, 0.1]
    ctrl.solve(xi, [0.2, -0.8, 0.1], [0.05, 0, 0], [0.05, 0, 0])  # a plan that is not hover
    e0 = ctrl.chi_hat - np.array([0.25, -0.9, 0.05])
    z0, p, P = np.concatenate([xi, e0]), np.r_[0.05, 0, 0, 0.05, 0, 0, ctrl.chi_hat], np.zeros((0, ctrl.horizon + 1))
    W = rti.to_w(ctrl.solver.U + 0.01 * rng.standard_normal(rti.nU))
    lam = rng.uniform(0.0, 2.0, rti.N)
    rti.set_problem(z0, p, P)
    rti._qp_data(W, lam)
    rti._hessian()
    H, g, A = _qp_inputs(rti)
    H_ref, g_ref, A_ref = _reference_qp(rti, z0, p, P, W, lam)
    np.testing.assert_allclose(H, H_ref, rtol=0, atol=1e-9 * np.abs(H_ref).max())
    np.testing.assert_allclose(g, g_ref, rtol=0, atol=1e-9 * np.abs(g_ref).max())
    np.testing.assert_allclose(A, A_ref, rtol=0, atol=1e-9 * np.abs(A_ref).max())
    rti._qp["hard"].ins["h"][:] = np.nan
    rti._hessian_numpy()
    H_np, g_np, A_np = _qp_inputs(rti)
    np.testing.assert_allclose(H_np, H, rtol=0, atol=1e-12 * np.abs(H).max())
    np.testing.assert_allclose(g_np, g, rtol=0, atol=1e-12 * np.abs(g).max())
    np.testing.assert_array_equal(A_np, A)
