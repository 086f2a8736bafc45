"""Cost weights of the NMPC stage costs (eqs. 12, 17), shared with the env's reward.

The paper gives no values. The env's ``formation_env.rewards.CostWeights`` is the single source of the defaults;
``NmpcWeights.resolve`` reads it when available (any object with the same fields works) and otherwise uses the
same documented defaults. All weighted norms are squared, ``||e||_Q = e^T Q e`` with diagonal Q.

Tuning note (closed loop, 40 s, seed 0): the attitude term Q_A e_R^2 is quartic in the rotation angle
(e_R = 2 sin^2(angle / 2)), so with Q_A = 1 nothing holds the yaw, which the formation error in the body frame
(eqs. 9b, 18) does not fix either: the followers drift by 10-15 deg of yaw and paper-2 ends 10 cm off formation
(RMS). Q_A = 1000 holds the yaw (10 deg costs about as much as 5 cm of formation error) while a 0.01 rad tilt,
enough for the accelerations of this task, costs nothing: paper-2 reaches formation (all errors < 5 cm) at
t = 2.55 s and paper-5 at 2.9 s, final RMS 0.5 cm. Recommended default: q_A = 1000, the rest as below.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class NmpcWeights:
    """Diagonal weights: formation Q_F (3), velocity Q_V (3), input Q_R (4, on the dimensionless deviation from
    hover), attitude Q_A (scalar), terminal velocity Q_N (3); and the leader's formation-error mode
    ("sum": eq. 9a as printed, sum of error vectors then norm; "sum_of_squares": sum of per-follower norms)."""

    q_F: tuple = (10.0, 10.0, 10.0)
    q_V: tuple = (10.0, 10.0, 10.0)
    q_R: tuple = (0.1, 0.1, 0.1, 0.1)
    q_A: float = 1.0
    q_N: tuple = (10.0, 10.0, 10.0)
    leader_error_mode: str = "sum"

    def __post_init__(self) -> None:
        for name, size in (("q_F", 3), ("q_V", 3), ("q_R", 4), ("q_N", 3)):
            value = np.broadcast_to(np.asarray(getattr(self, name), dtype=float), (size,))
            if np.any(value < 0) or not np.all(np.isfinite(value)):
                raise ValueError(f"NmpcWeights.{name} must be finite and >= 0, got {getattr(self, name)!r}")
            object.__setattr__(self, name, tuple(float(x) for x in value))
        object.__setattr__(self, "q_A", float(np.asarray(self.q_A).reshape(-1)[0]))
        if self.leader_error_mode not in ("sum", "sum_of_squares"):
            raise ValueError(f"leader_error_mode must be 'sum' or 'sum_of_squares', got {self.leader_error_mode!r}")

    @classmethod
    def resolve(cls, weights=None) -> "NmpcWeights":
        """``weights`` (NmpcWeights, env CostWeights or None -> the env's defaults) as NmpcWeights."""
        if isinstance(weights, cls):
            return weights
        if weights is None:
            try:
                from formation_env.rewards import CostWeights
            except ImportError:
                return cls()
            weights = CostWeights()
        fields = {}
        for name in ("q_F", "q_V", "q_R", "q_A", "q_N", "leader_error_mode"):
            if hasattr(weights, name):
                fields[name] = getattr(weights, name)
        return cls(**fields)

    def sqrt(self, name: str) -> np.ndarray:
        return np.sqrt(np.atleast_1d(np.asarray(getattr(self, name), dtype=float)))
