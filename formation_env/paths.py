"""Leader paths beyond eq. 19: a random smooth reference velocity, or constant speed with random turns.

Option ``reference_path`` of the env (``EnvConfig``): ``"scenario"`` keeps the scenario's v_hat (eq. 19 for the
built-in scenarios, the default); ``"random"`` draws a ``RandomSmoothPath`` and ``"turns"`` a ``TurnsPath`` per
episode from the formation's generator (after the start state and the airframe). Only the leader observes the
path (its preview and the broadcast w_L of eq. 8), as with eq. 19. Both stay horizontal (v_hat_z = 0) and within
``speed_fraction`` of the leader's speed limit v_max (eq. 3).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from formation_env.validation import check_int, check_real

PATH_NAMES = ("scenario", "random", "turns")


@dataclass(frozen=True)
class RandomSmoothPath:
    """v_hat(t) = c + sum_j a_j d_j sin(w_j t + phi_j) in the horizontal plane.

    A mean velocity c and ``n_modes`` sinusoids with random directions d_j, frequencies w_j in
    [``min_frequency``, ``max_frequency``] (rad/s) and phases; the magnitudes are scaled so that
    |c| + sum_j a_j = ``speed_fraction`` v_max, which bounds ||v_hat|| by that speed at all times (eq. 3) and the
    acceleration by speed_fraction v_max max_frequency. Eq. 19 is the special case c = (0.05, 0), one mode along y.
    """

    speed_fraction: float = 0.8
    n_modes: int = 3
    min_frequency: float = 0.05
    max_frequency: float = 0.5

    def __post_init__(self) -> None:
        check_real("RandomSmoothPath.speed_fraction", self.speed_fraction, 0.0, 1.0, low_open=True)
        check_int("RandomSmoothPath.n_modes", self.n_modes, minimum=1)
        check_real("RandomSmoothPath.min_frequency", self.min_frequency, low=0.0, low_open=True)
        check_real("RandomSmoothPath.max_frequency", self.max_frequency, low=self.min_frequency)

    def table(self, n_steps: int, delta: float, v_max: float, rng: np.random.Generator) -> np.ndarray:
        """v_hat at t = k delta, k = 0 .. n_steps - 1, shape (n_steps, 3) [m/s]."""
        weights = rng.uniform(0.0, 1.0, self.n_modes + 1)  # the mean's share first
        weights *= self.speed_fraction * v_max / weights.sum()
        heading = rng.uniform(0.0, 2.0 * np.pi, self.n_modes + 1)
        omega = rng.uniform(self.min_frequency, self.max_frequency, self.n_modes)
        phase = rng.uniform(0.0, 2.0 * np.pi, self.n_modes)
        t = np.arange(n_steps) * delta
        amplitude = weights[1:, None] * np.sin(omega[:, None] * t[None] + phase[:, None])  # (modes, n_steps)
        out = np.zeros((n_steps, 3))
        out[:, 0] = weights[0] * np.cos(heading[0]) + np.cos(heading[1:]) @ amplitude
        out[:, 1] = weights[0] * np.sin(heading[0]) + np.sin(heading[1:]) @ amplitude
        return out

    def speed_bound(self, v_max: float) -> float:
        return self.speed_fraction * v_max


@dataclass(frozen=True)
class TurnsPath:
    """Constant speed ``speed_fraction`` v_max along a heading that turns: straight legs of U[``min_leg``,
    ``max_leg``] s, each followed by a turn of U[``min_turn_deg``, ``max_turn_deg``] deg to a random side at the
    heading rate ``turn_rate`` [rad/s]. The first heading is random. The velocity is continuous; the acceleration is
    speed x turn_rate during a turn."""

    speed_fraction: float = 0.6
    min_leg: float = 5.0
    max_leg: float = 15.0
    min_turn_deg: float = 30.0
    max_turn_deg: float = 120.0
    turn_rate: float = 0.2

    def __post_init__(self) -> None:
        check_real("TurnsPath.speed_fraction", self.speed_fraction, 0.0, 1.0, low_open=True)
        check_real("TurnsPath.min_leg", self.min_leg, low=0.0, low_open=True)
        check_real("TurnsPath.max_leg", self.max_leg, low=self.min_leg)
        check_real("TurnsPath.min_turn_deg", self.min_turn_deg, 0.0, 180.0)
        check_real("TurnsPath.max_turn_deg", self.max_turn_deg, self.min_turn_deg, 180.0)
        check_real("TurnsPath.turn_rate", self.turn_rate, low=0.0, low_open=True)

    def table(self, n_steps: int, delta: float, v_max: float, rng: np.random.Generator) -> np.ndarray:
        """v_hat at t = k delta, k = 0 .. n_steps - 1, shape (n_steps, 3) [m/s]."""
        heading = np.empty(n_steps)
        psi = rng.uniform(0.0, 2.0 * np.pi)
        k = 0
        while k < n_steps:
            leg = int(round(rng.uniform(self.min_leg, self.max_leg) / delta))
            heading[k : k + leg] = psi
            k += leg
            turn = np.radians(rng.uniform(self.min_turn_deg, self.max_turn_deg)) * rng.choice((-1.0, 1.0))
            n_turn = max(1, int(np.ceil(abs(turn) / (self.turn_rate * delta))))
            ramp = psi + turn * np.arange(1, n_turn + 1) / n_turn
            heading[k : k + n_turn] = ramp[: max(0, n_steps - k)]
            k += n_turn
            psi += turn
        speed = self.speed_fraction * v_max
        out = np.zeros((n_steps, 3))
        out[:, 0] = speed * np.cos(heading)
        out[:, 1] = speed * np.sin(heading)
        return out

    def speed_bound(self, v_max: float) -> float:
        return self.speed_fraction * v_max


PATHS = {"random": RandomSmoothPath(), "turns": TurnsPath()}
"""The path generator of each ``reference_path`` name other than ``"scenario"``."""
