"""Scenarios: formation geometry (eq. 7), the leader's reference velocity (eq. 19) and initial conditions.

Built in (section 5 of the paper):

* ``paper-2``: chi_hat_{F1 L} = [0, -1, 0] m, chi_hat_{F2 L} = [0, 1, 0] m;
* ``paper-5``: adds chi_hat_{F3 L} = [0.65, -0.65, 0], chi_hat_{F4 L} = [0.65, 0.65, 0], chi_hat_{F5 L} = [1, 0, 0].

chi_hat_{F_i L} is where the leader should appear in follower i's body frame (eq. 7), so with the desired attitude
R_hat = I (section 5) follower i's slot is ``x_L - chi_hat_{F_i L}`` and the leader's desired view of it is
chi_hat_{L F_i} = -chi_hat_{F_i L}.

Choices the paper leaves open (documented here and in docs/scenarios.md):

* sensing radius r = 1.5 m: 50 % margin over the largest |chi_hat| (1 m), so a follower may start 0.25 m off its
  slot and still be connected;
* start (``DisplacedStart``): leader level and at rest at (0, 0, 1) m; each follower level and at rest at its
  slot plus a seeded horizontal displacement drawn uniformly in a 0.25 m disc, redrawn until every pair is at
  least 0.5 m apart and every follower is inside r of the leader.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numba
import numpy as np

from formation_env.dynamics import STATE_DIM, QuadrotorParams
from formation_env.termination import POSITION_BOUND, min_pair_distance
from formation_env.validation import check_int, check_real, check_vector

ReferenceVelocityFn = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class SinusoidalVelocity:
    """The reference velocity of eq. 19: v_hat(t) = [forward, amplitude * sin(frequency * t), 0].

    Eq. 19 prints ``0.06 sin(0.5 * delta * n + k)`` for the preview step n at sample k. Read literally it adds a
    sample index to an angle; it only makes sense with k in seconds, i.e. ``0.06 sin(0.5 t)`` with
    ``t = delta (k + n)`` [s]. That is what this implements.

    Attributes:
        forward: constant x component [m/s] (0.05).
        amplitude: amplitude of the y component [m/s] (0.06).
        frequency: angular frequency of the y component [rad/s] (0.5).
    """

    forward: float = 0.05
    amplitude: float = 0.06
    frequency: float = 0.5

    def __call__(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=np.float64)
        out = np.zeros((*t.shape, 3))
        out[..., 0] = self.forward
        out[..., 1] = self.amplitude * np.sin(self.frequency * t)
        return out


@dataclass(frozen=True)
class ConstantVelocity:
    """A constant reference velocity v_hat(t) = ``velocity`` [m/s] (inertial), e.g. ``ConstantVelocity((0.04, 0, 0))``.

    A ``Scenario`` (and ``custom_scenario``) given a 3-vector instead of a callable as ``v_hat`` wraps it in this.
    """

    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        v = np.asarray(self.velocity)
        if v.shape != (3,) or v.dtype.kind not in "fiu" or not np.all(np.isfinite(v)):
            raise ValueError(f"ConstantVelocity: velocity must be 3 finite numbers [m/s], got {self.velocity!r}")
        object.__setattr__(self, "velocity", tuple(float(c) for c in v))

    def __call__(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=np.float64)
        return np.broadcast_to(np.asarray(self.velocity), (*t.shape, 3)).copy()


class InitialConditionSampler(Protocol):
    """Draws the initial states ``(M + 1, 13)`` (row 0 the leader) of a scenario from the env's generator."""

    def __call__(self, scenario: Scenario, rng: np.random.Generator) -> np.ndarray: ...


