"""One model, two views: the CasADi view of the simulator's quadrotor (eqs. 1-2) and the NMPC error terms.

The simulator (``formation_env.dynamics``) integrates eq. 1 with ``RK4_SUBSTEPS`` classical RK4 substeps of a
zero-order-hold input over delta (eq. 2) and renormalises the quaternion after the step. ``discrete_step``
builds exactly the same arithmetic as a CasADi expression, so the NMPC predicts what the simulator will do
(``tests/test_nmpc_model.py`` pins the two views to ~1e-10).

Layout (as in ``formation_env.dynamics``): ``xi = [x (3), v (3), q = (qx, qy, qz, qw) scalar last, omega (3)]``,
``u = [T, tau_x, tau_y, tau_z]`` (physical: N, N m).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from formation_env.dynamics import RK4_SUBSTEPS  # the simulator's constants and cost terms, not copies
from formation_env.rewards import input_scale_of, unit_attitude_error

STATE_DIM = 13
INPUT_DIM = 4
POS = slice(0, 3)
VEL = slice(3, 6)
QUAT = slice(6, 10)
OMEGA = slice(10, 13)


def rotation_matrix(q):
    """R(q) (body -> inertial) of a unit quaternion q = (qx, qy, qz, qw) as a 3x3 CasADi expression."""
    qx, qy, qz, qw = q[0], q[1], q[2], q[3]
    return ca.vertcat(
        ca.horzcat(1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * qw), 2 * (qx * qz + qy * qw)),
        ca.horzcat(2 * (qx * qy + qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * qw)),
        ca.horzcat(2 * (qx * qz - qy * qw), 2 * (qy * qz + qx * qw), 1 - 2 * (qx * qx + qy * qy)),
    )


def state_derivative(xi, u, params, disturbance=None):
    """Eq. 1a-1b: xi_dot = F(xi, u) for one agent, ``params`` a ``QuadrotorParams``.

    Written term by term like ``formation_env.dynamics._derivative_row`` so both views round alike.

    ``disturbance`` (beyond the paper, for the offset-free NMPC ``nmpc-of``): None (the paper's eq. 1, exactly the
    expression above) or a 6-vector d = [f (3), tau_d (3)]: a constant force f [N] in the inertial frame, added as
    f / m to v' (1a), and a constant torque offset tau_d [N m] in the body frame, added to tau in omega' (1b).
    """
    qx, qy, qz, qw = xi[6], xi[7], xi[8], xi[9]
    wx, wy, wz = xi[10], xi[11], xi[12]
    jxx, jyy, jzz = params.inertia
    tpm = u[0] / params.mass
    # (1a) x' = v ; v' = R(q) [0, 0, T]^T / m + g, g = (0, 0, -gravity)
    dv = ca.vertcat(
        2.0 * (qx * qz + qy * qw) * tpm,
        2.0 * (qy * qz - qx * qw) * tpm,
        (1.0 - 2.0 * (qx * qx + qy * qy)) * tpm - params.gravity,
    )
    tau_x, tau_y, tau_z = u[1], u[2], u[3]
    if disturbance is not None:  # (1a) + f / m, (1b) tau + tau_d
        dv = dv + disturbance[0:3] / params.mass
        tau_x, tau_y, tau_z = u[1] + disturbance[3], u[2] + disturbance[4], u[3] + disturbance[5]
    # (1b) q' = 1/2 Omega(q) omega, rows = d/dt of (qx, qy, qz, qw) as printed in eq. 1
    dq = ca.vertcat(
        0.5 * (qw * wx - qz * wy + qy * wz),
        0.5 * (qz * wx + qw * wy - qx * wz),
        0.5 * (-qy * wx + qx * wy + qw * wz),
        0.5 * (-qx * wx - qy * wy - qz * wz),
    )
    # (1b) omega' = J^-1 (tau - omega x J omega), J diagonal
    jwx, jwy, jwz = jxx * wx, jyy * wy, jzz * wz
    dw = ca.vertcat(
        (tau_x - (wy * jwz - wz * jwy)) / jxx,
        (tau_y - (wz * jwx - wx * jwz)) / jyy,
        (tau_z - (wx * jwy - wy * jwx)) / jzz,
    )
    return ca.vertcat(xi[3], xi[4], xi[5], dv, dq, dw)


def discrete_step(xi, u, params, dt: float, substeps: int = RK4_SUBSTEPS, disturbance=None):
    """Eq. 2: f(xi, u), ZOH of ``u`` over ``dt`` with ``substeps`` RK4 substeps, then quaternion renormalised.

    ``disturbance``: None (the paper's model) or the constant d of ``state_derivative``, held over the step."""
    h = dt / substeps
    y = xi
    for _ in range(substeps):
        k1 = state_derivative(y, u, params, disturbance)
        k2 = state_derivative(y + 0.5 * h * k1, u, params, disturbance)
        k3 = state_derivative(y + 0.5 * h * k2, u, params, disturbance)
        k4 = state_derivative(y + h * k3, u, params, disturbance)
        y = y + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    q = y[6:10]
    q = q / ca.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return ca.vertcat(y[0:6], q, y[10:13])


def attitude_error(q, r_hat=None):
    """Attitude error e_R(R, R_hat) = 1/2 tr(I - R_hat^T R) (Lee et al. 2010, eq. 8; paper eq. 9).

    With the desired attitude R_hat = I of section 5 (default) this is 2 (qx^2 + qy^2 + qz^2) for a unit q, the
    env's ``formation_env.rewards.unit_attitude_error`` (the reward's term) applied to the CasADi entries.
    """
    if r_hat is None:
        return unit_attitude_error(q[0], q[1], q[2])
    r = rotation_matrix(q)
    return 0.5 * (3.0 - ca.trace(ca.mtimes(ca.DM(r_hat).T, r)))


@dataclass(frozen=True)
class InputLimits:
    """The input set U of eq. 4 for one agent, plus the hover input and the cost's input scaling.

    ``0 <= T <= 4 * 9.81 * m``, ``|tau_x|, |tau_y| <= T a_l / 4`` and ``|tau_z| <= tau_z_max``.
    """

    thrust_max: float
    lever: float  # a_l / 4 [m]
    tau_z_max: float
    hover_thrust: float

    @classmethod
    def from_params(cls, params) -> "InputLimits":
        return cls(float(params.thrust_max), float(params.arm_length) / 4.0, float(params.tau_z_max),
                   float(params.hover_thrust))

    @property
    def u_hover(self) -> np.ndarray:
        return np.array([self.hover_thrust, 0.0, 0.0, 0.0])

    @property
    def u_scale(self) -> np.ndarray:
        """Scale of the input cost: ``[m g, a_l m g / 4, a_l m g / 4, tau_z_max]``, the env's
        (``formation_env.rewards.input_scale_of``, that of the reward's ``input_error``)."""
        return input_scale_of(self.hover_thrust, self.lever, self.tau_z_max)

    @property
    def lbu(self) -> np.ndarray:
        return np.array([0.0, -self.lever * self.thrust_max, -self.lever * self.thrust_max, -self.tau_z_max])

    @property
    def ubu(self) -> np.ndarray:
        return np.array([self.thrust_max, self.lever * self.thrust_max, self.lever * self.thrust_max,
                         self.tau_z_max])

    def polytope(self) -> np.ndarray:
        """Rows D with ``D u <= 0`` encoding |tau_x|, |tau_y| <= T a_l / 4 (eq. 4), shape (4, 4)."""
        lv = self.lever
        return np.array([[-lv, 1.0, 0.0, 0.0], [-lv, -1.0, 0.0, 0.0], [-lv, 0.0, 1.0, 0.0], [-lv, 0.0, -1.0, 0.0]])

    def project(self, u: np.ndarray) -> np.ndarray:
        """Nearest-ish point of U (clip T, then the torques to the thrust-dependent bound); NaN -> hover."""
        u = np.array(u, dtype=np.float64).reshape(INPUT_DIM)
        if not np.all(np.isfinite(u)):
            return self.u_hover
        t = min(max(u[0], 0.0), self.thrust_max)
        b = t * self.lever
        return np.array([t, min(max(u[1], -b), b), min(max(u[2], -b), b),
                         min(max(u[3], -self.tau_z_max), self.tau_z_max)])


def step_function(params, dt: float, substeps: int = RK4_SUBSTEPS) -> ca.Function:
    """CasADi Function ``f(xi, u) -> xi_next`` of eq. 2 for ``params`` (the pin test compares it to the env)."""
    xi = ca.SX.sym("xi", STATE_DIM)
    u = ca.SX.sym("u", INPUT_DIM)
    return ca.Function("f", [xi, u], [discrete_step(xi, u, params, dt, substeps)], ["xi", "u"], ["xi_next"])


def derivative_function(params) -> ca.Function:
    """CasADi Function ``F(xi, u) -> xi_dot`` of eq. 1."""
    xi = ca.SX.sym("xi", STATE_DIM)
    u = ca.SX.sym("u", INPUT_DIM)
    return ca.Function("F", [xi, u], [state_derivative(xi, u, params)], ["xi", "u"], ["xi_dot"])


DISTURBANCE_DIM = 6
"""Size of the disturbance d = [f (3) N inertial, tau_d (3) N m body] of ``state_derivative`` (offset-free NMPC)."""


def steady_input(disturbance, params):
    """The input that holds a level hover against the constant disturbance d (CasADi): eq. 1 at rest,
    R e_3 T = m g e_3 - f and tau = -tau_d, so ``[||m g e_3 - f||, -tau_d]`` (for d = 0 the hover input)."""
    f = disturbance[0:3]
    weight = params.mass * params.gravity
    thrust = ca.sqrt(f[0] * f[0] + f[1] * f[1] + (weight - f[2]) * (weight - f[2]))
    return ca.vertcat(thrust, -disturbance[3], -disturbance[4], -disturbance[5])


def lagged_input(u_applied, u, alpha: float):
    """The first-order actuator lag of the plant (``formation_env.disturbances``, step 2), CasADi or numpy:
    the applied input after one control period of command ``u``, ``u_a + alpha (u - u_a)``,
    ``alpha = 1 - exp(-delta / tau)``; the new u_a is held over the period (ZOH, eq. 2)."""
    return u_applied + alpha * (u - u_applied)
