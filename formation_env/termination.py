"""Episode-ending events: a flipped quad, a collision, a non-finite or out-of-bounds state (and, optionally, a lost
follower or a quad on the ground).

A state is out of bounds when a position, velocity or body-rate component exceeds ``STATE_BOUNDS`` (10^6 m,
10^4 m/s, 10^4 rad/s): no quad of this task gets near them, and inside them every observation, reward and info is
finite (float32). Initial states outside them are rejected by ``reset``.

``info["termination_reason"]`` is a numeric code (so that every info value is a number, as TorchRL and RLlib need);
``TERMINATION_REASONS[code]`` is its name: 0 "" (not terminated), 1 "flipped", 2 "collision", 3 "non_finite_state",
4 "state_out_of_bounds", 5 "disconnected", 6 "ground" (option ``ground``: a team quad reached z = 0), and, for one
agent only, 7 "failed" (option ``failure_follower``: that follower left the team; the others go on).
"""

from __future__ import annotations

import numba
import numpy as np

FLIPPED, COLLISION, NONFINITE, DISCONNECTED = "flipped", "collision", "non_finite_state", "disconnected"
GROUND, FAILED = "ground", "failed"
OUT_OF_BOUNDS = "state_out_of_bounds"
UNDEFINED_COST = (NONFINITE, OUT_OF_BOUNDS)
"""Reasons whose final state has no meaningful stage cost: the step's reward is ``-CostWeights.crash_penalty``."""
NOT_TERMINATED_CODE, FLIPPED_CODE, COLLISION_CODE, NONFINITE_CODE, OUT_OF_BOUNDS_CODE, DISCONNECTED_CODE = range(6)
GROUND_CODE, FAILED_CODE = 6, 7
TERMINATION_REASONS = ("", FLIPPED, COLLISION, NONFINITE, OUT_OF_BOUNDS, DISCONNECTED, GROUND, FAILED)
"""Name of each termination code (index = code)."""

POSITION_BOUND, VELOCITY_BOUND, RATE_BOUND = 1e6, 1e4, 1e4
STATE_BOUNDS = np.array([POSITION_BOUND] * 3 + [VELOCITY_BOUND] * 3 + [1.0] * 4 + [RATE_BOUND] * 3)
"""Largest magnitude of each state component (x [m], v [m/s], q, omega [rad/s]) inside physical bounds."""


@numba.njit(cache=True)
def _check(states: np.ndarray, active: np.ndarray, cos_max_tilt: float, collision_distance: float,
           bounds: np.ndarray, ground: bool) -> int:
    """The team's termination code (the named ``*_CODE`` constants): ``NOT_TERMINATED_CODE``, ``NONFINITE_CODE``
    (a non-finite state), ``OUT_OF_BOUNDS_CODE`` (a state component beyond ``bounds``), ``FLIPPED_CODE`` (body z
    tilted past the limit), ``GROUND_CODE`` (z <= 0, when ``ground``), ``COLLISION_CODE``, checked in this order over
    the quads in the team (``active``)."""
    n = states.shape[0]
    for i in range(n):
        for j in range(states.shape[1]):
            if active[i] and not np.isfinite(states[i, j]):
                return NONFINITE_CODE
    for i in range(n):
        for j in range(states.shape[1]):
            if active[i] and abs(states[i, j]) > bounds[j] + 1e-9:
                return OUT_OF_BOUNDS_CODE
    for i in range(n):
        qx, qy = states[i, 6], states[i, 7]
        if active[i] and 1.0 - 2.0 * (qx * qx + qy * qy) < cos_max_tilt:  # R(q)[2, 2] = cos(tilt)
            return FLIPPED_CODE
    if ground:
        for i in range(n):
            if active[i] and states[i, 2] <= 0.0:
                return GROUND_CODE
    limit = collision_distance * collision_distance
    for i in range(n):
        for j in range(i + 1, n):
            if not (active[i] and active[j]):
                continue
            dx = states[i, 0] - states[j, 0]
            dy = states[i, 1] - states[j, 1]
            dz = states[i, 2] - states[j, 2]
            if dx * dx + dy * dy + dz * dz < limit:
                return COLLISION_CODE
    return NOT_TERMINATED_CODE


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


class TerminationCode(int):
    """``info["termination_reason"]``: an int (numeric for TorchRL / RLlib / numpy) that prints as its name.

    ``format(code)`` / ``str(code)`` / ``code.name`` give the name (``f"{code:9s}"`` pads it, ``f"{code:d}"`` gives
    the number). It is an ``int`` in every other respect: equality and hash are the number's, so ``code == 2``,
    ``2 in {code}`` and ``{code: ...}[2]`` agree. It does not compare equal to its name (no hash can agree with both
    an int's and a string's equality): compare ``code.name == "collision"``, ``str(code) == "collision"`` or
    ``code == COLLISION_CODE``. ``bool(code)`` is False only for 0 (not terminated).
    """

    __slots__ = ()

    @property
    def name(self) -> str:
        """The reason's name, ``TERMINATION_REASONS[code]`` ("" for 0)."""
        return TERMINATION_REASONS[int(self)]

    def __str__(self) -> str:
        return TERMINATION_REASONS[int(self)]

    def __repr__(self) -> str:
        return f"TerminationCode({int(self)}, {str(self)!r})"

    def __format__(self, spec: str) -> str:
        return format(str(self), spec) if spec == "" or spec.endswith("s") else int.__format__(self, spec)


TERMINATION_CODES = tuple(TerminationCode(c) for c in range(len(TERMINATION_REASONS)))
"""The ``TerminationCode`` of each code, reused by the envs (no allocation per step)."""


def termination_name(code: int) -> str:
    """The name of a termination code ("" for 0, not terminated); unknown codes raise ``ValueError``."""
    if int(code) != code or not 0 <= code < len(TERMINATION_REASONS):
        raise ValueError(f"unknown termination code {code!r}; codes: {dict(enumerate(TERMINATION_REASONS))}")
    return TERMINATION_REASONS[int(code)]


def start_problem(states: np.ndarray, names: list[str], cos_max_tilt: float, collision_distance: float,
                  ground: bool = False) -> str | None:
    """Why an episode started from ``states`` (n, 13) would already be over (None if it would not): the first
    quad (of ``names``, leader first) tilted past the limit, the first pair closer than ``collision_distance``,
    or with ``ground`` the first quad at z <= 0. The message names the agents and the state field."""
    qx, qy = states[:, 6], states[:, 7]
    cos_tilt = 1.0 - 2.0 * (qx * qx + qy * qy)  # R(q)[2, 2], as _check
    for i in np.flatnonzero(cos_tilt < cos_max_tilt):
        tilt = np.degrees(np.arccos(np.clip(cos_tilt[i], -1.0, 1.0)))
        return (f"q of {names[i]!r} tilts its body z axis {tilt:.1f} deg from vertical, past the flip limit "
                f"{np.degrees(np.arccos(cos_max_tilt)):.1f} deg (it would start {FLIPPED!r})")
    if ground:
        for i in np.flatnonzero(states[:, 2] <= 0.0):
            return f"x[2] of {names[i]!r} = {float(states[i, 2])!r} is on the ground z <= 0 (option ground)"
    for i in range(len(states)):
        for j in range(i + 1, len(states)):
            gap = float(np.linalg.norm(states[i, 0:3] - states[j, 0:3]))
            if gap < collision_distance:
                return (f"x of {names[i]!r} and x of {names[j]!r} are {gap:.3f} m apart, closer than "
                        f"collision_distance {collision_distance} m (they would start in {COLLISION!r})")
    return None
