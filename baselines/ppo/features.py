"""Follower input features for the learned policies: functions of one follower's own observation only.

Two feature sets, selected by name and stored with every saved policy:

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

Every feature is clipped to +-``CLIP`` so that the Box bounds are finite (SB3 / Gymnasium checkers) and an odd state
cannot feed the network huge inputs.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from formation_env.observations import ObservationLayout

FEATURE_SETS = ("relative", "raw")
CLIP = 10.0
POS_SCALE, VEL_SCALE, RATE_SCALE, AGE_SCALE = 0.25, 0.1, 1.0, 10.0


def _rotation(q: np.ndarray) -> np.ndarray:
    """R(q) body -> inertial for quaternions (n, 4) stored (x, y, z, w); returns (n, 3, 3)."""
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    n = np.sum(q * q, axis=1)
    s = np.where(n > 0, 2.0 / np.where(n > 0, n, 1.0), 0.0)
    r = np.empty((q.shape[0], 3, 3))
    r[:, 0, 0] = 1 - s * (y * y + z * z)
    r[:, 0, 1] = s * (x * y - z * w)
    r[:, 0, 2] = s * (x * z + y * w)
    r[:, 1, 0] = s * (x * y + z * w)
    r[:, 1, 1] = 1 - s * (x * x + z * z)
    r[:, 1, 2] = s * (y * z - x * w)
    r[:, 2, 0] = s * (x * z - y * w)
    r[:, 2, 1] = s * (y * z + x * w)
    r[:, 2, 2] = 1 - s * (x * x + y * y)
    return r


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
        s = layout.slices
        self._s = s
        self.size = layout.size if kind == "raw" else 27
        self.space = spaces.Box(-CLIP, CLIP, (self.size,), np.float32)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs)
        single = obs.ndim == 1
        rows = obs.reshape(1, -1) if single else obs
        if rows.shape[1] != self.layout.size:
            raise ValueError(f"follower observation must have {self.layout.size} entries, got {rows.shape[1]}")
        out = rows.astype(np.float32) if self.kind == "raw" else self._relative(rows.astype(np.float64))
        np.clip(out, -CLIP, CLIP, out=out)
        return out[0] if single else out

    def _relative(self, o: np.ndarray) -> np.ndarray:
        s = self._s
        q = o[:, s["q"]].copy()
        q[q[:, 3] < 0] *= -1.0
        rot = _rotation(q)
        chi = o[:, s["d_FL"]] * o[:, s["beta_FL"]]
        chi_hat = o[:, s["chi_hat_FL"]]
        e_body = chi_hat - chi
        e_in = chi_hat - np.einsum("nij,nj->ni", rot, chi)
        v = o[:, s["v"]]
        v_leader = o[:, s["w_v_L"]]
        v_ref = o[:, s["w_v_hat_L"]]
        out = np.concatenate(
            [
                e_in / POS_SCALE,
                e_body / POS_SCALE,
                (v - v_leader) / VEL_SCALE,
                (v - v_ref) / VEL_SCALE,
                v / VEL_SCALE,
                v_ref / VEL_SCALE,
                q,
                o[:, s["omega"]] / RATE_SCALE,
                o[:, s["visible_L"]],
                o[:, s["message_age"]] / AGE_SCALE,
            ],
            axis=1,
        )
        return out.astype(np.float32)
