"""Episode-ending events: a flipped quad, a collision, a non-finite state (and, optionally, a lost follower)."""

from __future__ import annotations

import numba
import numpy as np

FLIPPED, COLLISION, NONFINITE, DISCONNECTED = "flipped", "collision", "non_finite_state", "disconnected"


@numba.njit(cache=True)
def _check(states: np.ndarray, cos_max_tilt: float, collision_distance: float) -> int:
    """0 = fine, 1 = flipped (body z tilted past the limit), 2 = collision, 3 = non-finite state."""
    n = states.shape[0]
    for i in range(n):
        for j in range(states.shape[1]):
            if not np.isfinite(states[i, j]):
                return 3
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


_REASONS = ("", FLIPPED, COLLISION, NONFINITE)


def termination_reason(states: np.ndarray, cos_max_tilt: float, collision_distance: float) -> str:
    """Why the team's episode must end now ("" if it need not): a tilt whose cosine is below ``cos_max_tilt``
    (``cos(radians(scenario.max_tilt_deg))``), two quads closer than ``collision_distance`` [m], or a non-finite
    state."""
    return _REASONS[_check(states, cos_max_tilt, collision_distance)]
