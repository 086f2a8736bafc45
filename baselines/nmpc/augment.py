"""Prediction-model options beyond the paper, shared by the leader and follower NMPCs: an actuator-lag state and the
disturbance estimate of the offset-free NMPC.

``ModelAugmentation`` holds the run-time side of both (the OCP side is in ``follower_spec`` / ``leader_spec``):

* ``motor_lag_model = tau`` [s]: the commanded input reaches the rotors through a first-order lag
  (``model.lagged_input``, the plant's own law). The applied input u_a is not measured; the controller knows its
  own commands and runs the lag on them (from u_a = hover at reset, as the env). The OCP's state ends with u_a
  (``z_tail``) and its dynamics apply ``lagged_input(u_a, u)`` to eq. 2.
* ``estimator = EstimatorConfig(...)``: the EKF of ``estimator.DisturbanceEkf`` on the agent's own state; the
  estimate d is the last ``DISTURBANCE_DIM`` entries of the OCP's parameter vector (``p_tail``), so the generated
  code is built once and only its parameter changes at run time.

With neither option every tail is empty and the NMPC is the paper's, bit for bit.
"""

from __future__ import annotations

import time

import numpy as np

from baselines.nmpc.estimator import DisturbanceEkf, EstimatorConfig
from baselines.nmpc.model import INPUT_DIM, lagged_input
from formation_env.disturbances import Disturbances

_EMPTY = np.zeros(0)


def lag_alpha(motor_lag_model: float | None, delta: float) -> float | None:
    """The lag's weight per control period, 1 - exp(-delta / tau) (the env's ``Disturbances.lag_alpha``), or None
    for no lag model. ``ValueError`` for a tau that is not a finite number > 0."""
    if motor_lag_model is None:
        return None
    tau = motor_lag_model
    if isinstance(tau, bool) or not isinstance(tau, (int, float)) or not np.isfinite(tau) or tau <= 0:
        raise ValueError(f"motor_lag_model must be None or a time constant > 0 [s], got {tau!r}")
    return Disturbances(motor_lag=float(tau)).lag_alpha(delta)


class ModelAugmentation:
    """Run-time state of the optional model parts of one agent's NMPC (see the module docstring).

    Args:
        params: the agent's nominal ``QuadrotorParams``.
        delta: control period [s].
        u_hover: the hover input (the lag's state at reset).
        motor_lag_model: actuator time constant tau [s] of the prediction model, or None.
        estimator: ``EstimatorConfig`` of the disturbance EKF, or None (no estimate).
        substeps: RK4 substeps of eq. 2.
    """

    def __init__(self, params, delta: float, u_hover: np.ndarray, motor_lag_model: float | None = None,
                 estimator: EstimatorConfig | None = None, substeps: int | None = None):
        self.alpha = lag_alpha(motor_lag_model, delta)
        self.motor_lag_model = motor_lag_model
        self.u_hover = np.asarray(u_hover, dtype=np.float64).reshape(INPUT_DIM)
        if estimator is not None and not isinstance(estimator, EstimatorConfig):
            raise TypeError(f"estimator must be None or an EstimatorConfig, got {type(estimator).__name__}")
        kwargs = {} if substeps is None else {"substeps": substeps}
        self.ekf = None if estimator is None else DisturbanceEkf(params, delta, estimator, **kwargs)
        self.reset()

    @property
    def active(self) -> bool:
        return self.alpha is not None or self.ekf is not None

    def reset(self) -> None:
        self.u_applied = self.u_hover.copy()  # the lag state (as the env's at reset)
        self.u_plant: np.ndarray | None = None  # the input the plant applied over the last period (for the EKF)
        self.estimator_time = 0.0  # [s] wall time of the last EKF step
        if self.ekf is not None:
            self.ekf.reset()

    def z_tail(self) -> np.ndarray:
        """The OCP state's tail: u_a at this step (before this step's command), or nothing."""
        return _EMPTY if self.alpha is None else self.u_applied.copy()

    def p_tail(self, xi: np.ndarray) -> np.ndarray:
        """The OCP parameter's tail: the estimate d after this step's EKF update on the own state ``xi``, or nothing."""
        if self.ekf is None:
            return _EMPTY
        t0 = time.perf_counter()
        d = self.ekf.update(xi, self.u_plant)
        self.estimator_time = time.perf_counter() - t0
        return d

    def applied(self, u: np.ndarray) -> None:
        """Record the command ``u`` sent this step: the lag state moves on, and the EKF's next prediction uses the
        input the plant applies (the lagged one with a lag model)."""
        u = np.asarray(u, dtype=np.float64).reshape(INPUT_DIM)
        if self.alpha is not None:
            self.u_applied = lagged_input(self.u_applied, u, self.alpha)
            self.u_plant = self.u_applied.copy()
        else:
            self.u_plant = u.copy()

    def stats(self) -> dict:
        """The EKF's ``stats()`` and ``estimator_time`` [s] (its wall time this step; none without an estimator)
        and the lag model's tau (``motor_lag_model`` [s])."""
        out = {} if self.ekf is None else {**self.ekf.stats(), "estimator_time": self.estimator_time}
        if self.alpha is not None:
            out["motor_lag_model"] = float(self.motor_lag_model)
        return out
