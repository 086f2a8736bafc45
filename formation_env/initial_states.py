"""Initial states for ``reset(options={"initial_states": ...})``: quads level and at rest, at given positions/yaws.

>>> import formation_env
>>> env = formation_env.parallel_env("paper-2")
>>> states = formation_env.hover_states([(0, 0, 1), (0, 1, 1), (0, -1, 1)], yaw_deg=[0, 10, -10])
>>> observations, infos = env.reset(seed=0, options={"initial_states": states})
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from formation_env.dynamics import OMEGA, POS, QUAT, STATE_DIM, VEL, quat_multiply
from formation_env.termination import POSITION_BOUND, VELOCITY_BOUND, min_pair_distance
from formation_env.validation import check_int, check_real, check_vector

if TYPE_CHECKING:
    from formation_env.scenarios import Scenario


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


@dataclass(frozen=True)
class RandomStart:
    """Random starts (env option ``random_start``): every quad with a random attitude and velocity, every follower
    displaced from its slot, still inside the sensing radius (eq. 5).

    Per agent, leader first, from the env's generator: yaw psi ~ U[-max_yaw_deg, max_yaw_deg]; a tilt of
    U[0, max_tilt_deg] about a horizontal axis of random direction (applied after the yaw, so the body z axis is
    tilted by exactly that angle); a velocity of U[0, max_speed] in a direction uniform on the sphere; body rates 0.
    Each follower's position is its slot (``x_L - chi_hat_FL``, R_hat = I) plus a displacement uniform in a ball of
    radius ``max_displacement``; the positions are redrawn until every follower is within ``radius_fraction`` r of the
    leader and every pair at least ``min_pair_distance`` apart.

    Attributes:
        max_yaw_deg: [deg], in [0, 180].
        max_tilt_deg: [deg], in [0, 60) (60 deg is the default flip limit).
        max_speed: [m/s], at most ``termination.VELOCITY_BOUND`` (v_max of eq. 3 is 0.1 m/s: a start above it must
            first be braked).
        max_displacement: [m], at most ``termination.POSITION_BOUND``.
        radius_fraction: in (0, 1].
        min_pair_distance: [m], at most ``termination.POSITION_BOUND``.
        leader_position: [m], each component within +-``termination.POSITION_BOUND`` (the bounds of
            ``initial_states``); 2 m up (the paper's start is at 1 m), so that with the option ``ground`` a follower
            displaced 0.5 m down and starting at 0.3 m/s downwards still has 1.5 m to recover in.
        max_tries: rejection-sampling budget of the positions (ValueError beyond it).
    """

    max_yaw_deg: float = 180.0
    max_tilt_deg: float = 20.0
    max_speed: float = 0.3
    max_displacement: float = 0.5
    radius_fraction: float = 0.9
    min_pair_distance: float = 0.5
    leader_position: tuple[float, float, float] = (0.0, 0.0, 2.0)
    max_tries: int = 1000

    def __post_init__(self) -> None:
        check_real("RandomStart.max_yaw_deg", self.max_yaw_deg, 0.0, 180.0)
        check_real("RandomStart.max_tilt_deg", self.max_tilt_deg, 0.0, 60.0, high_open=True)
        check_real("RandomStart.max_speed", self.max_speed, 0.0, VELOCITY_BOUND, why="termination.VELOCITY_BOUND")
        check_real("RandomStart.max_displacement", self.max_displacement, 0.0, POSITION_BOUND,
                   why="termination.POSITION_BOUND")
        check_real("RandomStart.radius_fraction", self.radius_fraction, 0.0, 1.0, low_open=True)
        check_real("RandomStart.min_pair_distance", self.min_pair_distance, 0.0, POSITION_BOUND,
                   why="termination.POSITION_BOUND")
        check_int("RandomStart.max_tries", self.max_tries, minimum=1, maximum=10**7)
        object.__setattr__(self, "leader_position", check_vector(
            "RandomStart.leader_position", self.leader_position, 3, POSITION_BOUND, "m",
            why="termination.POSITION_BOUND"))

    def __call__(self, scenario: Scenario, rng: np.random.Generator) -> np.ndarray:
        n = scenario.n_followers + 1
        leader = np.asarray(self.leader_position, dtype=np.float64)
        slots = np.vstack([leader, leader - scenario.chi_hat_FL_array])
        reach = self.radius_fraction * scenario.sensing_radius
        for _ in range(self.max_tries):
            direction = rng.standard_normal((n, 3))
            direction /= np.linalg.norm(direction, axis=1, keepdims=True)
            radius = self.max_displacement * rng.random(n) ** (1.0 / 3.0)  # uniform in the ball
            positions = slots + direction * radius[:, None]
            positions[0] = leader
            inside = np.linalg.norm(positions[1:] - leader, axis=1) <= reach
            if inside.all() and min_pair_distance(positions) >= self.min_pair_distance:
                break
        else:
            raise ValueError(f"RandomStart: no start with every follower within {reach:.3f} m of the leader and "
                             f"pairs >= {self.min_pair_distance} m apart in {self.max_tries} draws for scenario "
                             f"{scenario.name!r}; lower max_displacement or min_pair_distance")
        yaw = np.radians(rng.uniform(-self.max_yaw_deg, self.max_yaw_deg, n))
        tilt = np.radians(rng.uniform(0.0, self.max_tilt_deg, n))
        tilt_axis = rng.uniform(0.0, 2.0 * np.pi, n)
        velocity = rng.standard_normal((n, 3))
        velocity *= (rng.uniform(0.0, self.max_speed, n) / np.linalg.norm(velocity, axis=1))[:, None]
        states = np.zeros((n, STATE_DIM))
        states[:, POS] = positions
        states[:, VEL] = velocity
        q_yaw = np.column_stack([np.zeros(n), np.zeros(n), np.sin(yaw / 2), np.cos(yaw / 2)])
        s = np.sin(tilt / 2)
        q_tilt = np.column_stack([np.cos(tilt_axis) * s, np.sin(tilt_axis) * s, np.zeros(n), np.cos(tilt / 2)])
        states[:, QUAT] = quat_multiply(q_tilt, q_yaw)  # rotate by the yaw, then by the tilt
        return states

