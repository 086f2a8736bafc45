"""Input features of the learned policies: functions of one agent's own observation only (every learner's:
SB3, RLlib, imitation, and the saved policies at run time).

Follower features (``FollowerFeatures``): two feature sets, selected by name and stored with every saved policy:

* ``"raw"``: the env's follower observation as is (float32, clipped to +-``CLIP``).
* ``"relative"`` (default): quantities a controller needs, computed from the same observation (nothing else leaks
  in), scaled to order one::

      e_in        3  own position minus slot, inertial: chi_hat_FL - R chi_FL, chi_FL = d_FL beta_FL   / 0.25 m
      e_body      3  body-frame formation error chi_hat_FL - chi_FL (the reward's eq. 9b term)          / 0.25 m
      dv_leader   3  own velocity minus the broadcast leader velocity w_v_L (inertial)                  / 0.1 m/s
      dv_ref      3  own velocity minus the broadcast reference velocity w_v_hat_L                      / 0.1 m/s
      v           3  own velocity (inertial)                                                            / 0.1 m/s
      v_ref       3  broadcast reference velocity w_v_hat_L                                             / 0.1 m/s
      q           4  own attitude quaternion (x, y, z, w), sign fixed so that w >= 0
      omega       3  own body rates                                                                     / 1 rad/s
      visible     1  leader within the sensing radius
      age         1  message age                                                                        / 10 steps

  ``R`` is the follower's own attitude (from its own ``q``). When the leader is not visible, ``d_FL`` and
  ``beta_FL`` are 0, so ``e_in`` and ``e_body`` become ``chi_hat_FL`` and the ``visible`` flag says why.
* ``"relative-leader"``: ``relative`` and, from the leader's broadcast w_L (eq. 8), the leader's attitude and body
  rates, from which its acceleration can be read (its thrust tilts with it, eq. 1)::

      q_L         4  broadcast leader attitude w_q_L (x, y, z, w), sign fixed so that w >= 0
      omega_L     3  broadcast leader body rates w_omega_L                                          / 1 rad/s

Leader features (``LeaderFeatures``, the learned leader of ``baselines.rllib``; 16 + 3 N + 4 M numbers)::

    e_v          3  v_hat_L - v_L, the velocity-tracking error of eq. 12 (eq. 19's reference)   / 0.1 m/s
    v            3  own velocity (inertial)                                                      / 0.1 m/s
    q            4  own attitude quaternion (x, y, z, w), sign fixed so that w >= 0
    omega        3  own body rates                                                               / 1 rad/s
    v_hat        3  reference velocity now (eq. 19)                                              / 0.1 m/s
    preview   3 N   reference at k+1 .. k+N minus v_hat now                                      / 0.1 m/s
    per follower i: e_LFi (3) = chi_hat_LFi - d_LFi beta_LFi, the follower's error in the leader frame
                    (the summand of eq. 9a)                                                       / 0.25 m
                    visible_Fi (1)

  The leader's own position ``x`` is left out: the task (track v_hat, hold the formation) does not depend on where
  the team is, and an absolute position would make the policy depend on the start.

Every feature is clipped to +-``CLIP`` so that the Box bounds are finite (SB3 / Gymnasium checkers) and an odd state
cannot feed the network huge inputs.
"""

from __future__ import annotations

import numba
import numpy as np
from gymnasium import spaces

from formation_env.dynamics import _rotation_row
from formation_env.observations import ObservationLayout

FEATURE_SETS = ("relative", "raw", "relative-leader")
CLIP = 10.0
POS_SCALE, VEL_SCALE, RATE_SCALE, AGE_SCALE = 0.25, 0.1, 1.0, 10.0


_FIELDS = ("v", "q", "omega", "chi_hat_FL", "d_FL", "beta_FL", "visible_L", "w_v_L", "w_v_hat_L", "message_age")
RELATIVE_SIZE = 27
LEADER_EXTRA_SIZE = 7
"""``relative-leader``: the broadcast leader attitude (4) and body rates (3) after the 27 ``relative`` features."""


