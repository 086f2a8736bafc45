"""Normalised actions and the input set U of eq. 4.

Every agent acts with ``a in Box(-1, 1, (4,), float32)``, mapped so that every action in the box is an input of
U (eq. 4) and ``a = 0`` is hover:

* thrust, piecewise linear: ``a0 = -1 -> T = 0``, ``a0 = 0 -> T = m g``, ``a0 = 1 -> T = 4 * 9.81 * m``;
* roll/pitch torque scaled by the thrust-dependent bound of eq. 4: ``tau_x,y = a1,2 * T * a_l / 4``;
* yaw torque: ``tau_z = a3 * 0.01 N m`` (``QuadrotorParams.tau_z_max``).

``action_to_input`` and ``input_to_action`` are inverse on the box / on U (batched, any leading axes); the
NMPC baselines solve for physical inputs and use ``input_to_action`` to act in the env.
"""

from __future__ import annotations

from collections.abc import Sequence

import numba
import numpy as np

from formation_env.dynamics import QuadrotorParams

ACTION_DIM = 4
LIMIT_DIM = 4  # packed row: [hover_thrust, thrust_max, a_l / 4, tau_z_max]


def pack_limits(params: QuadrotorParams | Sequence[QuadrotorParams]) -> np.ndarray:
    """Input limits as packed rows ``[hover_thrust, thrust_max, a_l/4, tau_z_max]`` (one row per agent)."""
    if isinstance(params, QuadrotorParams):
        params = [params]
    return np.array(
        [[p.hover_thrust, p.thrust_max, p.tau_xy_max_per_newton, p.tau_z_max] for p in params], dtype=np.float64
    )


@numba.njit(cache=True)
def _action_to_input_rows(action: np.ndarray, limits: np.ndarray, out: np.ndarray) -> None:
    for i in range(action.shape[0]):
        hover, t_max, lever, tz_max = limits[i, 0], limits[i, 1], limits[i, 2], limits[i, 3]
        a0 = action[i, 0]
        thrust = hover * (1.0 + a0) if a0 <= 0.0 else hover + a0 * (t_max - hover)
        out[i, 0] = thrust
        out[i, 1] = action[i, 1] * thrust * lever
        out[i, 2] = action[i, 2] * thrust * lever
        out[i, 3] = action[i, 3] * tz_max


