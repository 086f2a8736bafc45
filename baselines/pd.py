"""The simple baseline: a hand-written geometric (PD-style) controller per agent, acting from its observation only.

* Follower i: from its range/bearing to the leader (eq. 6) it forms the inertial offset to its slot,
  ``delta = R_F chi_{F_i L} - chi_hat_{F_i L}`` (R_hat = I), and commands the velocity
  ``v_des = v_L + k_p delta`` with v_L from the last broadcast w_L (eq. 8), saturated below v_max (eq. 3).
  Without sight of the leader it matches the broadcast velocity.
* Leader: ``v_des = v_hat_L`` (eq. 19) with the preview's finite difference as acceleration feed-forward.
* Both: acceleration ``a = k_v (v_des - v) + a_ff``, thrust along the current body z, and the geometric attitude
  controller of Lee et al. (2010) towards the attitude whose body z is along ``a + g`` with zero yaw; the physical
  input is projected into U (eq. 4) by the env's ``input_to_action``.

It is one numba-compiled function (a few microseconds per call), which makes it the default fixed leader when training
followers, and the "pd" controller of comparisons.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numba
import numpy as np

from formation_env.actions import input_to_action_row, pack_limits
from formation_env.dynamics import QuadrotorParams, _rotation_row
from formation_env.observations import ObservationLayout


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


@numba.njit(cache=True)
def _pd_action(obs: np.ndarray, is_leader: bool, off: np.ndarray, gains: np.ndarray, phys: np.ndarray,
               out: np.ndarray) -> None:
    """The whole controller of the module docstring, compiled: observation -> normalised action in ``out``.

    ``off``: field offsets [v, q, omega, then leader: v_hat_L, v_hat_preview | follower: w_v_L, visible_L, d_FL,
    beta_FL, chi_hat_FL]. ``gains``: [k_p, k_v, a_max, speed limit, delta, k_R (3), k_w (3), J (3)].
    ``phys``: [mass, gravity, then the packed limit row of ``formation_env.actions.pack_limits``: hover thrust,
    thrust_max, a_l / 4, tau_z_max].
    """
    q = obs[off[1] : off[1] + 4].astype(np.float64)
    q /= np.sqrt(np.sum(q * q))
    rot = np.empty((3, 3))
    _rotation_row(q, rot)
    v = obs[off[0] : off[0] + 3].astype(np.float64)
    omega = obs[off[2] : off[2] + 3].astype(np.float64)
    a_ff = np.zeros(3)
    if is_leader:
        v_des = obs[off[3] : off[3] + 3].astype(np.float64)
        a_ff = (obs[off[4] : off[4] + 3] - v_des) / gains[4]
    else:
        v_des = obs[off[3] : off[3] + 3].astype(np.float64)
        if obs[off[4]] > 0.5:
            chi = obs[off[5]] * obs[off[6] : off[6] + 3].astype(np.float64)
            v_des += gains[0] * (rot @ chi - obs[off[7] : off[7] + 3])
        speed = np.sqrt(np.sum(v_des * v_des))
        if speed > gains[3]:
            v_des *= gains[3] / speed
    accel = gains[1] * (v_des - v) + a_ff
    norm = np.sqrt(np.sum(accel * accel))
    if norm > gains[2]:
        accel *= gains[2] / norm
    force = phys[0] * accel
    force[2] += phys[0] * phys[1]
    thrust = force[0] * rot[0, 2] + force[1] * rot[1, 2] + force[2] * rot[2, 2]
    z_des = force / np.sqrt(np.sum(force * force))
    y_des = np.array([0.0, z_des[2], -z_des[1]])  # z_des x (1, 0, 0): zero yaw
    y_des /= np.sqrt(np.sum(y_des * y_des))
    x_des = np.cross(y_des, z_des)
    rot_des = np.empty((3, 3))
    rot_des[:, 0], rot_des[:, 1], rot_des[:, 2] = x_des, y_des, z_des
    err = rot_des.T @ rot - rot.T @ rot_des
    e_R = 0.5 * np.array([err[2, 1], err[0, 2], err[1, 0]])  # vee map (Lee et al. 2010, eq. 10)
    j_omega = gains[11:14] * omega
    torque = -gains[5:8] * e_R - gains[8:11] * omega + np.cross(omega, j_omega)
    # physical input -> normalised action: the env's inverse map of eq. 4 (formation_env.actions), clipped into the box
    action = np.empty(4)
    input_to_action_row(np.array([thrust, torque[0], torque[1], torque[2]]), phys[2:6], action)
    for i in range(4):
        out[i] = min(max(action[i], -1.0), 1.0)


@numba.njit(cache=True)
def _pd_action_rows(obs: np.ndarray, is_leader: bool, off: np.ndarray, gains: np.ndarray, phys: np.ndarray,
                    out: np.ndarray) -> None:
    """``_pd_action`` for each row of ``obs`` (n, D) into ``out`` (n, 4): one agent of each of n formations."""
    for i in range(obs.shape[0]):
        _pd_action(obs[i], is_leader, off, gains, phys, out[i])


_LEADER_FIELDS = ("v", "q", "omega", "v_hat_L", "v_hat_preview")
_FOLLOWER_FIELDS = ("v", "q", "omega", "w_v_L", "visible_L", "d_FL", "beta_FL", "chi_hat_FL")


class PDPolicy:
    """Callable policy ``obs -> normalised float32 action`` for one agent (see module docstring)."""

    def __init__(self, role: str, layout: ObservationLayout, params: QuadrotorParams, delta: float,
                 gains: PDGains | None = None) -> None:
        if role not in ("leader", "follower"):
            raise ValueError(f"role must be 'leader' or 'follower', got {role!r}")
        self.role = role
        self.layout = layout
        self.params = params
        self.gains = gains or PDGains()
        g = self.gains
        inertia = np.asarray(params.inertia)
        names = _LEADER_FIELDS if role == "leader" else _FOLLOWER_FIELDS
        self._offsets = np.array([layout.slices[n].start for n in names], dtype=np.int64)
        self._gains = np.concatenate([
            [g.k_p, g.k_v, g.a_max, g.speed_margin * params.v_max, delta],
            inertia * g.attitude_bandwidth**2, inertia * 2.0 * g.attitude_damping * g.attitude_bandwidth, inertia,
        ])
        self._phys = np.concatenate([[params.mass, params.gravity], pack_limits(params)[0]])
        self._size = layout.size
        self.last_stats: dict[str, float] = {}

    def reset(self) -> None:
        self.last_stats = {}

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        start = time.perf_counter()
        obs = np.asarray(obs, dtype=np.float32)
        if obs.shape != (self._size,):
            raise ValueError(f"PDPolicy({self.role}): observation must have shape ({self._size},), got {obs.shape}")
        action = np.empty(4, dtype=np.float32)
        _pd_action(obs, self.role == "leader", self._offsets, self._gains, self._phys, action)
        self.last_stats = {"solve_time": time.perf_counter() - start}
        return action

    def batch(self, obs: np.ndarray) -> np.ndarray:
        """Actions (n, 4) for the observations (n, D) of this agent in n formations (one compiled call; the same
        action per row as ``__call__``)."""
        obs = np.ascontiguousarray(obs, dtype=np.float32)
        if obs.ndim != 2 or obs.shape[1] != self._size:
            raise ValueError(f"PDPolicy({self.role}).batch: observations must have shape (n, {self._size}), "
                             f"got {obs.shape}")
        actions = np.empty((obs.shape[0], 4), dtype=np.float32)
        _pd_action_rows(obs, self.role == "leader", self._offsets, self._gains, self._phys, actions)
        return actions


def make_pd_policies(env, gains: PDGains | None = None) -> dict[str, PDPolicy]:
    """One ``PDPolicy`` per agent of a formation env (``parallel_env`` or its ``unwrapped``)."""
    base = getattr(env, "unwrapped", env)
    delta = base.scenario.delta
    return {
        agent: PDPolicy("leader" if agent == "leader" else "follower", base.observation_layout(agent),
                        base.agent_params(agent), delta, gains)
        for agent in base.possible_agents
    }