@numba.njit(cache=True, inline="always")
def _finite(x: float) -> float:
    """``np.nan_to_num(x)``: NaN -> 0, +-inf -> the largest finite float64."""
    if np.isnan(x):
        return 0.0
    if np.isinf(x):
        return 1.7976931348623157e308 if x > 0 else -1.7976931348623157e308
    return x


@numba.njit(cache=True)
def _relative_rows(obs: np.ndarray, idx: np.ndarray, out: np.ndarray) -> None:
    """The ``relative`` features of each row of ``obs`` into ``out`` (n, 27), and with ``out`` (n, 34) the
    ``relative-leader`` ones; ``idx`` = start of each field of ``_FIELDS`` and of w_q_L, w_omega_L (-1: absent)."""
    iv, iq, iw, ich, id_, ib, ivis, ivl, ivr, iage, iql, iwl = idx
    q_unit = np.zeros(4)
    rot = np.zeros((3, 3))
    for n in range(obs.shape[0]):
        o = obs[n]
        qx, qy, qz, qw = o[iq], o[iq + 1], o[iq + 2], o[iq + 3]
        if qw < 0.0:
            qx, qy, qz, qw = -qx, -qy, -qz, -qw
        nq = np.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
        if nq > 0.0:
            q_unit[0], q_unit[1], q_unit[2], q_unit[3] = qx / nq, qy / nq, qz / nq, qw / nq
            _rotation_row(q_unit, rot)  # R(q), body -> inertial (the env's one definition)
        else:  # not a quaternion: identity, as before
            rot[:] = np.eye(3)
        d = o[id_]
        c0, c1, c2 = d * o[ib], d * o[ib + 1], d * o[ib + 2]  # chi_FL, body frame
        r0 = rot[0, 0] * c0 + rot[0, 1] * c1 + rot[0, 2] * c2  # R chi_FL
        r1 = rot[1, 0] * c0 + rot[1, 1] * c1 + rot[1, 2] * c2
        r2 = rot[2, 0] * c0 + rot[2, 1] * c1 + rot[2, 2] * c2
        h0, h1, h2 = o[ich], o[ich + 1], o[ich + 2]
        row = out[n]
        row[0] = (h0 - r0) / POS_SCALE
        row[1] = (h1 - r1) / POS_SCALE
        row[2] = (h2 - r2) / POS_SCALE
        row[3] = (h0 - c0) / POS_SCALE
        row[4] = (h1 - c1) / POS_SCALE
        row[5] = (h2 - c2) / POS_SCALE
        for a in range(3):
            v = o[iv + a]
            row[6 + a] = (v - o[ivl + a]) / VEL_SCALE
            row[9 + a] = (v - o[ivr + a]) / VEL_SCALE
            row[12 + a] = v / VEL_SCALE
            row[15 + a] = o[ivr + a] / VEL_SCALE
            row[22 + a] = o[iw + a] / RATE_SCALE
        row[18], row[19], row[20], row[21] = qx, qy, qz, qw
        row[25] = o[ivis]
        row[26] = o[iage] / AGE_SCALE
        if out.shape[1] > RELATIVE_SIZE:  # relative-leader: the broadcast leader attitude and body rates
            lx, ly, lz, lw = _finite(o[iql]), _finite(o[iql + 1]), _finite(o[iql + 2]), _finite(o[iql + 3])
            if lw < 0.0:
                lx, ly, lz, lw = -lx, -ly, -lz, -lw
            row[27], row[28], row[29], row[30] = lx, ly, lz, lw
            for a in range(3):
                row[31 + a] = o[iwl + a] / RATE_SCALE
        for a in range(out.shape[1]):
            x = row[a]
            if x > CLIP:
                row[a] = CLIP
            elif x < -CLIP:
                row[a] = -CLIP
            elif not np.isfinite(x):
                row[a] = 0.0