@numba.njit(cache=True, inline="always")
def input_to_action_row(u: np.ndarray, limits: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    """The inverse map of eq. 4 for one input ``u`` (4,) with one packed limit row (``pack_limits``) into ``out``
    (4,), unclipped: the one definition, used by ``input_to_action`` and by compiled controllers (the PD)."""
    hover, t_max, lever, tz_max = limits[0], limits[1], limits[2], limits[3]
    thrust = u[0]
    out[0] = thrust / hover - 1.0 if thrust <= hover else (thrust - hover) / (t_max - hover)
    bound = thrust * lever
    out[1] = u[1] / bound if bound > 0.0 else 0.0
    out[2] = u[2] / bound if bound > 0.0 else 0.0
    out[3] = u[3] / tz_max


@numba.njit(cache=True)
def _input_to_action_rows(u: np.ndarray, limits: np.ndarray, out: np.ndarray) -> None:
    for i in range(u.shape[0]):
        input_to_action_row(u[i], limits[i], out[i])


@numba.njit(cache=True, inline="always")
def _finite_row(row: np.ndarray) -> bool:  # pragma: no cover - compiled
    for j in range(row.shape[0]):
        if not np.isfinite(row[j]):
            return False
    return True


@numba.njit(cache=True, inline="always")
def _clip_row_into(src: np.ndarray, dst: np.ndarray) -> bool:  # pragma: no cover - compiled
    """``dst = clip(src, -1, 1)`` (in place when ``dst`` is ``src``); True if an entry was clipped."""
    hit = False
    for j in range(src.shape[0]):
        a = src[j]
        if a > 1.0:
            a = 1.0
            hit = True
        elif a < -1.0:
            a = -1.0
            hit = True
        dst[j] = a
    return hit


@numba.njit(cache=True)
def clip_actions(rows: np.ndarray, clipped: np.ndarray) -> int:
    """Clip ``rows`` (n, 4) into the box in place and flag clipped rows; returns the first row holding NaN/inf
    (rows are then left unchanged), or -1."""
    for i in range(rows.shape[0]):
        if not _finite_row(rows[i]):
            return i
    for i in range(rows.shape[0]):
        clipped[i] = _clip_row_into(rows[i], rows[i])
    return -1


@numba.njit(cache=True)
def pack_actions(leader: np.ndarray, followers: np.ndarray, rows: np.ndarray, clipped: np.ndarray) -> int:
    """``rows[e, 0] = leader[e]``, ``rows[e, 1:] = followers[e]`` (E, M + 1, 4), clipped into the box, with the
    clipped flags (E, M + 1); returns the first agent row ``e * (M + 1) + i`` holding NaN/inf (``rows`` and
    ``clipped`` are then left unchanged), or -1. The batched ``clip_actions`` of ``formation_env.vector_env``."""
    n_formations, m = followers.shape[0], followers.shape[1]
    for e in range(n_formations):
        if not _finite_row(leader[e]):
            return e * (m + 1)
        for i in range(m):
            if not _finite_row(followers[e, i]):
                return e * (m + 1) + i + 1
    for e in range(n_formations):
        clipped[e, 0] = _clip_row_into(leader[e], rows[e, 0])
        for i in range(m):
            clipped[e, i + 1] = _clip_row_into(followers[e, i], rows[e, i + 1])
    return -1


def _limit_rows(params: QuadrotorParams | np.ndarray, n_rows: int) -> np.ndarray:
    limits = pack_limits(params) if isinstance(params, QuadrotorParams) else np.asarray(params, dtype=np.float64)
    return np.ascontiguousarray(np.broadcast_to(limits.reshape(-1, LIMIT_DIM), (n_rows, LIMIT_DIM)))


def action_to_input(action: np.ndarray, params: QuadrotorParams | np.ndarray) -> np.ndarray:
    """Map normalised actions ``(..., 4)`` in [-1, 1] to physical inputs ``[T, tau_x, tau_y, tau_z]`` in U (eq. 4).

    Args:
        action: normalised actions; values are used as given (clip first if they may leave the box).
        params: one ``QuadrotorParams`` for all rows, or packed limit rows from ``pack_limits``.
    """
    action = np.asarray(action, dtype=np.float64)
    rows = np.ascontiguousarray(action.reshape(-1, ACTION_DIM))
    out = np.empty_like(rows)
    _action_to_input_rows(rows, _limit_rows(params, rows.shape[0]), out)
    return out.reshape(action.shape)


def input_to_action(u: np.ndarray, params: QuadrotorParams | np.ndarray, clip: bool = True) -> np.ndarray:
    """Inverse of ``action_to_input``: physical inputs ``(..., 4)`` to normalised float32 actions.

    With ``clip=True`` (default) the result is clipped into [-1, 1], which projects an input slightly outside U
    (e.g. solver round-off) onto the nearest feasible action. Non-finite inputs raise ``ValueError``.
    """
    u = np.asarray(u, dtype=np.float64)
    if not np.all(np.isfinite(u)):
        raise ValueError(f"input_to_action: non-finite input {u!r}")
    rows = np.ascontiguousarray(u.reshape(-1, ACTION_DIM))
    out = np.empty_like(rows)
    _input_to_action_rows(rows, _limit_rows(params, rows.shape[0]), out)
    if clip:
        np.clip(out, -1.0, 1.0, out=out)
    return out.reshape(u.shape).astype(np.float32)


def hover_action() -> np.ndarray:
    """The action that commands hover thrust and zero torque (all zeros)."""
    return np.zeros(ACTION_DIM, dtype=np.float32)
