"""Rewards: the negative of each agent's own NMPC stage cost (eqs. 9, 12, 17), plus two constraint penalties.

Errors (eq. 9), evaluated at the state reached by the step, with R_hat = I (section 5):

* follower i: e_{F_i L} = chi_hat_{F_i L} - chi_{F_i L} (body frame, eq. 9b), e_{v F_i} = R_{F_i}^T (v_hat_L - v_{F_i})
  (the broadcast reference and the follower's velocity, both in its body frame, eq. 9b), e_R = 1/2 tr(I - R);
* leader: e_{LF} = sum over followers in N_L of (chi_hat_{L F_i} - chi_{L F_i}) (eq. 9a, as printed: errors of
  opposite followers cancel; ``leader_error_mode="sum_of_squares"`` uses sum_i ||.||^2_{Q_F} instead),
  e_{vL} = v_hat_L - v_L (inertial), e_R as above.

Stage cost (eqs. 12a-c, 17a-c), weighted norms squared, ||e||_Q = e^T Q e:

    c = ||e_formation||_{Q_F} + ||e_v||_{Q_V} + ||e_u||_{Q_R} + Q_A e_R^2

with the input term on the dimensionless deviation from hover e_u = (u - u_hover) / u_scale,
u_hover = [m g, 0, 0, 0], u_scale = [m g, a_l m g / 4, a_l m g / 4, tau_z_max] (the paper's ||u||_{Q_R} would
penalise the hover thrust itself and bias every controller downwards). Penalties added to the cost:

* ``disconnect_penalty`` per step for a follower outside the leader's radius r (charged to that follower and, once
  per such follower, to the leader);
* ``speed_penalty * max(0, ||v|| - v_max) / v_max`` for exceeding the speed limit of eq. 3;
* on a step that ends in a non-finite or out-of-bounds state the stage cost is undefined: every agent's reward is
  then ``-crash_penalty`` instead (the episode terminates).

Scale (paper-5, seed 0): a follower 0.2 m off its slot at rest gets about -0.5 per step; the PD baseline in
formation (2 cm error) about -5e-3 per step; a disconnected step costs 10.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numba
import numpy as np

from formation_env.dynamics import QuadrotorParams, _rotation_row, hover_input

LEADER_ERROR_MODES = ("sum", "sum_of_squares")


def _vec(value: Sequence[float] | float, n: int, name: str) -> tuple[float, ...]:
    raw = np.asarray(value)
    if raw.dtype.kind not in "fiu" or raw.ndim > 1 or (raw.ndim == 1 and raw.shape[0] not in (1, n)):
        raise TypeError(f"CostWeights.{name} must be a real number or {n} of them, got {value!r}")
    arr = np.broadcast_to(raw.astype(np.float64), (n,))
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ValueError(f"CostWeights.{name} must be finite and >= 0, got {value!r}")
    return tuple(float(a) for a in arr)


@dataclass(frozen=True)
class CostWeights:
    """Weights of the stage and terminal costs (eqs. 12, 17), shared by the env's reward and the NMPC.

    The paper gives no values; these are ours, tuned in closed loop with the NMPC baselines. Q_A is large
    because e_R = 2 sin^2(angle / 2) makes the attitude term quartic in the angle: with Q_A = 1 nothing holds the
    yaw (which the body-frame formation error of eqs. 9b and 18 does not fix either), the NMPC followers drift
    10-15 deg in yaw and end ~10 cm off formation; Q_A = 1000 makes 10 deg of yaw cost about as much as 5 cm of
    formation error while the 0.01 rad tilts this task needs cost nothing (see ``baselines/nmpc/weights.py``).

    Attributes:
        q_F: diagonal of Q_F on the formation error [1/m^2] (3 values or one scalar).
        q_V: diagonal of Q_V on the velocity error [s^2/m^2].
        q_R: diagonal of Q_R on the dimensionless input deviation e_u (4 values).
        q_A: scalar Q_A on the attitude error e_R.
        q_N: diagonal of the terminal weight Q_N on the velocity error at k + N (NMPC only) [s^2/m^2].
        leader_error_mode: "sum" (eq. 9a as printed) or "sum_of_squares" (per-follower squared norms).
        disconnect_penalty: cost per step of a follower outside the leader's sensing radius.
        speed_penalty: cost per step per unit of relative speed excess (||v|| - v_max) / v_max.
        crash_penalty: the cost of every agent on a step that ends in a non-finite or out-of-bounds state
            (``termination.UNDEFINED_COST``), where the stage cost is undefined (default 1000: four times the
            attitude cost of a quad tilted to the 60 deg flip limit, Q_A (1 - cos 60 deg)^2 = 250). Flips and
            collisions keep their stage cost, which is finite.
    """

    q_F: tuple[float, ...] | float = 10.0
    q_V: tuple[float, ...] | float = 10.0
    q_R: tuple[float, ...] | float = 0.1
    q_A: float = 1000.0
    q_N: tuple[float, ...] | float = 10.0
    leader_error_mode: str = "sum"
    disconnect_penalty: float = 10.0
    speed_penalty: float = 5.0
    crash_penalty: float = 1000.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "q_F", _vec(self.q_F, 3, "q_F"))
        object.__setattr__(self, "q_V", _vec(self.q_V, 3, "q_V"))
        object.__setattr__(self, "q_R", _vec(self.q_R, 4, "q_R"))
        object.__setattr__(self, "q_N", _vec(self.q_N, 3, "q_N"))
        for name in ("q_A", "disconnect_penalty", "speed_penalty", "crash_penalty"):
            _vec(getattr(self, name), 1, name)
        if self.leader_error_mode not in LEADER_ERROR_MODES:
            raise ValueError(
                f"CostWeights.leader_error_mode must be one of {LEADER_ERROR_MODES}, got {self.leader_error_mode!r}"
            )

    def packed(self) -> np.ndarray:
        """``[q_F(3), q_V(3), q_R(4), q_A, disconnect_penalty, speed_penalty, mode]`` for the compiled kernel."""
        mode = float(LEADER_ERROR_MODES.index(self.leader_error_mode))
        return np.array(
            [*self.q_F, *self.q_V, *self.q_R, self.q_A, self.disconnect_penalty, self.speed_penalty, mode]
        )

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


def input_scale_of(hover_thrust: float, tau_xy_per_newton: float, tau_z_max: float) -> np.ndarray:
    """u_scale = [m g, a_l m g / 4, a_l m g / 4, tau_z_max] of the input cost, from the hover thrust m g, the roll /
    pitch torque bound per newton a_l / 4 and the yaw torque bound: the one definition, of the env's reward
    (``input_scale``) and of the NMPC's input cost (``baselines.nmpc.model.InputLimits.u_scale``)."""
    return np.array([hover_thrust, hover_thrust * tau_xy_per_newton, hover_thrust * tau_xy_per_newton, tau_z_max])