@dataclass(frozen=True)
class DisplacedStart:
    """Default start: all quads level and at rest, followers displaced from their slots (seeded).

    Attributes:
        leader_position: leader start [m], each component within +-``termination.POSITION_BOUND`` (the bounds of
            ``initial_states``).
        max_displacement: radius of the horizontal disc a follower's offset from its slot is drawn from [m], at
            most ``termination.POSITION_BOUND``.
        min_pair_distance: minimum distance between any two quads at the start [m], at most
            ``termination.POSITION_BOUND``.
        max_tries: rejection-sampling budget before giving up with a ValueError.
    """

    leader_position: tuple[float, float, float] = (0.0, 0.0, 1.0)
    max_displacement: float = 0.25
    min_pair_distance: float = 0.5
    max_tries: int = 1000

    def __post_init__(self) -> None:
        why = "termination.POSITION_BOUND"
        object.__setattr__(self, "leader_position", check_vector("DisplacedStart.leader_position",
                                                                 self.leader_position, 3, POSITION_BOUND, "m", why))
        for name in ("max_displacement", "min_pair_distance"):
            object.__setattr__(self, name, check_real(f"DisplacedStart.{name}", getattr(self, name), 0.0,
                                                      POSITION_BOUND, why=why))
        object.__setattr__(self, "max_tries", check_int("DisplacedStart.max_tries", self.max_tries, minimum=1,
                                                        maximum=10**7))

    def __call__(self, scenario: Scenario, rng: np.random.Generator) -> np.ndarray:
        return self.sample_many(scenario, [rng])[0]

    def sample_many(self, scenario: Scenario, rngs: Sequence[np.random.Generator]) -> np.ndarray:
        """One start per generator, (len(rngs), M + 1, 13): exactly what ``__call__`` draws from each, with the
        acceptance test compiled and batched over the formations (the batched world's resets)."""
        leader = np.asarray(self.leader_position, dtype=np.float64)
        slots = leader - scenario.chi_hat_FL_array
        n, count = scenario.n_followers, len(rngs)
        positions = np.empty((count, n + 1, 3))
        positions[:, 0] = leader
        pending = list(range(count))
        for _ in range(self.max_tries):
            radius = np.empty((len(pending), n))
            angle = np.empty((len(pending), n))
            for row, p in enumerate(pending):
                radius[row] = self.max_displacement * np.sqrt(rngs[p].random(n))
                angle[row] = rngs[p].uniform(0.0, 2.0 * np.pi, n)
            index = np.asarray(pending, dtype=np.int64)
            accepted = np.empty(len(pending), dtype=np.bool_)
            _place_followers(slots, radius * np.cos(angle), radius * np.sin(angle), self.min_pair_distance,
                             scenario.sensing_radius, index, positions, accepted)
            pending = [p for p, ok in zip(pending, accepted.tolist()) if not ok]
            if not pending:
                states = np.zeros((count, n + 1, STATE_DIM))
                states[:, :, 0:3] = positions
                states[:, :, 9] = 1.0  # level, at rest: q = identity (scalar last)
                return states
        raise ValueError(
            f"DisplacedStart: no start with pair distance >= {self.min_pair_distance} m within "
            f"{self.max_tries} draws for scenario {scenario.name!r}; lower min_pair_distance or max_displacement"
        )


@numba.njit(cache=True)
def _place_followers(slots, dx, dy, min_pair, sensing_radius, index, positions, accepted):  # pragma: no cover
    """Row r: followers of formation ``index[r]`` at their slots displaced by (dx[r], dy[r]) into
    ``positions[index[r], 1:]``; ``accepted[r]`` when every pair is at least ``min_pair`` apart and every follower
    within ``sensing_radius`` of the leader (row 0)."""
    for r in range(index.shape[0]):
        pos = positions[index[r]]
        ok = True
        for i in range(slots.shape[0]):
            pos[i + 1, 0] = slots[i, 0] + dx[r, i]
            pos[i + 1, 1] = slots[i, 1] + dy[r, i]
            pos[i + 1, 2] = slots[i, 2]
            ex, ey, ez = pos[i + 1, 0] - pos[0, 0], pos[i + 1, 1] - pos[0, 1], pos[i + 1, 2] - pos[0, 2]
            if np.sqrt(ex * ex + ey * ey + ez * ez) > sensing_radius:
                ok = False
        accepted[r] = ok and min_pair_distance(pos) >= min_pair


