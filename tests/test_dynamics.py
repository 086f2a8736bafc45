"""Physics against closed forms (eqs. 1-2)."""

import numpy as np
import pytest

from formation_env import dynamics as dyn
from formation_env.dynamics import QuadrotorParams

P = QuadrotorParams()


def axis_quat(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.array([*(np.sin(angle / 2) * axis), np.cos(angle / 2)])


def test_quaternion_derivative_is_hamilton_product():
    rng = np.random.default_rng(1)
    for _ in range(20):
        xi = dyn.hover_state()
        q = rng.normal(size=4)
        xi[dyn.QUAT] = q / np.linalg.norm(q)
        xi[dyn.OMEGA] = rng.normal(size=3)
        qdot = dyn.state_derivative(xi, np.zeros(4), P)[dyn.QUAT]
        expected = 0.5 * dyn.quat_multiply(xi[dyn.QUAT], np.array([*xi[dyn.OMEGA], 0.0]))  # composes rotations: below
        np.testing.assert_allclose(qdot, expected, atol=1e-14)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_rotation_matrix_known_angles(axis):
    angle = 0.3
    c, s = np.cos(angle), np.sin(angle)
    expected = {
        0: [[1, 0, 0], [0, c, -s], [0, s, c]],
        1: [[c, 0, s], [0, 1, 0], [-s, 0, c]],
        2: [[c, -s, 0], [s, c, 0], [0, 0, 1]],
    }[axis]
    q = axis_quat(np.eye(3)[axis], angle)
    np.testing.assert_allclose(dyn.rotation_matrix(q), expected, atol=1e-15)


def test_hover_equilibrium_stays_put():
    xi = dyn.hover_state((1.0, -2.0, 3.0))
    start = xi.copy()
    for _ in range(200):  # 10 s
        xi = dyn.step(xi, dyn.hover_input(P), P, 0.05)
    np.testing.assert_allclose(xi, start, atol=1e-6)


def test_free_fall():
    xi = dyn.hover_state((0.0, 0.0, 10.0))
    for _ in range(40):
        xi = dyn.step(xi, np.zeros(4), P, 0.05)
    t = 2.0
    assert xi[2] == pytest.approx(10.0 - 0.5 * P.gravity * t**2, abs=1e-9)
    assert xi[5] == pytest.approx(-P.gravity * t, abs=1e-9)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_constant_body_torque_spins_up_linearly(axis):
    tau = np.zeros(3)
    tau[axis] = 1e-3
    xi = dyn.hover_state()
    u = np.array([P.hover_thrust, *tau])
    for _ in range(10):
        xi = dyn.step(xi, u, P, 0.05)
    expected = tau / np.asarray(P.inertia) * 0.5
    np.testing.assert_allclose(xi[dyn.OMEGA], expected, atol=1e-12)


def test_pure_yaw_rotation_quaternion():
    xi = dyn.hover_state()
    rate = 0.7
    xi[dyn.OMEGA] = [0.0, 0.0, rate]
    u = dyn.hover_input(P)
    for _ in range(40):
        xi = dyn.step(xi, u, P, 0.05)
    np.testing.assert_allclose(xi[dyn.QUAT], axis_quat([0, 0, 1], rate * 2.0), atol=1e-10)
    np.testing.assert_allclose(xi[dyn.OMEGA], [0, 0, rate], atol=1e-14)


def test_rk4_convergence_order():
    rng = np.random.default_rng(0)
    xi = np.tile(dyn.hover_state(), (16, 1))
    xi[:, dyn.VEL] = rng.uniform(-0.2, 0.2, (16, 3))
    xi[:, dyn.OMEGA] = rng.uniform(-3, 3, (16, 3))
    u = np.column_stack([rng.uniform(0, P.thrust_max, 16), rng.uniform(-0.1, 0.1, (16, 2)),
                         rng.uniform(-0.01, 0.01, 16)])
    reference = dyn.step(xi, u, P, 0.05, substeps=256)
    errors = [np.abs(dyn.step(xi, u, P, 0.05, substeps=n) - reference).max() for n in (1, 2, 4)]
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all(orders > 3.5), orders  # classical RK4 is 4th order
    assert errors[1] < 1e-5  # the default RK4_SUBSTEPS = 2 is accurate enough (see dynamics docstring)
    assert dyn.RK4_SUBSTEPS == 2


def test_batched_over_leading_axes_matches_rows():
    rng = np.random.default_rng(3)
    xi = np.tile(dyn.hover_state(), (2, 3, 1))
    xi[..., dyn.OMEGA] = rng.normal(size=(2, 3, 3))
    u = np.broadcast_to(dyn.hover_input(P), (2, 3, 4))
    batched = dyn.step(xi, u, P, 0.05)
    for i in range(2):
        for j in range(3):
            np.testing.assert_array_equal(batched[i, j], dyn.step(xi[i, j], u[i, j], P, 0.05))


def test_quaternion_renormalised_every_step():
    rng = np.random.default_rng(4)
    xi = dyn.hover_state()
    for _ in range(500):
        u = np.array([P.hover_thrust, *rng.uniform(-2e-3, 2e-3, 2), rng.uniform(-0.01, 0.01)])
        xi = dyn.step(xi, u, P, 0.05)
        assert abs(np.linalg.norm(xi[dyn.QUAT]) - 1.0) < 1e-12


def test_params_validation():
    with pytest.raises(ValueError, match="mass"):
        QuadrotorParams(mass=-1.0)
    with pytest.raises(ValueError, match="inertia"):
        QuadrotorParams(inertia=(1.0, 2.0))
    assert QuadrotorParams().thrust_max == pytest.approx(4 * 9.81 * 0.68)
    with pytest.raises(ValueError, match="dt"):
        dyn.step(dyn.hover_state(), np.zeros(4), P, 0.0)


def test_quat_multiply_composes_rotations_for_rows_and_single_quaternions():
    from formation_env.dynamics import quat_multiply, rotation_matrix

    rng = np.random.default_rng(4)
    a, b = rng.normal(size=(2, 5, 4))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    rows = quat_multiply(a, b)
    for i in range(5):
        np.testing.assert_allclose(rotation_matrix(rows[i]), rotation_matrix(a[i]) @ rotation_matrix(b[i]), atol=1e-12)
        np.testing.assert_array_equal(quat_multiply(a[i], b[i]), rows[i])
