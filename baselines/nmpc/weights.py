"""Cost weights of the NMPC stage costs (eqs. 12, 17), shared with the env's reward.

The paper gives no values. The env's ``formation_env.rewards.CostWeights`` is the one definition of the weights
and their defaults: the NMPC uses it directly, so the controllers minimise exactly the stage costs the env
rewards. All weighted norms are squared, ``||e||_Q = e^T Q e`` with diagonal Q.

Tuning note (closed loop, 40 s, seed 0): the attitude term Q_A e_R^2 is quartic in the rotation angle
(e_R = 2 sin^2(angle / 2)), so with Q_A = 1 nothing holds the yaw, which the formation error in the body frame
(eqs. 9b, 18) does not fix either: the followers drift by 10-15 deg of yaw and paper-2 ends 10 cm off formation
(RMS). Q_A = 1000 holds the yaw (10 deg costs about as much as 5 cm of formation error) while a 0.01 rad tilt,
enough for the accelerations of this task, costs nothing: paper-2 reaches formation (all errors < 5 cm) at
t = 2.55 s and paper-5 at 2.9 s, final RMS 0.5 cm. Recommended default: q_A = 1000, the rest as below.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from formation_env.rewards import CostWeights

NmpcWeights = CostWeights  # the NMPC's weights are the env's reward weights (one definition)


CONNECTIVITY_WEIGHT = 1e3
"""[1/m^2] weight of the soft connectivity constraint: 10 cm beyond the bound costs 10, as 1 m of formation error
does with the default q_F = 10."""
CONNECTIVITY_MARGIN = 0.1
"""[m] the NMPCs keep ||chi|| below the sensing radius r less this margin (``make_policies``)."""
_NORM_EPS = 1e-6


def connectivity_residual(chi, radius: float):
    """Soft connectivity constraint ||chi|| <= radius as a least-squares residual (CasADi): sqrt(W) times the
    excess max(0, ||chi|| - radius) [m]; zero (and flat) inside the bound. The paper claims the followers stay
    connected (section 2, eq. 5) but neither OCP constrains it; this is that constraint, softened."""
    norm = ca.sqrt(ca.dot(chi, chi) + _NORM_EPS ** 2)
    return np.sqrt(CONNECTIVITY_WEIGHT) * ca.fmax(norm - float(radius), 0.0)


def resolve_weights(weights: CostWeights | None = None) -> CostWeights:
    """``weights``, or the env's defaults for None; anything else is a ``TypeError``."""
    if weights is None:
        return CostWeights()
    if not isinstance(weights, CostWeights):
        raise TypeError(f"weights must be a formation_env.rewards.CostWeights, got {type(weights).__name__}")
    return weights


def sqrt_weight(weights: CostWeights, name: str) -> np.ndarray:
    """Element-wise square root of the diagonal weight ``name`` (least-squares residual scaling)."""
    return np.sqrt(np.atleast_1d(np.asarray(getattr(weights, name), dtype=float)))
