"""The true plant beside the nominal model: airframe mismatch, wind, actuator lag, thrust loss and a follower failure.

The controllers (the NMPC, the PD, a learned policy) and the action mapping of eq. 4 keep the nominal
``QuadrotorParams``; these options change only the simulated quads, so that a difference between the two is model
mismatch. All are off by default, and then the env runs its original step (bit for bit the same trajectories).

Per control step of a formation, in this order (``FormationWorld.step``):

1. the action is mapped to the commanded input u of eq. 4 with the nominal limits (the agent's reward uses u);
2. motor lag: the applied input follows u through a first-order lag, exact for a held u over the period delta:
   ``u_a <- u_a + (1 - exp(-delta / motor_lag)) (u - u_a)``;
3. gains and faults: thrust ``g_T T_a`` and torques ``g_tau tau_a``, with ``g`` drawn per episode and quad
   (``airframe_spread``), times ``1 - thrust_loss`` on the faulty follower from ``thrust_loss_time``, and 0 for the
   failed follower from ``failure_time`` (its motors stop);
4. eq. 1 is integrated (eq. 2, ZOH) with the true mass and inertia and the external force
   ``F = wind_force + gust`` added to the translational dynamics (v' = R(q) [0, 0, T]^T / m + g + F / m).

Wind gusts are an Ornstein-Uhlenbeck process per quad and axis, discretised exactly at the control period:
``gust <- a gust + sqrt(1 - a^2) sigma n``, ``a = exp(-delta / wind_gust_tau)``, ``n ~ N(0, 1)``, started from its
stationary distribution at reset. Every draw comes from the formation's seeded generator: at reset the airframe
(after the start state), then the initial gust; at each step the gust after the message losses and sensing noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numba
import numpy as np

from formation_env.validation import check_bool, check_int, check_real, check_vector

MAX_AIRFRAME_SPREAD = 0.5
MAX_WIND_FORCE = 100.0
"""Largest wind force per axis and largest gust standard deviation [N]: 15 times the weight of the nominal 0.68 kg
quad (6.7 N), about the drag of a 70 m/s (category-5 hurricane) wind on a 0.1 m^2 frame. No quad flies in it; above
it a value is a mistake (1e300 N gave inf observations on the first step)."""
MAX_MOTOR_LAG = 10.0
"""Largest motor time constant [s]: rotors respond in 0.01-0.1 s; 10 s is 200 control periods of 0.05 s."""


@dataclass(frozen=True)
class Disturbances:
    """The plant options of ``EnvConfig`` (see there and the module docstring for their meaning and units)."""

    mass_scale: float = 1.0
    airframe_spread: float = 0.0
    airframe_leader: bool = True
    wind_force: tuple[float, float, float] = (0.0, 0.0, 0.0)
    wind_gust_std: float = 0.0
    wind_gust_tau: float = 2.0
    motor_lag: float = 0.0
    thrust_loss: float = 0.0
    thrust_loss_follower: int = 1
    thrust_loss_time: float = 10.0
    failure_follower: int = 0
    failure_time: float = 10.0

    def __post_init__(self) -> None:
        checked = {
            "mass_scale": check_real("option mass_scale", self.mass_scale, 0.1, 10.0),
            "airframe_spread": check_real("option airframe_spread", self.airframe_spread, 0.0, MAX_AIRFRAME_SPREAD),
            "wind_gust_std": check_real("option wind_gust_std", self.wind_gust_std, 0.0, MAX_WIND_FORCE,
                                        why="disturbances.MAX_WIND_FORCE"),
            "wind_gust_tau": check_real("option wind_gust_tau", self.wind_gust_tau, low=0.0, low_open=True),
            "motor_lag": check_real("option motor_lag", self.motor_lag, 0.0, MAX_MOTOR_LAG,
                                    why="disturbances.MAX_MOTOR_LAG"),
            "thrust_loss": check_real("option thrust_loss", self.thrust_loss, 0.0, 1.0, high_open=True),
            "thrust_loss_follower": check_int("option thrust_loss_follower", self.thrust_loss_follower, minimum=1),
            "thrust_loss_time": check_real("option thrust_loss_time", self.thrust_loss_time, low=0.0),
            "failure_follower": check_int("option failure_follower", self.failure_follower, minimum=0),
            "failure_time": check_real("option failure_time", self.failure_time, low=0.0),
        }
        checked["airframe_leader"] = check_bool("option airframe_leader", self.airframe_leader)
        checked["wind_force"] = check_vector("option wind_force", self.wind_force, 3, MAX_WIND_FORCE, "N",
                                             why="disturbances.MAX_WIND_FORCE")
        for name, value in checked.items():
            object.__setattr__(self, name, value)

    @classmethod
    def option_names(cls) -> list[str]:
        return [f.name for f in fields(cls)]

    @classmethod
    def from_options(cls, options: Any) -> Disturbances:
        """From any object with the option attributes (an ``EnvConfig``)."""
        return cls(**{name: getattr(options, name) for name in cls.option_names()})

    def check_followers(self, n_followers: int) -> None:
        """The follower indices name followers of the scenario (ValueError naming the option otherwise)."""
        if self.thrust_loss > 0.0 and self.thrust_loss_follower > n_followers:
            raise ValueError(f"option thrust_loss_follower = {self.thrust_loss_follower}: the scenario has only "
                             f"{n_followers} followers")
        if self.failure_follower > n_followers:
            raise ValueError(f"option failure_follower = {self.failure_follower}: the scenario has only "
                             f"{n_followers} followers")

    # ------------------------------------------------------------------ what is on

    @property
    def airframe(self) -> bool:
        return self.mass_scale != 1.0 or self.airframe_spread > 0.0

    @property
    def wind(self) -> bool:
        return any(f != 0.0 for f in self.wind_force) or self.wind_gust_std > 0.0

    @property
    def faults(self) -> bool:
        return self.thrust_loss > 0.0 or self.failure_follower > 0

    @property
    def enabled(self) -> bool:
        """Whether the plant differs from the nominal model at all (else the original step runs)."""
        return self.airframe or self.wind or self.faults or self.motor_lag > 0.0

    def lag_alpha(self, delta: float) -> float:
        """The lag's weight per control step, 1 - exp(-delta / motor_lag) (1 = no lag)."""
        return 1.0 if self.motor_lag <= 0.0 else 1.0 - math.exp(-delta / self.motor_lag)

    def gust_decay(self, delta: float) -> float:
        """a = exp(-delta / wind_gust_tau) of the discretised Ornstein-Uhlenbeck gusts."""
        return math.exp(-delta / self.wind_gust_tau)

    @staticmethod
    def first_step(time: float, delta: float) -> int:
        """The first control step k whose period starts at or after ``time`` [s] (k delta >= time)."""
        return int(math.ceil(time / delta - 1e-9))

    # ------------------------------------------------------------------ random draws

    def draw_airframe(self, nominal_rows: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """True parameter rows ``[mass, Jxx, Jyy, Jzz, gravity]`` (n, 5) and gains ``[g_T, g_tau]`` (n, 2) of one
        formation's n quads: mass x ``mass_scale``, and with a spread s, mass, each inertia entry and both gains each
        x U[1 - s, 1 + s] (drawn from ``rng`` in the order mass, Jxx, Jyy, Jzz, g_T, g_tau per quad). Without
        ``airframe_leader`` row 0, the leader, stays nominal (its draws are made all the same)."""
        rows = nominal_rows.copy()
        first = 0 if self.airframe_leader else 1
        rows[first:, 0] *= self.mass_scale
        gains = np.ones((len(rows), 2))
        s = self.airframe_spread
        if s > 0.0:
            factors = rng.uniform(1.0 - s, 1.0 + s, (len(rows), 6))
            rows[first:, 0:4] *= factors[first:, 0:4]
            gains[first:] *= factors[first:, 4:6]
        return rows, gains

    def draw_gusts(self, n_agents: int, rng: np.random.Generator) -> np.ndarray:
        """The stationary start of the gusts (n_agents, 3) [N]."""
        return self.wind_gust_std * rng.standard_normal((n_agents, 3))

    def step_gusts(self, gusts: np.ndarray, decay: float, rng: np.random.Generator) -> None:
        """One exact Ornstein-Uhlenbeck step of ``gusts`` (n_agents, 3) in place."""
        gusts *= decay
        gusts += math.sqrt(1.0 - decay * decay) * self.wind_gust_std * rng.standard_normal(gusts.shape)


@numba.njit(cache=True)
def _plant_inputs(u_cmd: np.ndarray, applied: np.ndarray, gains: np.ndarray, lag_alpha: float,
                  out: np.ndarray) -> None:  # pragma: no cover - compiled
    """Steps 2-3 of the module docstring for rows (n, 4): the lagged applied input ``applied`` (updated in place)
    times the per-row gains (n, 4) into ``out``."""
    for i in range(u_cmd.shape[0]):
        for j in range(u_cmd.shape[1]):
            applied[i, j] += lag_alpha * (u_cmd[i, j] - applied[i, j])
            out[i, j] = applied[i, j] * gains[i, j]


@numba.njit(cache=True)
def _rest_on_ground(states: np.ndarray, active: np.ndarray) -> None:  # pragma: no cover - compiled
    """A quad out of the team (failed) that has reached the ground z = 0 lies there: z = 0, v = omega = 0."""
    for i in range(states.shape[0]):
        if not active[i] and states[i, 2] <= 0.0:
            states[i, 2] = 0.0
            for j in range(3, 6):
                states[i, j] = 0.0
            for j in range(10, 13):
                states[i, j] = 0.0
