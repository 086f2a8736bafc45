"""Follower NMPC, eqs. 16-18 of the paper.

Follower F_i minimises (eq. 16), over u_{F_i}(k..k+N-1)::

    sum_{n=0}^{N-1} [ ||e_vF(k+n)||_{Q_V} + ||e_u(k+n)||_{Q_R}        (17a, J_P)
                    + ||e_FL(k+n)||_{Q_F}                             (17b, J_Q)
                    + Q_A e_R(k+n)^2 ]                                 (17c, J_A)
    + ||e_vF(k+N)||_{Q_N}                                              (17d, J_V, terminal)

subject to the dynamics (eq. 2), u in U (eq. 4) and ||v|| <= v_max (eq. 3, softened), where

* e_FL = chi_hat_FL - chi_FL (eq. 9b), follower body frame, propagated by eq. 18 in error form (g_eL)::

      e_FL(k+n+1) = e_FL(k+n) - delta * R_F^T(k+n) [v_L(k) - v_F(k+n)]

  starting from the measured chi_FL(k) = d_FL beta_FL (eq. 6), with the leader's velocity v_L(k) from the
  broadcast w_L (eq. 8) held constant over the horizon. **Eq. 18 as printed adds a velocity to a position: the
  sampling time delta is missing in front of R^T [v_L - v_F]; we include it.** All vectors of eqs. 9b and 18 are in
  the follower's body frame: v_L and v_F are inertial and are rotated by R_F^T(k+n) at each predicted stage.
* e_vF = v_hat_F - v_F in the body frame: R_F^T (v_hat_L - v_F), v_hat_L the broadcast reference (eq. 9b), held
  constant over the horizon (section 5: v_hat_F(k|k+n) = v_hat_F(k)).
* e_R = 1/2 tr(I - R_hat^T R) with R_hat = I (eq. 9b, Lee et al. 2010); e_u = (u - u_hover) / u_scale
  (dimensionless, the env's ``rewards.input_error``).
* connectivity (section 2's claim, not a term of the paper's OCP): optionally ||chi_FL(k+n)|| <= r - margin on
  every predicted stage, softened (``weights.connectivity_residual``); ``make_policies`` turns it on.

Old messages: with message age a > 0 the follower uses the last w_L it received; its leader velocity v_L(k - a)
and reference v_hat_L(k - a) are then held constant from that message over the horizon (the paper's
assumption extended backwards by a steps); chi_FL is always the fresh local measurement.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from baselines.nmpc.augment import ModelAugmentation, lag_alpha
from baselines.nmpc.estimator import EstimatorConfig
from baselines.nmpc.model import (
    DISTURBANCE_DIM,
    INPUT_DIM,
    RK4_SUBSTEPS,
    STATE_DIM,
    InputLimits,
    attitude_error,
    discrete_step,
    lagged_input,
    rotation_matrix,
    steady_input,
)
from baselines.nmpc.ocp import OcpSpec, SolverOptions
from baselines.nmpc.solver import OcpSolver
from baselines.nmpc.weights import NmpcWeights, connectivity_residual, resolve_weights, sqrt_weight


def follower_spec(params, weights: NmpcWeights, delta: float = 0.05, horizon: int = 20,
                  substeps: int = RK4_SUBSTEPS, connectivity_radius: float | None = None,
                  offset_free: bool = False, lag_alpha: float | None = None) -> OcpSpec:
    """The follower OCP (eqs. 16-18). z = [xi (13), e_FL (3)], p = [v_L (3), v_hat_L (3) inertial, chi_hat_FL (3)].

    ``connectivity_radius``: if given, the soft connectivity constraint ||chi_FL|| <= radius on every predicted
    stage (``connectivity_residual``); None leaves it out.

    Beyond the paper (``augment.py``): ``offset_free`` appends the disturbance d (6) to p; eq. 2 predicts with it and
    e_u is taken about the input that hovers against it (``model.steady_input``). ``lag_alpha`` (the weight
    1 - exp(-delta / tau) of an actuator lag) appends the applied input u_a (4) to z. Neither: the paper's OCP.
    """
    limits = InputLimits.from_params(params)
    n_lag = 0 if lag_alpha is None else INPUT_DIM
    z = ca.SX.sym("z", STATE_DIM + 3 + n_lag)
    u = ca.SX.sym("u", INPUT_DIM)
    p = ca.SX.sym("p", 9 + (DISTURBANCE_DIM if offset_free else 0))
    pk = ca.SX.sym("pk", 0)
    xi, e = z[:STATE_DIM], z[STATE_DIM:STATE_DIM + 3]
    v, q = xi[3:6], xi[6:10]
    v_l, v_hat = p[0:3], p[3:6]
    d = p[9:9 + DISTURBANCE_DIM] if offset_free else None
    rt = rotation_matrix(q).T
    # eq. 18 in error form (g_eL), with the sampling time delta the printed equation omits
    e_next = e - delta * ca.mtimes(rt, v_l - v)
    if lag_alpha is None:
        z_next = ca.vertcat(discrete_step(xi, u, params, delta, substeps, d), e_next)
    else:  # the rotors get the lagged input (model.lagged_input), held over the period
        u_a = lagged_input(z[STATE_DIM + 3:], u, lag_alpha)
        z_next = ca.vertcat(discrete_step(xi, u_a, params, delta, substeps, d), e_next, u_a)
    dynamics = ca.Function("follower_f", [z, u, p, pk], [z_next])
    e_v = ca.mtimes(rt, v_hat - v)  # eq. 9b: v_hat_F - v_F in the follower body frame
    u_ref = limits.u_hover if d is None else steady_input(d, params)
    e_u = (u - u_ref) / limits.u_scale
    r = ca.vertcat(
        sqrt_weight(weights, "q_F") * e,  # 17b
        sqrt_weight(weights, "q_V") * e_v,  # 17a, velocity part
        sqrt_weight(weights, "q_R") * e_u,  # 17a, input part
        np.sqrt(weights.q_A) * attitude_error(q),  # 17c
    )
    if connectivity_radius is not None:
        r = ca.vertcat(r, connectivity_residual(p[6:9] - e, connectivity_radius))  # chi_FL = chi_hat_FL - e_FL
    residual = ca.Function("follower_r", [z, u, p, pk], [r])
    terminal = ca.Function("follower_rN", [z, p, pk], [sqrt_weight(weights, "q_N") * e_v])  # 17d
    key = f"follower_N{horizon}" + ("" if connectivity_radius is None else "_conn") + ("_of" if offset_free else "") \
        + ("" if lag_alpha is None else "_lag")
    return OcpSpec(key, STATE_DIM + 3 + n_lag, int(p.shape[0]), 0, horizon, dynamics, residual, terminal, limits,
                   float(params.v_max), delta=float(delta))


class FollowerNmpc:
    """Follower NMPC (eqs. 16-18) on plain arrays.

    Args:
        params: the follower's ``QuadrotorParams``.
        chi_hat_FL: desired relative position of the leader in the follower's body frame (eq. 7) [m].
        weights: env ``CostWeights`` or None (the env's defaults).
        delta: sampling time [s] (section 5: 0.05 s).
        horizon: N (section 5: 20).
        options: ``SolverOptions`` (solver="rti" | "ipopt" | "auto", ...).
        connectivity_radius: soft bound on ||chi_FL|| [m] (the sensing radius less a margin), None: off.
        motor_lag_model: actuator time constant tau [s] of the prediction model (beyond the paper), None: off.
        estimator: ``EstimatorConfig`` of the disturbance EKF (the offset-free NMPC, beyond the paper), None: off.
    """

    def __init__(self, params, chi_hat_FL, weights=None, delta: float = 0.05, horizon: int = 20,
                 options: SolverOptions | None = None, substeps: int = RK4_SUBSTEPS,
                 connectivity_radius: float | None = None, motor_lag_model: float | None = None,
                 estimator: EstimatorConfig | None = None):
        self.params = params
        self.chi_hat = np.asarray(chi_hat_FL, dtype=float).reshape(3)
        self.weights = resolve_weights(weights)
        self.delta = float(delta)
        self.horizon = int(horizon)
        self.connectivity_radius = connectivity_radius
        self.augmentation = ModelAugmentation(params, delta, InputLimits.from_params(params).u_hover,
                                              motor_lag_model, estimator, substeps)
        self.spec = follower_spec(params, self.weights, delta, horizon, substeps, connectivity_radius,
                                  offset_free=estimator is not None, lag_alpha=lag_alpha(motor_lag_model, delta))
        self.solver = OcpSolver(self.spec, options)

    def reset(self) -> None:
        self.solver.reset()
        self.augmentation.reset()

    @property
    def last_stats(self) -> dict:
        if not self.augmentation.active:
            return self.solver.last_stats
        return {**self.solver.last_stats, **self.augmentation.stats()}

    def fallback(self, reason: str) -> np.ndarray:
        """A step without a solve (``OcpSolver.fallback``); the lag state and the estimator see its input."""
        u = self.solver.fallback(reason)
        self.augmentation.applied(u)
        return u

    def solve(self, xi: np.ndarray, chi_FL: np.ndarray, v_L: np.ndarray, v_hat_L: np.ndarray) -> np.ndarray:
        """Physical input u(k|k) for own state ``xi`` (13), measured chi_FL(k) (3, body frame, eq. 6), and the
        leader's velocity v_L and reference v_hat_L (inertial) from the last broadcast w_L (eq. 8)."""
        e0 = self.chi_hat - np.asarray(chi_FL, dtype=float).reshape(3)  # eq. 9b
        xi = np.asarray(xi, dtype=float).reshape(STATE_DIM)
        aug = self.augmentation
        z0 = np.concatenate([xi, e0, aug.z_tail()])
        p = np.concatenate([np.asarray(v_L, dtype=float).reshape(3), np.asarray(v_hat_L, dtype=float).reshape(3),
                            self.chi_hat, aug.p_tail(xi)])
        u = self.solver.solve(z0, p, np.zeros((0, self.horizon + 1)))
        aug.applied(u)
        return u

    @property
    def plan(self) -> np.ndarray:
        """The current (already shifted) input plan, shape (N, 4)."""
        return self.solver.U.reshape(self.horizon, INPUT_DIM)
