"""Leader NMPC, eqs. 11-15 of the paper.

The leader minimises (eq. 11), over u_L(k..k+N-1)::

    sum_{n=0}^{N-1} [ ||e_vL(k+n)||_{Q_V} + ||e_u(k+n)||_{Q_R}        (12a, J_P)
                    + ||e_LF(k+n)||_{Q_F}                             (12b, J_Q)
                    + Q_A e_R(k+n)^2 ]                                 (12c, J_A)
    + ||e_vL(k+N)||_{Q_N}                                              (12d, J_V, terminal)

subject to the dynamics (eq. 2), u in U (eq. 4) and ||v|| <= v_max (eq. 3, softened), where

* e_vL = v_hat_L(k+n) - v_L(k+n) (inertial, eq. 9a) with the reference preview v_hat_L(k..k+N) of eq. 19 (the
  leader alone knows the path);
* e_LF = sum_{F_i in N_L} (chi_hat_LF_i - chi_LF_i) (eqs. 9a, 14). **As printed, the followers' error vectors are
  summed before the norm, so errors of opposite followers cancel** (F1 and F2 of paper-2 mirror each other, and
  a symmetric displacement of both is invisible to the leader). That is the default
  (``leader_error_mode="sum"``); ``"sum_of_squares"`` uses sum_i ||chi_hat_LF_i - chi_LF_i||^2_{Q_F} instead.
* each follower's error is predicted with the geometric propagation Upsilon of eq. 13 in the error form of eq. 15,
  starting from the leader's range/bearing measurement chi_LF_i(k) = d_LF_i beta_LF_i (eq. 6)::

      e_i(k+n+1) = e_i - e_i / ||e_i|| * max(0, v_max_i - ||v_L(k+n)||) * (1 - exp(-alpha ||e_i||)) * delta

  i.e. the follower is assumed to close its error at the speed left over by the leader's motion, saturating
  with the distance at rate alpha [1/m] (a tuning parameter, ``DEFAULT_ALPHA``). (v_max - ||v_L||) is clamped
  at 0 (no negative speed budget). e / ||e|| (1 - exp(-alpha ||e||)) is evaluated with a smoothed norm so that it tends
  to alpha e at e = 0. ||v_L|| in eq. 13 is smoothed as sqrt(||v_L||^2 + eps^2), eps = 0.01 m/s: the exact norm
  has a cone at v_L = 0, exactly where the formation term pushes the leader at start-up, and a Gauss-Newton
  linearisation there flips direction every iteration (diverging closed loop). The smoothing changes the predicted
  closing speed by at most eps = 10 % of v_max at rest and by < 1 % above 0.07 m/s.
* a follower outside the sensing radius drops out of N_L for that solve through a 0/1 mask parameter (no rebuild).
* connectivity (section 2's claim, not a term of the paper's OCP): optionally ||chi_LF_i(k+n)|| <= r - margin for
  every visible follower on every predicted stage, softened (``weights.connectivity_residual``).

The desired attitude is R_hat = I (section 5).

Choice of alpha (closed loop, paper-5, seed 0, Q_A = 1000): eq. 13 makes slowing down pay for the leader (the
predicted closing speed is v_max - ||v_L||), and in "sum" mode the five followers' errors do not cancel. With
alpha >= 2 1/m the leader settles below v_hat, the followers (which track the broadcast v_hat, eq. 9b) drift
ahead of their slots, and the team deadlocks about 7 cm off formation; alpha = 1 reaches formation in 3.4 s and
alpha = 0.5 (default) in 2.9 s with the lowest closed-loop cost (paper-2: 2.7 s).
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
    steady_input,
)
from baselines.nmpc.ocp import OcpSpec, SolverOptions
from baselines.nmpc.solver import OcpSolver
from baselines.nmpc.weights import NmpcWeights, connectivity_residual, resolve_weights, sqrt_weight

CONNECTIVITY_SMOOTHING = 1e-3  # residual units (sqrt(cost)); the merged connectivity row is smooth at 0

DEFAULT_ALPHA = 0.5  # [1/m], eq. 13; see the module docstring for the choice
_EPS = 1e-9
SPEED_SMOOTHING = 0.01  # [m/s] ||v_L|| ~ sqrt(||v_L||^2 + eps^2) in eq. 13 (smooth at v_L = 0, see docstring)


def leader_spec(params, n_followers: int, weights: NmpcWeights, alpha: float = DEFAULT_ALPHA,
                delta: float = 0.05, horizon: int = 20, substeps: int = RK4_SUBSTEPS,
                connectivity_radius: float | None = None, offset_free: bool = False,
                lag_alpha: float | None = None) -> OcpSpec:
    """The leader OCP (eqs. 11-15). z = [xi (13), e_1..e_M (3M)], p = [mask (M), v_max_F (M), chi_hat_LF (3M)],
    p_k = v_hat (3).

    ``connectivity_radius``: if given, the soft constraint ||chi_LF_i|| <= radius on every predicted stage for
    every visible follower (``connectivity_residual``); None leaves it out.

    Beyond the paper (``augment.py``), as ``follower_spec``: ``offset_free`` appends the disturbance d (6) to p,
    ``lag_alpha`` the applied input u_a (4) to z. Neither: the paper's OCP.
    """
    m = int(n_followers)
    limits = InputLimits.from_params(params)
    n_lag = 0 if lag_alpha is None else INPUT_DIM
    z = ca.SX.sym("z", STATE_DIM + 3 * m + n_lag)
    u = ca.SX.sym("u", INPUT_DIM)
    p = ca.SX.sym("p", 5 * m + (DISTURBANCE_DIM if offset_free else 0))
    dist = p[5 * m:5 * m + DISTURBANCE_DIM] if offset_free else None  # the disturbance d
    pk = ca.SX.sym("v_hat", 3)
    xi = z[:STATE_DIM]
    v, q = xi[3:6], xi[6:10]
    speed = ca.SX.sym("s", 1)  # ||v_L||, smoothed (see module docstring), an input of dynamics_s
    e_next = []
    for i in range(m):
        e = z[STATE_DIM + 3 * i: STATE_DIM + 3 * i + 3]
        d = ca.sqrt(ca.dot(e, e) + _EPS ** 2)
        closing = ca.fmax(p[m + i] - speed, 0.0)  # eq. 13: (v_max - ||v_L||), clamped at 0
        e_next.append(e - e / d * closing * (1.0 - ca.exp(-alpha * d)) * delta)  # eq. 15 (error form of eq. 13)
    if lag_alpha is None:
        z_next = ca.vertcat(discrete_step(xi, u, params, delta, substeps, dist), *e_next)
    else:  # the rotors get the lagged input (model.lagged_input), held over the period
        u_a = lagged_input(z[STATE_DIM + 3 * m:], u, lag_alpha)
        z_next = ca.vertcat(discrete_step(xi, u_a, params, delta, substeps, dist), *e_next, u_a)
    dynamics_s = ca.Function("leader_fs", [z, u, p, pk, speed], [z_next])
    z_next_v = dynamics_s(z, u, p, pk, ca.sqrt(ca.dot(v, v) + SPEED_SMOOTHING ** 2))
    dynamics = ca.Function("leader_f", [z, u, p, pk], [z_next_v])
    sq_f = sqrt_weight(weights, "q_F")
    errs = [p[i] * z[STATE_DIM + 3 * i: STATE_DIM + 3 * i + 3] for i in range(m)]
    if weights.leader_error_mode == "sum":
        r_form = [sq_f * sum(errs[1:], errs[0])]  # eqs. 9a / 14: vectors summed, then the norm (12b)
    else:
        r_form = [sq_f * e for e in errs]  # sum of per-follower squared norms
    u_ref = limits.u_hover if dist is None else steady_input(dist, params)
    e_u = (u - u_ref) / limits.u_scale
    r = ca.vertcat(
        *r_form,  # 12b
        sqrt_weight(weights, "q_V") * (pk - v),  # 12a, velocity part (inertial, eq. 9a)
        sqrt_weight(weights, "q_R") * e_u,  # 12a, input part
        np.sqrt(weights.q_A) * attitude_error(q),  # 12c
    )
    if connectivity_radius is not None:  # chi_LF_i = chi_hat_LF_i - e_i, masked by visibility
        chi = [p[2 * m + 3 * i: 2 * m + 3 * i + 3] - z[STATE_DIM + 3 * i: STATE_DIM + 3 * i + 3] for i in range(m)]
        excess = ca.vertcat(*[p[i] * connectivity_residual(chi[i], connectivity_radius) for i in range(m)])
        # one row for all followers, ||excess|| smoothed at 0 as ||excess||^2 / sqrt(||excess||^2 + eps^2): the same
        # cost (to eps^2 / 2), 1 row instead of M
        sq = ca.dot(excess, excess)
        r = ca.vertcat(r, sq / ca.sqrt(sq + CONNECTIVITY_SMOOTHING ** 2))
    residual = ca.Function("leader_r", [z, u, p, pk], [r])
    terminal = ca.Function("leader_rN", [z, p, pk], [sqrt_weight(weights, "q_N") * (pk - v)])  # 12d
    name = f"leader_M{m}_N{horizon}_{weights.leader_error_mode}" + ("" if connectivity_radius is None else "_conn") \
        + ("_of" if offset_free else "") + ("" if lag_alpha is None else "_lag")
    return OcpSpec(name, STATE_DIM + 3 * m + n_lag, int(p.shape[0]), 3, horizon, dynamics, residual, terminal, limits,
                   float(params.v_max), dynamics_s=dynamics_s, speed_smoothing=SPEED_SMOOTHING, delta=float(delta))


class LeaderNmpc:
    """Leader NMPC (eqs. 11-15) on plain arrays.

    Args:
        params: the leader's ``QuadrotorParams``.
        chi_hat_LF: (M, 3) desired relative positions of the followers in the leader's body frame (eq. 7) [m].
        follower_v_max: v_max of each follower (eq. 13), scalar or (M,) [m/s]; default the leader's v_max.
        weights: env ``CostWeights`` or None (the env's defaults).
        alpha: eq. 13's tuning parameter [1/m].
        delta: sampling time [s].
        horizon: N.
        options: ``SolverOptions``.
        connectivity_radius: soft bound on ||chi_LF_i|| [m] (the sensing radius less a margin), None: off.
        motor_lag_model: actuator time constant tau [s] of the prediction model (beyond the paper), None: off.
        estimator: ``EstimatorConfig`` of the disturbance EKF (the offset-free NMPC, beyond the paper), None: off.
    """

    def __init__(self, params, chi_hat_LF, follower_v_max=None, weights=None, alpha: float = DEFAULT_ALPHA,
                 delta: float = 0.05, horizon: int = 20, options: SolverOptions | None = None,
                 substeps: int = RK4_SUBSTEPS, connectivity_radius: float | None = None,
                 motor_lag_model: float | None = None, estimator: EstimatorConfig | None = None):
        self.params = params
        self.chi_hat = np.asarray(chi_hat_LF, dtype=float).reshape(-1, 3)
        self.m = self.chi_hat.shape[0]
        vmax = params.v_max if follower_v_max is None else follower_v_max
        self.follower_v_max = np.broadcast_to(np.asarray(vmax, dtype=float), (self.m,)).copy()
        self.weights = resolve_weights(weights)
        self.alpha = float(alpha)
        self.delta = float(delta)
        self.horizon = int(horizon)
        self.connectivity_radius = connectivity_radius
        self.augmentation = ModelAugmentation(params, delta, InputLimits.from_params(params).u_hover,
                                              motor_lag_model, estimator, substeps)
        self.spec = leader_spec(params, self.m, self.weights, self.alpha, delta, horizon, substeps,
                                connectivity_radius, offset_free=estimator is not None,
                                lag_alpha=lag_alpha(motor_lag_model, delta))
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

    def solve(self, xi: np.ndarray, chi_LF: np.ndarray, visible: np.ndarray, v_hat: np.ndarray) -> np.ndarray:
        """Physical input u(k|k).

        Args:
            xi: the leader's state (13).
            chi_LF: (M, 3) measured relative positions of the followers, leader body frame (eq. 6); rows of
                invisible followers are ignored.
            visible: (M,) 0/1, follower inside the sensing radius (eq. 5).
            v_hat: (N + 1, 3) reference velocity v_hat_L at k, k+1, .., k+N (eq. 19).
        """
        vis = (np.asarray(visible, dtype=float).reshape(self.m) > 0.5).astype(float)
        chi = np.asarray(chi_LF, dtype=float).reshape(self.m, 3)
        e0 = np.where(vis[:, None] > 0, self.chi_hat - chi, 0.0)  # eq. 14 per follower
        xi = np.asarray(xi, dtype=float).reshape(STATE_DIM)
        aug = self.augmentation
        z0 = np.concatenate([xi, e0.ravel(), aug.z_tail()])
        p = np.concatenate([vis, self.follower_v_max, self.chi_hat.ravel(), aug.p_tail(xi)])
        P = np.asarray(v_hat, dtype=float).reshape(self.horizon + 1, 3).T
        u = self.solver.solve(z0, p, P)
        aug.applied(u)
        return u

    @property
    def plan(self) -> np.ndarray:
        return self.solver.U.reshape(self.horizon, INPUT_DIM)
