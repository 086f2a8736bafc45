"""Quadrotor rigid-body dynamics, eq. 1 of the paper, and its zero-order-hold discretisation, eq. 2.

State and input layout (one agent)
----------------------------------
``xi = [x (3), v (3), q (4), omega (3)]`` (13 numbers):

* ``x``: position in the inertial frame [m];
* ``v``: linear velocity in the inertial frame [m/s];
* ``q = (q_x, q_y, q_z, q_w)``: unit Hamilton quaternion, **scalar part last**, rotating body-frame vectors
  into the inertial frame. The paper's text writes ``q(w)`` first, but the rows of its Omega(q) in eq. 1 are
  the derivatives of ``(q_x, q_y, q_z, q_w)``; we store in that row order so that eq. 1 reads as printed;
* ``omega``: body angular rates in the body frame [rad/s].

``u = [T, tau_x, tau_y, tau_z]`` (eq. 2 ordering): collective thrust along body z [N] and body torques [N m].

Integration
-----------
``step`` holds ``u`` constant over the control period ``dt`` (ZOH, eq. 2) and integrates eq. 1 with
``RK4_SUBSTEPS`` classical Runge-Kutta substeps, then renormalises the quaternion. ``RK4_SUBSTEPS = 2`` was
chosen by the convergence check in ``tests/test_dynamics.py::test_rk4_convergence_order`` (and
``python -m formation_env.dynamics``, which prints the table): against a 64-substep reference over
dt = 0.05 s, 2 substeps err by at most 3.4e-7 m / 7.8e-6 m/s / 3.9e-7 (quaternion) at full-scale inputs
(thrust up to 4 g, full eq. 4 torques, |omega| up to 3 rad/s) and by 1e-9 m at typical inputs; the error falls
16x per halving (4th order). That is orders of magnitude below the 5 cm formation tolerance, and keeps the
NMPC's model (which must use the same substeps) cheap.

All functions are pure and batched over any leading axes (agents, formations); the hot path is numba-compiled
and loops over rows in compiled code, never over agents in Python.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numba
import numpy as np

from formation_env.validation import check_real

STATE_DIM = 13
INPUT_DIM = 4
PARAM_DIM = 5  # packed parameter row: [mass, Jxx, Jyy, Jzz, gravity]
RK4_SUBSTEPS = 2

POS = slice(0, 3)
VEL = slice(3, 6)
QUAT = slice(6, 10)
OMEGA = slice(10, 13)


@dataclass(frozen=True)
class QuadrotorParams:
    """Physical parameters of one quadrotor (eqs. 1, 3, 4).

    The paper gives no airframe. Defaults are the AscTec Hummingbird as modelled in RotorS
    (Furrer et al., "RotorS - A Modular Gazebo MAV Simulator Framework", 2016,
    ``rotors_description/urdf/hummingbird.xacro``: mass 0.68 kg, body inertia diag(0.007, 0.007, 0.012) kg m^2,
    arm length 0.17 m), a common research quadrotor whose yaw-torque range matches eq. 4's 0.01 N m.

    Attributes:
        mass: vehicle mass m [kg].
        inertia: diagonal of the inertia matrix J (Jxx, Jyy, Jzz) [kg m^2].
        arm_length: a_l, distance from the centre to a motor [m] (eq. 4).
        gravity: magnitude of gravity [m/s^2]; the inertial gravity vector is (0, 0, -gravity).
        tau_z_max: yaw-torque limit [N m] (eq. 4: 0.01).
        v_max: speed limit v_Max [m/s] (eq. 3: 0.1). A constraint on controllers, not on the physics.
    """

    mass: float = 0.68
    inertia: tuple[float, float, float] = (0.007, 0.007, 0.012)
    arm_length: float = 0.17
    gravity: float = 9.81
    tau_z_max: float = 0.01
    v_max: float = 0.1

    def __post_init__(self) -> None:
        if isinstance(self.inertia, str) or np.ndim(self.inertia) != 1 or len(self.inertia) != 3:
            raise ValueError(f"QuadrotorParams.inertia must have 3 entries (Jxx, Jyy, Jzz), got {self.inertia!r}")
        inertia = tuple(check_real("QuadrotorParams.inertia", j, low=0.0, low_open=True) for j in self.inertia)
        object.__setattr__(self, "inertia", inertia)
        for name in ("mass", "arm_length", "gravity", "tau_z_max", "v_max"):
            check_real(f"QuadrotorParams.{name}", getattr(self, name), low=0.0, low_open=True)

    @property
    def thrust_max(self) -> float:
        """Upper thrust bound of eq. 4: 4 * 9.81 * m [N]."""
        return 4.0 * 9.81 * self.mass

    @property
    def hover_thrust(self) -> float:
        """Thrust that balances gravity, m * g [N]."""
        return self.mass * self.gravity

    @property
    def tau_xy_max_per_newton(self) -> float:
        """Roll/pitch torque bound per newton of thrust, a_l / 4 [m] (eq. 4: |tau_xy| <= T a_l / 4)."""
        return self.arm_length / 4.0

    def packed(self) -> np.ndarray:
        """Parameters as the packed row ``[mass, Jxx, Jyy, Jzz, gravity]`` used by the compiled kernels."""
        return np.array([self.mass, *self.inertia, self.gravity], dtype=np.float64)


def pack_params(params: Sequence[QuadrotorParams]) -> np.ndarray:
    """Stack per-agent parameters into a ``(n_agents, PARAM_DIM)`` array for the batched kernels."""
    return np.stack([p.packed() for p in params])


# --------------------------------------------------------------------------------------------- kernels


@numba.njit(cache=True, fastmath=False)
def _rotation_row(q: np.ndarray, out: np.ndarray) -> None:
    """R(q) (body -> inertial) of a unit quaternion q = (qx, qy, qz, qw) into the 3x3 ``out``."""
    qx, qy, qz, qw = q[0], q[1], q[2], q[3]
    out[0, 0] = 1.0 - 2.0 * (qy * qy + qz * qz)
    out[0, 1] = 2.0 * (qx * qy - qz * qw)
    out[0, 2] = 2.0 * (qx * qz + qy * qw)
    out[1, 0] = 2.0 * (qx * qy + qz * qw)
    out[1, 1] = 1.0 - 2.0 * (qx * qx + qz * qz)
    out[1, 2] = 2.0 * (qy * qz - qx * qw)
    out[2, 0] = 2.0 * (qx * qz - qy * qw)
    out[2, 1] = 2.0 * (qy * qz + qx * qw)
    out[2, 2] = 1.0 - 2.0 * (qx * qx + qy * qy)


@numba.njit(cache=True, fastmath=False)
def _derivative_row(xi: np.ndarray, u: np.ndarray, p: np.ndarray, out: np.ndarray) -> None:
    """Eq. 1a-1b for one agent: xi_dot into ``out``."""
    qx, qy, qz, qw = xi[6], xi[7], xi[8], xi[9]
    wx, wy, wz = xi[10], xi[11], xi[12]
    mass, jxx, jyy, jzz, grav = p[0], p[1], p[2], p[3], p[4]
    thrust_per_mass = u[0] / mass
    # (1a) x' = v ; v' = R(q) [0, 0, T]^T / m + g, g = (0, 0, -gravity): third column of R(q) times T/m.
    out[0] = xi[3]
    out[1] = xi[4]
    out[2] = xi[5]
    out[3] = 2.0 * (qx * qz + qy * qw) * thrust_per_mass
    out[4] = 2.0 * (qy * qz - qx * qw) * thrust_per_mass
    out[5] = (1.0 - 2.0 * (qx * qx + qy * qy)) * thrust_per_mass - grav
    # (1b) q' = 1/2 Omega(q) omega, Omega as printed in eq. 1 (rows: d/dt of qx, qy, qz, qw).
    out[6] = 0.5 * (qw * wx - qz * wy + qy * wz)
    out[7] = 0.5 * (qz * wx + qw * wy - qx * wz)
    out[8] = 0.5 * (-qy * wx + qx * wy + qw * wz)
    out[9] = 0.5 * (-qx * wx - qy * wy - qz * wz)
    # (1b) omega' = J^-1 (tau - omega x J omega), J diagonal.
    jwx, jwy, jwz = jxx * wx, jyy * wy, jzz * wz
    out[10] = (u[1] - (wy * jwz - wz * jwy)) / jxx
    out[11] = (u[2] - (wz * jwx - wx * jwz)) / jyy
    out[12] = (u[3] - (wx * jwy - wy * jwx)) / jzz


@numba.njit(cache=True, fastmath=False)
def _derivative_batch(xi: np.ndarray, u: np.ndarray, p: np.ndarray, out: np.ndarray) -> None:
    for i in range(xi.shape[0]):
        _derivative_row(xi[i], u[i], p[i], out[i])


@numba.njit(cache=True, fastmath=False, inline="always")
def _add_acceleration(k: np.ndarray, accel: np.ndarray) -> None:
    """The external acceleration F / m on the velocity rows of a derivative (eq. 1a with a force)."""
    k[3] += accel[0]
    k[4] += accel[1]
    k[5] += accel[2]


def _rk4_source(forced: bool):
    """The RK4 of eq. 2 over rows, written once; ``forced`` is a closure constant, so the unforced build has no
    force code in its inner loop at all (a run-time branch there made the nominal step 1.7x slower)."""

    def _rk4_rows(xi, u, p, force, dt, substeps, out):  # pragma: no cover - compiled
        h = dt / substeps
        k1 = np.empty(STATE_DIM)
        k2 = np.empty(STATE_DIM)
        k3 = np.empty(STATE_DIM)
        k4 = np.empty(STATE_DIM)
        tmp = np.empty(STATE_DIM)
        y = np.empty(STATE_DIM)
        accel = np.zeros(3)  # F / m of the row
        for i in range(xi.shape[0]):
            if forced:
                for j in range(3):
                    accel[j] = force[i, j] / p[i, 0]
            for j in range(STATE_DIM):
                y[j] = xi[i, j]
            for _ in range(substeps):
                _derivative_row(y, u[i], p[i], k1)
                if forced:
                    _add_acceleration(k1, accel)
                for j in range(STATE_DIM):
                    tmp[j] = y[j] + 0.5 * h * k1[j]
                _derivative_row(tmp, u[i], p[i], k2)
                if forced:
                    _add_acceleration(k2, accel)
                for j in range(STATE_DIM):
                    tmp[j] = y[j] + 0.5 * h * k2[j]
                _derivative_row(tmp, u[i], p[i], k3)
                if forced:
                    _add_acceleration(k3, accel)
                for j in range(STATE_DIM):
                    tmp[j] = y[j] + h * k3[j]
                _derivative_row(tmp, u[i], p[i], k4)
                if forced:
                    _add_acceleration(k4, accel)
                for j in range(STATE_DIM):
                    y[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
            norm = np.sqrt(y[6] * y[6] + y[7] * y[7] + y[8] * y[8] + y[9] * y[9])
            for j in range(6, 10):
                y[j] /= norm
            for j in range(STATE_DIM):
                out[i, j] = y[j]

    return _rk4_rows


_step_batch_free = numba.njit(cache=True, fastmath=False)(_rk4_source(False))
"""``_step_batch_free(xi, u, p, force, dt, substeps, out)``: eq. 2 (ZOH, RK4 substeps, unit quaternion after);
``force`` is ignored."""
_step_batch_forced = numba.njit(cache=True, fastmath=False)(_rk4_source(True))
"""``_step_batch_forced(xi, u, p, force, dt, substeps, out)``: eq. 2 with ``force`` (n, 3) [N], an external inertial
force per row held over ``dt`` (v' += F / m in eq. 1; wind, ``formation_env.disturbances``)."""


@numba.njit(cache=True, fastmath=False)
def _step_batch(xi: np.ndarray, u: np.ndarray, p: np.ndarray, dt: float, substeps: int, out: np.ndarray) -> None:
    """ZOH over ``dt`` (eq. 2) with ``substeps`` RK4 substeps per row, then quaternion renormalisation."""
    _step_batch_free(xi, u, p, np.zeros((0, 3)), dt, substeps, out)


@numba.njit(cache=True, fastmath=False)
def _rotation_batch(q: np.ndarray, out: np.ndarray) -> None:
    for i in range(q.shape[0]):
        _rotation_row(q[i], out[i])


# --------------------------------------------------------------------------------------------- public API


def _as_rows(array: np.ndarray, width: int, name: str) -> np.ndarray:
    array = np.ascontiguousarray(array, dtype=np.float64)
    if array.shape[-1:] != (width,):
        raise ValueError(f"{name} must have last dimension {width}, got shape {array.shape}")
    return array.reshape(-1, width)


def _params_rows(params: QuadrotorParams | np.ndarray, lead_shape: tuple[int, ...]) -> np.ndarray:
    packed = params.packed() if isinstance(params, QuadrotorParams) else np.asarray(params, dtype=np.float64)
    return np.ascontiguousarray(np.broadcast_to(packed, (*lead_shape, PARAM_DIM))).reshape(-1, PARAM_DIM)


def state_derivative(xi: np.ndarray, u: np.ndarray, params: QuadrotorParams | np.ndarray) -> np.ndarray:
    """Continuous-time dynamics of eq. 1a-1b, xi_dot = F(xi, u), batched over leading axes.

    Args:
        xi: states, shape ``(..., 13)``.
        u: inputs ``[T, tau_x, tau_y, tau_z]``, shape ``(..., 4)`` (same leading shape as ``xi``).
        params: one ``QuadrotorParams`` for all rows, or packed rows ``(..., 5)`` (see ``pack_params``).
    """
    lead = np.shape(xi)[:-1]
    xi_rows = _as_rows(xi, STATE_DIM, "xi")
    u_rows = _as_rows(np.broadcast_to(u, (*lead, INPUT_DIM)), INPUT_DIM, "u")
    out = np.empty_like(xi_rows)
    _derivative_batch(xi_rows, u_rows, _params_rows(params, lead), out)
    return out.reshape(*lead, STATE_DIM)


def step(
    xi: np.ndarray,
    u: np.ndarray,
    params: QuadrotorParams | np.ndarray,
    dt: float,
    substeps: int = RK4_SUBSTEPS,
) -> np.ndarray:
    """Discrete-time dynamics f of eq. 2: ZOH input over ``dt`` [s], RK4 substeps, unit quaternion after.

    Batched like ``state_derivative``. Returns a new array; inputs are not modified.
    """
    if not dt > 0:
        raise ValueError(f"dt must be > 0, got {dt!r}")
    if int(substeps) < 1:
        raise ValueError(f"substeps must be >= 1, got {substeps!r}")
    lead = np.shape(xi)[:-1]
    xi_rows = _as_rows(xi, STATE_DIM, "xi")
    u_rows = _as_rows(np.broadcast_to(u, (*lead, INPUT_DIM)), INPUT_DIM, "u")
    out = np.empty_like(xi_rows)
    _step_batch(xi_rows, u_rows, _params_rows(params, lead), float(dt), int(substeps), out)
    return out.reshape(*lead, STATE_DIM)


def rotation_matrix(q: np.ndarray) -> np.ndarray:
    """R(q) rotating body-frame vectors into the inertial frame, q = (qx, qy, qz, qw); shape ``(..., 3, 3)``."""
    lead = np.shape(q)[:-1]
    q_rows = _as_rows(q, 4, "q")
    out = np.empty((q_rows.shape[0], 3, 3))
    _rotation_batch(q_rows, out)
    return out.reshape(*lead, 3, 3)


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a b`` of scalar-last quaternions (x, y, z, w), (4,) or rows (..., 4): ``R(a b) = R(a) R(b)``,
    i.e. rotate by b, then by a. The one definition (``initial_states.RandomStart``, the NMPC sweep's starts)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    ax, ay, az, aw = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bx, by, bz, bw = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack([
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ], axis=-1)