@dataclass(frozen=True)
class Scenario:
    """A formation task.

    Attributes:
        name: identifier.
        chi_hat_FL: desired relative position of the leader in each follower's body frame, eq. 7, one 3-vector
            per follower [m]. The number of rows is M.
        v_hat: the leader's reference velocity v_hat_L(t) [m/s], eq. 19; a callable mapping an array of times
            [s] of shape (n,) to an array (n, 3) in the inertial frame, or a constant 3-vector (wrapped in
            ``ConstantVelocity``). Only the leader observes it.
        sensing_radius: r of eq. 5 [m].
        delta: control period / ZOH sample time of eq. 2 [s].
        horizon: N, the length of the reference preview in the leader's observation (the NMPC horizon).
        params: one ``QuadrotorParams`` for every agent, or a tuple of M + 1 (leader first).
        initial_conditions: sampler of the initial states (see ``DisplacedStart``).
        collision_distance: two quads closer than this (centre to centre) have collided [m]; 0.3 m is about
            one Hummingbird rotor-tip radius (arm 0.17 m plus a 0.1 m propeller blade).
        max_tilt_deg: a quad whose body z axis tilts more than this from vertical has flipped [deg], in (0, 180]
            (180 = never).
        max_cycles: default episode length in control steps (800 x 0.05 s = 40 s, the span of section 5).
    """

    name: str
    chi_hat_FL: tuple[tuple[float, float, float], ...]
    v_hat: ReferenceVelocityFn = field(default_factory=SinusoidalVelocity)
    sensing_radius: float = 1.5
    delta: float = 0.05
    horizon: int = 20
    params: QuadrotorParams | tuple[QuadrotorParams, ...] = field(default_factory=QuadrotorParams)
    initial_conditions: InitialConditionSampler = field(default_factory=DisplacedStart)
    collision_distance: float = 0.3
    max_tilt_deg: float = 60.0
    max_cycles: int = 800

    def __post_init__(self) -> None:
        try:
            chi = np.asarray(self.chi_hat_FL, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"Scenario {self.name!r}: chi_hat_FL must be a sequence of 3-vectors of numbers, "
                             f"got {self.chi_hat_FL!r}") from exc
        if chi.size == 0:
            raise ValueError(f"Scenario {self.name!r}: needs at least one follower (chi_hat_FL is empty)")
        if chi.ndim != 2 or chi.shape[1] != 3:
            raise ValueError(f"Scenario {self.name!r}: chi_hat_FL must be a sequence of 3-vectors, got {chi.shape}")
        if not np.all(np.isfinite(chi)):
            raise ValueError(f"Scenario {self.name!r}: chi_hat_FL contains non-finite values")
        object.__setattr__(self, "chi_hat_FL", tuple(tuple(float(c) for c in row) for row in chi))
        for name in ("sensing_radius", "delta", "collision_distance"):
            value = check_real(f"Scenario {self.name!r}: {name}", getattr(self, name), low=0.0, low_open=True)
            object.__setattr__(self, name, value)
        object.__setattr__(self, "max_tilt_deg", check_real(f"Scenario {self.name!r}: max_tilt_deg",
                                                            self.max_tilt_deg, 0.0, 180.0, low_open=True))
        object.__setattr__(self, "horizon", check_int(f"Scenario {self.name!r}: horizon", self.horizon, minimum=1,
                                                      maximum=10_000))
        object.__setattr__(self, "max_cycles", check_int(f"Scenario {self.name!r}: max_cycles", self.max_cycles,
                                                         minimum=1))
        if not callable(self.v_hat):  # a constant reference velocity, e.g. v_hat=(0.04, 0, 0)
            object.__setattr__(self, "v_hat", ConstantVelocity(self.v_hat))
        reach = np.linalg.norm(chi, axis=1)
        for i, d in enumerate(reach, start=1):
            if d >= self.sensing_radius:
                raise ValueError(
                    f"Scenario {self.name!r}: follower_{i} slot |chi_hat| = {d:.3f} m is not inside the sensing "
                    f"radius r = {self.sensing_radius} m"
                )
            if d < self.collision_distance:
                raise ValueError(
                    f"Scenario {self.name!r}: follower_{i} slot is {d:.3f} m from the leader, closer than "
                    f"collision_distance {self.collision_distance} m"
                )
        for i in range(len(chi)):
            for j in range(i + 1, len(chi)):
                gap = np.linalg.norm(chi[i] - chi[j])
                if gap < self.collision_distance:
                    raise ValueError(
                        f"Scenario {self.name!r}: follower_{i + 1} and follower_{j + 1} share a slot "
                        f"(slots {gap:.3f} m apart < collision_distance {self.collision_distance} m)"
                    )
        if isinstance(self.params, QuadrotorParams):
            pass
        elif len(self.params) != len(chi) + 1 or not all(isinstance(p, QuadrotorParams) for p in self.params):
            raise ValueError(
                f"Scenario {self.name!r}: params must be one QuadrotorParams or {len(chi) + 1} of them "
                f"(leader first), got {len(self.params)}"
            )
        probe = np.asarray(self.v_hat(np.array([0.0, self.delta])))
        if probe.shape != (2, 3) or not np.all(np.isfinite(probe)):
            raise ValueError(
                f"Scenario {self.name!r}: v_hat must map times of shape (n,) to finite velocities (n, 3); "
                f"for t = [0, delta] it returned shape {probe.shape}"
            )

    @property
    def n_followers(self) -> int:
        """M, the number of followers."""
        return len(self.chi_hat_FL)

    @property
    def chi_hat_FL_array(self) -> np.ndarray:
        """chi_hat_{F_i L} as an (M, 3) array [m] (follower body frame)."""
        return np.asarray(self.chi_hat_FL, dtype=np.float64)

    @property
    def chi_hat_LF_array(self) -> np.ndarray:
        """chi_hat_{L F_i} = -chi_hat_{F_i L} as an (M, 3) array [m]: the leader's desired view (R_hat = I)."""
        return -self.chi_hat_FL_array

    def agent_params(self, index: int) -> QuadrotorParams:
        """Parameters of agent ``index`` (0 = leader, i = follower_i)."""
        if isinstance(self.params, QuadrotorParams):
            return self.params
        return self.params[index]

    def all_params(self) -> list[QuadrotorParams]:
        """Parameters of all M + 1 agents, leader first."""
        return [self.agent_params(i) for i in range(self.n_followers + 1)]

    def reference_table(self, n_steps: int, start: int = 0) -> np.ndarray:
        """v_hat at t = k delta for k = start .. start + n_steps - 1, shape (n_steps, 3) (eq. 19)."""
        table = np.asarray(self.v_hat(np.arange(start, start + n_steps) * self.delta), dtype=np.float64)
        if table.shape != (n_steps, 3) or not np.all(np.isfinite(table)):
            raise ValueError(f"Scenario {self.name!r}: v_hat returned shape {table.shape} or non-finite values")
        return table

    def sample_initial_states(self, rng: np.random.Generator) -> np.ndarray:
        """Initial states (M + 1, 13) from ``initial_conditions`` using the env's generator ``rng``."""
        states = np.asarray(self.initial_conditions(self, rng), dtype=np.float64)
        if states.shape != (self.n_followers + 1, STATE_DIM):
            raise ValueError(f"Scenario {self.name!r}: initial_conditions returned shape {states.shape}")
        return states