class FollowerFeatures:
    """Maps follower observations (D,) or (n, D) to float32 features (F,) or (n, F).

    Args:
        layout: the env's follower layout (``env.observation_layout("follower_1")``).
        kind: ``"relative"`` or ``"raw"`` (module docstring).
    """

    def __init__(self, layout: ObservationLayout, kind: str = "relative") -> None:
        if kind not in FEATURE_SETS:
            raise ValueError(f"unknown feature set {kind!r}; valid: {list(FEATURE_SETS)}")
        self.kind = kind
        self.layout = layout
        slices = layout.slices
        missing = [f for f in _FIELDS if f not in slices]
        if missing:
            raise ValueError(f"follower layout lacks the field(s) {missing}")
        if kind == "relative-leader" and not {"w_q_L", "w_omega_L"} <= set(slices):
            raise ValueError("follower layout lacks the broadcast leader attitude (w_q_L, w_omega_L)")
        leader = [slices[f].start if f in slices else -1 for f in ("w_q_L", "w_omega_L")]
        self._idx = np.array([slices[f].start for f in _FIELDS] + leader, dtype=np.int64)
        self.size = {"raw": layout.size, "relative": RELATIVE_SIZE,
                     "relative-leader": RELATIVE_SIZE + LEADER_EXTRA_SIZE}[kind]
        self.space = spaces.Box(-CLIP, CLIP, (self.size,), np.float32)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs)
        single = obs.ndim == 1
        rows = obs.reshape(1, -1) if single else obs
        if rows.shape[1] != self.layout.size:
            raise ValueError(f"follower observation must have {self.layout.size} entries, got {rows.shape[1]}")
        if self.kind == "raw":
            out = np.clip(rows.astype(np.float32), -CLIP, CLIP)
        else:
            out = np.empty((rows.shape[0], self.size), dtype=np.float32)
            _relative_rows(np.ascontiguousarray(rows, dtype=np.float64), self._idx, out)
        return out[0] if single else out


class LeaderFeatures:
    """Maps leader observations (D,) or (n, D) to float32 features (F,) or (n, F) (module docstring).

    Args:
        layout: the env's leader layout (``env.observation_layout("leader")``).
    """

    def __init__(self, layout: ObservationLayout) -> None:
        self.layout = layout
        s = layout.slices
        needed = ["v", "q", "omega", "v_hat_L", "v_hat_preview"]
        missing = [f for f in needed if f not in s]
        if missing:
            raise ValueError(f"leader layout lacks the field(s) {missing}")
        self.n_followers = sum(1 for name in s if name.startswith("d_LF"))
        self._follower_fields = [(s[f"d_LF{i}"], s[f"beta_LF{i}"], s[f"visible_F{i}"], s[f"chi_hat_LF{i}"])
                                 for i in range(1, self.n_followers + 1)]
        self.horizon = (s["v_hat_preview"].stop - s["v_hat_preview"].start) // 3
        self.size = 16 + 3 * self.horizon + 4 * self.n_followers
        self.space = spaces.Box(-CLIP, CLIP, (self.size,), np.float32)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float64)
        single = obs.ndim == 1
        rows = obs.reshape(1, -1) if single else obs
        if rows.shape[1] != self.layout.size:
            raise ValueError(f"leader observation must have {self.layout.size} entries, got {rows.shape[1]}")
        s = self.layout.slices
        v, v_hat = rows[:, s["v"]], rows[:, s["v_hat_L"]]
        q = rows[:, s["q"]]
        q = np.where(q[:, 3:4] < 0.0, -q, q)
        preview = rows[:, s["v_hat_preview"]].reshape(len(rows), self.horizon, 3) - v_hat[:, None]
        parts = [(v_hat - v) / VEL_SCALE, v / VEL_SCALE, q, rows[:, s["omega"]] / RATE_SCALE, v_hat / VEL_SCALE,
                 preview.reshape(len(rows), -1) / VEL_SCALE]
        for d, beta, visible, chi_hat in self._follower_fields:
            parts.append((rows[:, chi_hat] - rows[:, d] * rows[:, beta]) / POS_SCALE)
            parts.append(rows[:, visible])
        out = np.concatenate(parts, axis=1)
        out = np.clip(np.nan_to_num(out, nan=0.0, posinf=CLIP, neginf=-CLIP), -CLIP, CLIP).astype(np.float32)
        return out[0] if single else out
