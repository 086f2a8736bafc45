"""The simple baseline: a hand-written geometric (PD-style) controller per agent, acting from its observation only.

* Follower i: from its range/bearing to the leader (eq. 6) it forms the inertial offset to its slot,
  ``delta = R_F chi_{F_i L} - chi_hat_{F_i L}`` (R_hat = I), and commands the velocity
  ``v_des = v_L + k_p delta`` with v_L from the last broadcast w_L (eq. 8), saturated below v_max (eq. 3).
  Without sight of the leader it matches the broadcast velocity.
* Leader: ``v_des = v_hat_L`` (eq. 19) with the preview's finite difference as acceleration feed-forward.
* Both: acceleration ``a = k_v (v_des - v) + a_ff``, thrust along the current body z, and the geometric attitude
  controller of Lee et al. (2010) towards the attitude whose body z is along ``a + g`` with zero yaw; the physical
  input is projected into U (eq. 4) by the env's ``input_to_action``.

It needs no solver and costs tens of microseconds per call, which makes it the default fixed leader when training
followers, and the "pd" controller of comparisons.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from formation_env.actions import input_to_action
from formation_env.dynamics import QuadrotorParams, rotation_matrix
from formation_env.observations import ObservationLayout

E3 = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class PDGains:
    """Gains of the simple baseline.

    Attributes:
        k_p: formation-offset gain [1/s] (velocity per metre of slot error).
        k_v: velocity gain [1/s].
        a_max: acceleration command limit [m/s^2].
        speed_margin: commanded speeds stay below ``speed_margin * v_max``.
        attitude_bandwidth: natural frequency of the attitude loop [rad/s].
        attitude_damping: damping ratio of the attitude loop.
    """

    k_p: float = 0.6
    k_v: float = 2.0
    a_max: float = 1.0
    speed_margin: float = 0.95
    attitude_bandwidth: float = 12.0
    attitude_damping: float = 1.0


class PDPolicy:
    """Callable policy ``obs -> normalised action`` for one agent (see module docstring)."""

    def __init__(self, role: str, layout: ObservationLayout, params: QuadrotorParams, delta: float,
                 gains: PDGains | None = None) -> None:
        if role not in ("leader", "follower"):
            raise ValueError(f"role must be 'leader' or 'follower', got {role!r}")
        self.role = role
        self.layout = layout
        self.params = params
        self.delta = delta
        self.gains = gains or PDGains()
        self._slices = layout.slices
        inertia = np.asarray(params.inertia)
        wn, zeta = self.gains.attitude_bandwidth, self.gains.attitude_damping
        self._k_R = inertia * wn**2
        self._k_w = inertia * 2.0 * zeta * wn
        self._inertia = inertia
        self.last_stats: dict[str, float] = {}

    def reset(self) -> None:
        self.last_stats = {}

    def _field(self, obs: np.ndarray, name: str) -> np.ndarray:
        return obs[self._slices[name]].astype(np.float64)

    def desired_velocity(self, obs: np.ndarray, rot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Commanded velocity and acceleration feed-forward (inertial) from the observation."""
        g, p = self.gains, self.params
        if self.role == "leader":
            v_des = self._field(obs, "v_hat_L")
            a_ff = (self._field(obs, "v_hat_preview")[0:3] - v_des) / self.delta
            return v_des, a_ff
        v_des = self._field(obs, "w_v_L")
        if obs[self._slices["visible_L"]][0] > 0.5:
            chi = self._field(obs, "d_FL") * self._field(obs, "beta_FL")
            offset = rot @ chi - self._field(obs, "chi_hat_FL")
            v_des = v_des + g.k_p * offset
        speed = np.linalg.norm(v_des)
        limit = g.speed_margin * p.v_max
        if speed > limit:
            v_des = v_des * (limit / speed)
        return v_des, np.zeros(3)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        start = time.perf_counter()
        obs = np.asarray(obs)
        q = self._field(obs, "q")
        rot = rotation_matrix(q / np.linalg.norm(q))
        v = self._field(obs, "v")
        omega = self._field(obs, "omega")
        v_des, a_ff = self.desired_velocity(obs, rot)
        accel = self.gains.k_v * (v_des - v) + a_ff
        norm = np.linalg.norm(accel)
        if norm > self.gains.a_max:
            accel *= self.gains.a_max / norm
        force = self.params.mass * (accel + self.params.gravity * E3)
        thrust = float(force @ rot[:, 2])
        z_des = force / np.linalg.norm(force)
        y_des = np.cross(z_des, np.array([1.0, 0.0, 0.0]))
        y_des /= np.linalg.norm(y_des)
        rot_des = np.column_stack([np.cross(y_des, z_des), y_des, z_des])
        err = rot_des.T @ rot - rot.T @ rot_des
        e_R = 0.5 * np.array([err[2, 1], err[0, 2], err[1, 0]])  # vee map (Lee et al. 2010, eq. 10)
        torque = -self._k_R * e_R - self._k_w * omega + np.cross(omega, self._inertia * omega)
        action = input_to_action(np.array([thrust, *torque]), self.params)
        self.last_stats = {"solve_time": time.perf_counter() - start}
        return action


def make_pd_policies(env, gains: PDGains | None = None) -> dict[str, PDPolicy]:
    """One ``PDPolicy`` per agent of a formation env (``parallel_env`` or its ``unwrapped``)."""
    base = getattr(env, "unwrapped", env)
    delta = base.scenario.delta
    return {
        agent: PDPolicy("leader" if agent == "leader" else "follower", base.observation_layout(agent),
                        base.agent_params(agent), delta, gains)
        for agent in base.possible_agents
    }