def input_scale(params: QuadrotorParams) -> np.ndarray:
    """u_scale = [m g, a_l m g / 4, a_l m g / 4, tau_z_max] of the input cost (``input_scale_of``)."""
    return input_scale_of(params.hover_thrust, params.tau_xy_max_per_newton, params.tau_z_max)


def input_error(u: np.ndarray, params: QuadrotorParams) -> np.ndarray:
    """e_u = (u - u_hover) / u_scale, the dimensionless input deviation of the input cost (..., 4)."""
    u = np.asarray(u, dtype=np.float64)
    return (u - hover_input(params)) / input_scale(params)


def unit_attitude_error(qx, qy, qz):
    """e_R(R(q), I) = 1/2 tr(I - R(q)) = 2 (qx^2 + qy^2 + qz^2) of a unit quaternion (Lee et al. 2010, eq. 8; the
    paper's eq. 9 with R_hat = I), in [0, 2]: the one definition. Plain arithmetic, so that it serves numpy, the
    compiled stage cost (``_unit_attitude_error``) and the NMPC's CasADi cost (``baselines.nmpc.model``) alike."""
    return 2.0 * (qx * qx + qy * qy + qz * qz)


_unit_attitude_error = numba.njit(cache=True, inline="always")(unit_attitude_error)


def attitude_error(q: np.ndarray) -> np.ndarray:
    """e_R(R, I) (``unit_attitude_error``) for quaternions (..., 4) xyzw, each normalised first; in [0, 2]."""
    q = np.asarray(q, dtype=np.float64)
    return unit_attitude_error(q[..., 0], q[..., 1], q[..., 2]) / np.sum(q * q, axis=-1)


