"""Policy inputs of the RLlib modules: the follower's ``relative`` features (shared with the SB3 path) and the
leader's features, both functions of one agent's own observation only.

Leader features (``LeaderFeatures``, 76 + 4 M numbers, clipped to +-``CLIP``), scaled to order one::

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
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from baselines.ppo.features import CLIP, POS_SCALE, RATE_SCALE, VEL_SCALE, FollowerFeatures
from formation_env.observations import ObservationLayout

__all__ = ["FollowerFeatures", "LeaderFeatures"]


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
