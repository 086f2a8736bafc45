"""Initial states for ``reset(options={"initial_states": ...})``: quads level and at rest, at given positions/yaws.

>>> import formation_env
>>> env = formation_env.parallel_env("paper-2")
>>> states = formation_env.hover_states([(0, 0, 1), (0, 1, 1), (0, -1, 1)], yaw_deg=[0, 10, -10])
>>> observations, infos = env.reset(seed=0, options={"initial_states": states})
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from formation_env.dynamics import OMEGA, POS, QUAT, STATE_DIM, VEL


def hover_states(positions: Sequence[Sequence[float]], yaw_deg: float | Sequence[float] = 0.0,
                 velocities: Sequence[Sequence[float]] | None = None) -> np.ndarray:
    """States (n, 13), one row per agent (leader first): level, zero body rates, at ``positions`` (n, 3) [m].

    Args:
        positions: inertial positions [m], one row per agent.
        yaw_deg: heading of each agent about the vertical (one value for all, or n) [deg]; q = (0, 0, sin(psi/2),
            cos(psi/2)) (x, y, z, w).
        velocities: inertial velocities (n, 3) [m/s] (default at rest).
    """
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"hover_states: positions must be (n, 3), got shape {pos.shape}")
    n = pos.shape[0]
    yaw = np.radians(np.broadcast_to(np.asarray(yaw_deg, dtype=np.float64), (n,)))
    states = np.zeros((n, STATE_DIM))
    states[:, POS] = pos
    if velocities is not None:
        vel = np.asarray(velocities, dtype=np.float64)
        if vel.shape != (n, 3):
            raise ValueError(f"hover_states: velocities must be ({n}, 3), got shape {vel.shape}")
        states[:, VEL] = vel
    states[:, QUAT.start + 2] = np.sin(yaw / 2.0)
    states[:, QUAT.start + 3] = np.cos(yaw / 2.0)
    states[:, OMEGA] = 0.0
    return states