@numba.njit(cache=True)
def stage_costs(
    states: np.ndarray,
    u: np.ndarray,
    u_hover: np.ndarray,
    u_scale: np.ndarray,
    v_max: np.ndarray,
    v_hat: np.ndarray,
    chi_hat_FL: np.ndarray,
    chi_LF: np.ndarray,
    chi_FL: np.ndarray,
    visible: np.ndarray,
    active: np.ndarray,
    weights: np.ndarray,
    cost: np.ndarray,
    formation_error: np.ndarray,
    velocity_error: np.ndarray,
    att_error: np.ndarray,
    speed: np.ndarray,
) -> None:
    """Per-agent stage cost (module docstring) and the info quantities, for agents 0 (leader) .. M.

    ``formation_error`` is ||e_{F_i L}|| for follower i and the RMS of the followers' errors for the leader;
    ``velocity_error`` is ||e_v||; ``att_error`` is e_R; ``speed`` is ||v||. A follower out of the team
    (``active[i]`` False: failed) has its own entries but is left out of the leader's cost and RMS.
    """
    n = states.shape[0]
    q_f = weights[0:3]
    q_v = weights[3:6]
    q_r = weights[6:10]
    q_a = weights[10]
    disconnect = weights[11]
    speed_weight = weights[12]
    sum_mode = weights[13] == 0.0
    e_sum = np.zeros(3)
    rot = np.empty((3, 3))
    sq_sum = 0.0
    leader_form = 0.0
    n_lost = 0
    n_team = 0
    for i in range(n):
        e_r = _unit_attitude_error(states[i, 6], states[i, 7], states[i, 8])
        c = q_a * e_r * e_r
        for a in range(4):
            e_u = (u[i, a] - u_hover[i, a]) / u_scale[i, a]
            c += q_r[a] * e_u * e_u
        vx, vy, vz = states[i, 3], states[i, 4], states[i, 5]
        s = np.sqrt(vx * vx + vy * vy + vz * vz)
        dvx, dvy, dvz = v_hat[0] - vx, v_hat[1] - vy, v_hat[2] - vz
        if i > 0:
            # e_vF in the follower's body frame (eq. 9b): R^T (v_hat_L - v_F); the norm is frame invariant.
            _rotation_row(states[i, 6:10], rot)
            ev0 = rot[0, 0] * dvx + rot[1, 0] * dvy + rot[2, 0] * dvz
            ev1 = rot[0, 1] * dvx + rot[1, 1] * dvy + rot[2, 1] * dvz
            ev2 = rot[0, 2] * dvx + rot[1, 2] * dvy + rot[2, 2] * dvz
        else:
            ev0, ev1, ev2 = dvx, dvy, dvz
        c += q_v[0] * ev0 * ev0 + q_v[1] * ev1 * ev1 + q_v[2] * ev2 * ev2
        velocity_error[i] = np.sqrt(ev0 * ev0 + ev1 * ev1 + ev2 * ev2)
        if i > 0:
            f = i - 1
            e0 = chi_hat_FL[f, 0] - chi_FL[f, 0]
            e1 = chi_hat_FL[f, 1] - chi_FL[f, 1]
            e2 = chi_hat_FL[f, 2] - chi_FL[f, 2]
            c += q_f[0] * e0 * e0 + q_f[1] * e1 * e1 + q_f[2] * e2 * e2
            formation_error[i] = np.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
            if active[i]:  # a failed follower is out of the leader's cost
                leader_form += e0 * e0 + e1 * e1 + e2 * e2
                n_team += 1
                if visible[f]:
                    # eq. 9a: chi_hat_LF = -chi_hat_FL (R_hat = I)
                    l0 = -chi_hat_FL[f, 0] - chi_LF[f, 0]
                    l1 = -chi_hat_FL[f, 1] - chi_LF[f, 1]
                    l2 = -chi_hat_FL[f, 2] - chi_LF[f, 2]
                    e_sum[0] += l0
                    e_sum[1] += l1
                    e_sum[2] += l2
                    sq_sum += q_f[0] * l0 * l0 + q_f[1] * l1 * l1 + q_f[2] * l2 * l2
                else:
                    c += disconnect
                    n_lost += 1
        excess = s - v_max[i]
        if excess > 0.0:
            c += speed_weight * excess / v_max[i]
        cost[i] = c
        att_error[i] = e_r
        speed[i] = s
    if sum_mode:
        cost[0] += q_f[0] * e_sum[0] ** 2 + q_f[1] * e_sum[1] ** 2 + q_f[2] * e_sum[2] ** 2
    else:
        cost[0] += sq_sum
    cost[0] += disconnect * n_lost
    formation_error[0] = np.sqrt(leader_form / n_team) if n_team > 0 else 0.0


@numba.njit(cache=True)
def slot_errors(states: np.ndarray, chi_hat_FL: np.ndarray, active: np.ndarray, out: np.ndarray) -> None:
    """Inertial distance of each follower to its slot, ||x_L - chi_hat_{F_i L} - x_{F_i}|| (R_hat = I, section 5),
    into ``out[1:]``, and their RMS over the followers in the team (``active``) into ``out[0]`` [m]. Unlike the
    body-frame error of eq. 9b it sees a follower that is yawed by psi on the slot rotated by psi about the leader."""
    m = states.shape[0] - 1
    total = 0.0
    n_team = 0
    for i in range(m):
        e0 = states[0, 0] - chi_hat_FL[i, 0] - states[i + 1, 0]
        e1 = states[0, 1] - chi_hat_FL[i, 1] - states[i + 1, 1]
        e2 = states[0, 2] - chi_hat_FL[i, 2] - states[i + 1, 2]
        sq = e0 * e0 + e1 * e1 + e2 * e2
        out[i + 1] = np.sqrt(sq)
        if active[i + 1]:
            total += sq
            n_team += 1
    out[0] = np.sqrt(total / n_team) if n_team > 0 else 0.0