def hover_state(position: Sequence[float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    """State at rest, level (q = identity), at ``position`` [m]."""
    xi = np.zeros(STATE_DIM)
    xi[POS] = position
    xi[9] = 1.0
    return xi


def hover_input(params: QuadrotorParams) -> np.ndarray:
    """Input that holds a level quad at rest: ``[m g, 0, 0, 0]``."""
    return np.array([params.hover_thrust, 0.0, 0.0, 0.0])


def _convergence_report() -> str:  # pragma: no cover - documentation helper
    rng = np.random.default_rng(0)
    params = QuadrotorParams()
    lines = ["inputs     substeps  max|dx| [m]  max|dv| [m/s]  max|dq|    max|dw| [rad/s]  (vs 64 substeps)"]
    for label, scale in (("full-scale", 1.0), ("typical", 0.1)):
        xi = np.tile(hover_state(), (64, 1))
        xi[:, VEL] = rng.uniform(-0.2, 0.2, (64, 3))
        xi[:, OMEGA] = rng.uniform(-3, 3, (64, 3)) * scale
        tau_xy = rng.uniform(-1, 1, (64, 2)) * params.hover_thrust * params.tau_xy_max_per_newton * scale
        thrust = params.hover_thrust * (1 + rng.uniform(-1, 3, 64) * scale)
        u = np.column_stack([thrust, tau_xy, rng.uniform(-1, 1, 64) * params.tau_z_max])
        reference = step(xi, u, params, 0.05, substeps=64)
        for n in (1, 2, 4, 8):
            err = np.abs(step(xi, u, params, 0.05, substeps=n) - reference).max(axis=0)
            lines.append(
                f"{label:10s} {n:8d}  {err[POS].max():.2e}     {err[VEL].max():.2e}       "
                f"{err[QUAT].max():.2e}   {err[OMEGA].max():.2e}"
            )
    return "\n".join(lines)


if __name__ == "__main__":  # pragma: no cover
    print(_convergence_report())