class ReferenceTable:
    """v_hat at the control steps k = 0 .. n_steps - 1 (eq. 19), computed in chunks of at most ``chunk`` rows.

    An episode of 10^7 steps needs no 240 MB table up front: only the rows around the current step are held
    (a table of up to ``chunk`` rows is computed at once, as one call of ``scenario.v_hat``).
    """

    def __init__(self, scenario: Scenario, n_steps: int, chunk: int = 65_536) -> None:
        self.scenario = scenario
        self.n_steps = n_steps
        self.chunk = max(int(chunk), scenario.horizon + 1)
        self._start = 0
        self._rows = scenario.reference_table(min(n_steps, self.chunk))

    def window(self, k: int, n: int) -> np.ndarray:
        """Rows k .. k + n - 1, shape (n, 3) (a view: do not modify)."""
        i = k - self._start
        if i < 0 or i + n > len(self._rows):
            self._load(k, n)
            i = 0
        return self._rows[i : i + n]

    def at(self, k: int) -> np.ndarray:
        """v_hat at step k, shape (3,)."""
        i = k - self._start
        if i < 0 or i >= len(self._rows):
            self._load(k, 1)
            i = 0
        return self._rows[i]

    def cover(self, lo: int, hi: int) -> tuple[np.ndarray, int]:
        """Rows holding the steps lo .. hi (loaded if needed) and the step of their first row: the batched world's
        formations read their windows from one array."""
        if lo < self._start or hi >= self._start + len(self._rows):
            self._load(lo, hi - lo + 1)
        return self._rows, self._start

    def _load(self, k: int, n: int) -> None:
        if k < 0 or k + n > self.n_steps:
            raise IndexError(f"reference rows {k}..{k + n - 1} outside 0..{self.n_steps - 1}")
        self._start = k
        self._rows = self.scenario.reference_table(min(self.n_steps - k, max(self.chunk, n)), start=k)


PAPER_2_OFFSETS = ((0.0, -1.0, 0.0), (0.0, 1.0, 0.0))
PAPER_5_OFFSETS = (*PAPER_2_OFFSETS, (0.65, -0.65, 0.0), (0.65, 0.65, 0.0), (1.0, 0.0, 0.0))

_BUILTIN: dict[str, Callable[[], Scenario]] = {
    "paper-2": lambda: Scenario(name="paper-2", chi_hat_FL=PAPER_2_OFFSETS),
    "paper-5": lambda: Scenario(name="paper-5", chi_hat_FL=PAPER_5_OFFSETS),
}


def scenario_names() -> list[str]:
    """Names of the built-in scenarios."""
    return sorted(_BUILTIN)


def make_scenario(name_or_scenario: str | Scenario) -> Scenario:
    """Return a built-in scenario by name (``paper-2``, ``paper-5``) or pass a ``Scenario`` through."""
    if isinstance(name_or_scenario, Scenario):
        return name_or_scenario
    if name_or_scenario not in _BUILTIN:
        raise ValueError(f"unknown scenario {name_or_scenario!r}; built-in scenarios: {scenario_names()}")
    return _BUILTIN[name_or_scenario]()


def custom_scenario(name: str, chi_hat_FL: Sequence[Sequence[float]], **fields: object) -> Scenario:
    """Build a user scenario; unknown field names raise ``TypeError`` listing the valid ones."""
    valid = set(Scenario.__dataclass_fields__) - {"name", "chi_hat_FL"}
    unknown = set(fields) - valid
    if unknown:
        raise TypeError(f"custom_scenario: unknown field(s) {sorted(unknown)}; valid: {sorted(valid)}")
    return Scenario(name=name, chi_hat_FL=tuple(tuple(row) for row in chi_hat_FL), **fields)  # type: ignore[arg-type]
