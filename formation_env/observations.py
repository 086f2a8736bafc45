"""Local observations: flat float32 vectors with a named layout (name -> slice) that code can query.

Nothing global leaks into a local observation: a follower sees its own state, its own desired offset, its own
range/bearing to the leader and the last broadcast it received; the leader sees its own state, the reference path
(only it knows it) and its range/bearing to each follower.

Absolute position: a follower's own ``x`` is left out by default, but the broadcast of eq. 8 carries the leader's
position, so a follower that sees the leader reconstructs its own as x_F = w_x_L - R(q) d_FL beta_FL (exactly,
up to float32 rounding; a message delay or loss makes it lag). ``broadcast_position=False`` leaves ``w_x_L`` out
of the follower's observation, for followers without any absolute position.

Follower (all followers share one layout, as parameter sharing needs)::

    x            3  own position, inertial [m]          (only with include_position=True)
    v            3  own velocity, inertial [m/s]
    q            4  own attitude quaternion (qx, qy, qz, qw), body -> inertial
    omega        3  own body rates [rad/s]
    chi_hat_FL   3  desired position of the leader in own body frame [m] (eq. 7)
    d_FL         1  range to the leader [m] (eq. 6; 0 when not visible)
    beta_FL      3  unit bearing to the leader, own body frame (eq. 6; 0 when not visible)
    visible_L    1  1 if the leader is within r (eq. 5), else 0
    w_x_L        3  last received broadcast w_L (eq. 8): leader position [m] (absent with broadcast_position=False)
    w_v_L        3  ... leader velocity [m/s]
    w_q_L        4  ... leader attitude quaternion
    w_omega_L    3  ... leader body rates [rad/s]
    w_v_hat_L    3  ... leader reference velocity v_hat_L [m/s]
    message_age  1  steps since that message was broadcast (0 = fresh)

Leader::

    x, v, q, omega   13  own state (as above)
    v_hat_L           3  reference velocity now [m/s] (eq. 19)
    v_hat_preview   3 N  reference velocity at k+1 .. k+N, row-major (N, 3) [m/s]
    then for each follower i = 1..M:
    d_LF{i}           1  range to follower i [m]
    beta_LF{i}        3  unit bearing to follower i, leader body frame
    visible_F{i}      1  1 if follower i is within r
    chi_hat_LF{i}     3  desired position of follower i in the leader's body frame [m] (= -chi_hat_{F_i L})
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, replace

import numba
import numpy as np
from gymnasium import spaces

from formation_env.communication import MESSAGE_DIM

_UNIT = ("q", "beta", "w_q_L")  # name prefixes bounded by [-1, 1]
_FLAG = ("visible",)
_NONNEG = ("d_", "message_age")


@dataclass(frozen=True)
class ObservationLayout:
    """Names, sizes and slices of a flat observation vector.

    Attributes:
        fields: ``(name, size)`` pairs in order.
    """

    fields: tuple[tuple[str, int], ...]
    bounds: tuple[tuple[str, float, float], ...] = ()
    """Known (name prefix, low, high) ranges, checked before the generic rules of ``space``."""

    @functools.cached_property
    def slices(self) -> dict[str, slice]:
        """``name -> slice`` into the observation vector."""
        out, start = {}, 0
        for name, size in self.fields:
            out[name] = slice(start, start + size)
            start += size
        return out

    @functools.cached_property
    def size(self) -> int:
        return sum(size for _, size in self.fields)

    @property
    def names(self) -> list[str]:
        return [name for name, _ in self.fields]

    def get(self, obs: np.ndarray, name: str) -> np.ndarray:
        """The entries of field ``name`` in ``obs`` (the last axis), e.g. ``layout.get(obs, "beta_FL")``."""
        slices = self.slices  # cached; callers must not mutate it
        if name not in slices:
            raise KeyError(f"unknown observation field {name!r}; fields: {self.names}")
        return np.asarray(obs)[..., slices[name]]

    def space(self) -> spaces.Box:
        """The float32 Box with the bounds of each field: the known ``bounds`` (ranges in [0, r], the message age,
        the offsets and the reference velocity), unit vectors in [-1, 1], flags in [0, 1], else unbounded."""
        low = np.full(self.size, -np.inf, dtype=np.float32)
        high = np.full(self.size, np.inf, dtype=np.float32)
        for name, sl in self.slices.items():
            known = [(lo, hi) for prefix, lo, hi in self.bounds if name.startswith(prefix)]
            if known:
                low[sl], high[sl] = known[0]
            elif name.startswith(_UNIT):
                low[sl], high[sl] = -1.0, 1.0
            elif name.startswith(_FLAG):
                low[sl], high[sl] = 0.0, 1.0
            elif name.startswith(_NONNEG):
                low[sl] = 0.0
        return spaces.Box(low, high, dtype=np.float32)

    def table(self) -> str:
        """A Markdown table of the layout (name, slice, size)."""
        rows = ["| name | slice | size |", "|---|---|---|"]
        rows += [f"| `{n}` | {s.start}:{s.stop} | {s.stop - s.start} |" for n, s in self.slices.items()]
        return "\n".join(rows)


def follower_layout(include_position: bool = False, broadcast_position: bool = True) -> ObservationLayout:
    """Layout of every follower's observation."""
    own = (("x", 3),) if include_position else ()
    leader_position = (("w_x_L", 3),) if broadcast_position else ()
    return ObservationLayout(
        own
        + (("v", 3), ("q", 4), ("omega", 3), ("chi_hat_FL", 3), ("d_FL", 1), ("beta_FL", 3), ("visible_L", 1))
        + leader_position
        + (("w_v_L", 3), ("w_q_L", 4), ("w_omega_L", 3), ("w_v_hat_L", 3), ("message_age", 1))
    )


