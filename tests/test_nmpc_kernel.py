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
