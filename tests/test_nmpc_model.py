"""The CasADi view of the quadrotor (baselines.nmpc.model) is pinned to the env's numpy/numba simulator."""

import numpy as np
import pytest

ca = pytest.importorskip("casadi")

from baselines.nmpc import model  # noqa: E402
from formation_env import dynamics, rewards  # noqa: E402


def _random_states_inputs(rng, n, params):
    xi = np.zeros((n, 13))
    xi[:, 0:3] = rng.uniform(-2, 2, (n, 3))
    xi[:, 3:6] = rng.uniform(-0.5, 0.5, (n, 3))
    q = rng.normal(size=(n, 4))
    xi[:, 6:10] = q / np.linalg.norm(q, axis=1, keepdims=True)
    xi[:, 10:13] = rng.uniform(-3, 3, (n, 3))
    thrust = rng.uniform(0, params.thrust_max, n)
    tau_xy = rng.uniform(-1, 1, (n, 2)) * thrust[:, None] * params.arm_length / 4
    tau_z = rng.uniform(-1, 1, n) * params.tau_z_max
    return xi, np.column_stack([thrust, tau_xy, tau_z])


def test_derivative_and_step_match_simulator():
    params = dynamics.QuadrotorParams()
    rng = np.random.default_rng(0)
    xi, u = _random_states_inputs(rng, 50, params)
    F = model.derivative_function(params)
    f = model.step_function(params, 0.05)
    assert model.RK4_SUBSTEPS == dynamics.RK4_SUBSTEPS
    expected_dot = dynamics.state_derivative(xi, u, params)
    expected_next = dynamics.step(xi, u, params, 0.05)
    for i in range(len(xi)):
        np.testing.assert_allclose(np.asarray(F(xi[i], u[i])).ravel(), expected_dot[i], rtol=0, atol=1e-10)
        np.testing.assert_allclose(np.asarray(f(xi[i], u[i])).ravel(), expected_next[i], rtol=0, atol=1e-10)


def test_other_airframe_matches_too():
    params = dynamics.QuadrotorParams(mass=1.2, inertia=(0.01, 0.02, 0.03), arm_length=0.25)
    xi, u = _random_states_inputs(np.random.default_rng(1), 10, params)
    f = model.step_function(params, 0.05)
    expected = dynamics.step(xi, u, params, 0.05)
    for i in range(len(xi)):
        np.testing.assert_allclose(np.asarray(f(xi[i], u[i])).ravel(), expected[i], rtol=0, atol=1e-10)


def test_attitude_error_matches_definition_and_reward():
    rng = np.random.default_rng(2)
    q = rng.normal(size=(20, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    qs = ca.SX.sym("q", 4)
    e_fast = ca.Function("e", [qs], [model.attitude_error(qs)])
    e_def = ca.Function("e", [qs], [model.attitude_error(qs, np.eye(3))])  # 1/2 tr(I - R_hat^T R), Lee eq. 8
    for qi in q:
        assert abs(float(e_fast(qi)) - float(e_def(qi))) < 1e-12
        assert abs(float(e_fast(qi)) - float(rewards.attitude_error(qi))) < 1e-12
        assert 0.0 <= float(e_fast(qi)) <= 2.0 + 1e-12


def test_input_limits_project_into_U():
    params = dynamics.QuadrotorParams()
    lim = model.InputLimits.from_params(params)
    assert np.allclose(lim.u_scale, rewards.input_scale(params))
    for u in ([-1.0, 5.0, -5.0, 1.0], [100.0, 0.0, 0.0, 0.0], [np.nan, 0, 0, 0], [3.0, 1.0, -1.0, -0.5]):
        p = lim.project(np.array(u, dtype=float))
        assert np.all(np.isfinite(p))
        assert 0 <= p[0] <= lim.thrust_max
        assert abs(p[1]) <= p[0] * lim.lever + 1e-12 and abs(p[2]) <= p[0] * lim.lever + 1e-12
        assert abs(p[3]) <= lim.tau_z_max
