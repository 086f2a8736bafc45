"""Episode-ending events: a flipped quad, a collision, a non-finite or out-of-bounds state (and, optionally, a lost
follower).

A state is out of bounds when a position, velocity or body-rate component exceeds ``STATE_BOUNDS`` (10^6 m,
10^4 m/s, 10^4 rad/s): no quad of this task gets near them, and inside them every observation, reward and info is
finite (float32). Initial states outside them are rejected by ``reset``.
"""

from __future__ import annotations

import numba
import numpy as np

FLIPPED, COLLISION, NONFINITE, DISCONNECTED = "flipped", "collision", "non_finite_state", "disconnected"
OUT_OF_BOUNDS = "state_out_of_bounds"
UNDEFINED_COST = (NONFINITE, OUT_OF_BOUNDS)
"""Reasons whose final state has no meaningful stage cost: the step's reward is ``-CostWeights.crash_penalty``."""

POSITION_BOUND, VELOCITY_BOUND, RATE_BOUND = 1e6, 1e4, 1e4
STATE_BOUNDS = np.array([POSITION_BOUND] * 3 + [VELOCITY_BOUND] * 3 + [1.0] * 4 + [RATE_BOUND] * 3)
"""Largest magnitude of each state component (x [m], v [m/s], q, omega [rad/s]) inside physical bounds."""


@numba.njit(cache=True)
def _check(states: np.ndarray, cos_max_tilt: float, collision_distance: float, bounds: np.ndarray) -> int:
    """0 = fine, 1 = flipped (body z tilted past the limit), 2 = collision, 3 = non-finite state, 4 = a state
    component beyond ``bounds``."""
    n = states.shape[0]
    for i in range(n):
        for j in range(states.shape[1]):
            if not np.isfinite(states[i, j]):
                return 3
    for i in range(n):
        for j in range(states.shape[1]):
            if abs(states[i, j]) > bounds[j] + 1e-9:
                return 4
    for i in range(n):
        qx, qy = states[i, 6], states[i, 7]
        if 1.0 - 2.0 * (qx * qx + qy * qy) < cos_max_tilt:  # R(q)[2, 2] = cos(tilt)
            return 1
    limit = collision_distance * collision_distance
    for i in range(n):
        for j in range(i + 1, n):
            dx = states[i, 0] - states[j, 0]
            dy = states[i, 1] - states[j, 1]
            dz = states[i, 2] - states[j, 2]
            if dx * dx + dy * dy + dz * dz < limit:
                return 2
    return 0


@numba.njit(cache=True)
def min_pair_distance(positions: np.ndarray) -> float:
    """Smallest distance between any two rows of ``positions`` (n, 3) [m] (inf for n < 2)."""
    best = np.inf
    for i in range(positions.shape[0]):
        for j in range(i + 1, positions.shape[0]):
            dx = positions[i, 0] - positions[j, 0]
            dy = positions[i, 1] - positions[j, 1]
            dz = positions[i, 2] - positions[j, 2]
            best = min(best, dx * dx + dy * dy + dz * dz)
    return np.sqrt(best)


_REASONS = ("", FLIPPED, COLLISION, NONFINITE, OUT_OF_BOUNDS)


def termination_reason(states: np.ndarray, cos_max_tilt: float, collision_distance: float) -> str:
    """Why the team's episode must end now ("" if it need not): a tilt whose cosine is below ``cos_max_tilt``
    (``cos(radians(scenario.max_tilt_deg))``), two quads closer than ``collision_distance`` [m], a non-finite
    state, or a state beyond ``STATE_BOUNDS``."""
    return _REASONS[_check(states, cos_max_tilt, collision_distance, STATE_BOUNDS)]