LEADER_PER_FOLLOWER = 8  # d, beta(3), visible, chi_hat(3)


def leader_layout(n_followers: int, horizon: int) -> ObservationLayout:
    """Layout of the leader's observation for M followers and a preview of N steps."""
    fields: tuple[tuple[str, int], ...] = (("x", 3), ("v", 3), ("q", 4), ("omega", 3), ("v_hat_L", 3),
                                           ("v_hat_preview", 3 * horizon))
    for i in range(1, n_followers + 1):
        fields += ((f"d_LF{i}", 1), (f"beta_LF{i}", 3), (f"visible_F{i}", 1), (f"chi_hat_LF{i}", 3))
    return ObservationLayout(fields)


class ObservationBuilder:
    """Writes the local observations of all agents from the env's arrays (one call per step)."""

    def __init__(self, n_followers: int, horizon: int, include_position: bool, chi_hat_FL: np.ndarray,
                 broadcast_position: bool = True, bounds: tuple[tuple[str, float, float], ...] = ()) -> None:
        self.n_followers = n_followers
        self.horizon = horizon
        self.include_position = include_position
        self.message_start = 0 if broadcast_position else 3  # first entry of w_L (eq. 8) the follower sees
        self.leader = replace(leader_layout(n_followers, horizon), bounds=bounds)
        self.follower = replace(follower_layout(include_position, broadcast_position), bounds=bounds)
        self._chi_hat_FL = np.ascontiguousarray(chi_hat_FL, dtype=np.float64)
        assert MESSAGE_DIM == 16

    def build(
        self,
        states: np.ndarray,
        v_hat_window: np.ndarray,
        d_F: np.ndarray,
        beta_F: np.ndarray,
        d_L: np.ndarray,
        beta_L: np.ndarray,
        visible: np.ndarray,
        received: np.ndarray,
        age: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Return fresh ``(leader_obs (D_L,), follower_obs (M, D_F))`` float32 arrays.

        Args:
            states: (M + 1, 13) true states (each agent sees only its own row).
            v_hat_window: (N + 1, 3) reference velocity at k .. k + N.
            d_F: each follower's range to the leader, (M,).
            beta_F: each follower's bearing to the leader, (M, 3).
            d_L: the leader's range to each follower, (M,).
            beta_L: the leader's bearing to each follower, (M, 3).
            visible: (M,) bool, d <= r.
            received: (M, 16) last received broadcast per follower; age: (M,) its age in steps.
        """
        leader = np.empty(self.leader.size, dtype=np.float32)
        followers = np.empty((self.n_followers, self.follower.size), dtype=np.float32)
        _fill_observations(states, v_hat_window, self._chi_hat_FL, d_F, beta_F, d_L, beta_L, visible, received, age,
                           self.include_position, self.message_start, leader, followers)
        return leader, followers


@numba.njit(cache=True)
def _fill_observations(states, window, chi_hat_FL, d_F, beta_F, d_L, beta_L, visible, received, age,
                       include_position, message_start, leader, followers):  # pragma: no cover - compiled
    """Write the layouts of ``leader_layout`` / ``follower_layout`` (module docstring) in one compiled pass."""
    for j in range(13):
        leader[j] = states[0, j]
    for r in range(window.shape[0]):  # v_hat_L (row 0) then the preview k+1 .. k+N
        for c in range(3):
            leader[13 + 3 * r + c] = window[r, c]
    head = 13 + 3 * window.shape[0]
    own = 3 if include_position else 0
    for i in range(followers.shape[0]):
        b = head + LEADER_PER_FOLLOWER * i
        leader[b] = d_L[i]
        leader[b + 4] = visible[i]
        f = followers[i]
        for c in range(3):
            leader[b + 1 + c] = beta_L[i, c]
            leader[b + 5 + c] = -chi_hat_FL[i, c]
            if include_position:
                f[c] = states[i + 1, c]
            f[own + 10 + c] = chi_hat_FL[i, c]
            f[own + 14 + c] = beta_F[i, c]
        for j in range(10):
            f[own + j] = states[i + 1, 3 + j]
        f[own + 13] = d_F[i]
        f[own + 17] = visible[i]
        for j in range(message_start, 16):
            f[own + 18 + j - message_start] = received[i, j]
        f[own + 34 - message_start] = age[i]
