"""Relative sensing, eqs. 5-7: range and body-frame bearing between the leader and each follower.

For agents i, j: d_ij = ||x_j - x_i||, beta_ij = R_i^T (x_j - x_i) / d_ij (a unit vector in i's body frame) and
chi_ij = d_ij beta_ij (eq. 6). j is a neighbour of i, j in N_i, when d_ij <= r (eq. 5). The leader senses every
follower, each follower senses the leader; followers do not sense each other (the paper's graph is a star).

A neighbour outside r yields range 0, bearing (0, 0, 0) and visibility 0, never stale or NaN values. Optional
Gaussian noise (off by default): ``range_std`` [m] is added to d (the result is floored at 0), ``bearing_std``
[rad, approximately: the standard deviation of an isotropic perturbation of the unit vector] is added to beta,
which is then renormalised so it stays a unit vector. The leader's and a follower's measurements of the same
pair draw independent noise.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numba
import numpy as np

from formation_env.dynamics import _rotation_row
from formation_env.validation import check_real

MAX_RANGE_NOISE_STD = 10.0
"""Largest range-noise standard deviation [m]: above six times the sensing radius of the built-in scenarios (1.5 m),
where a range reading carries no information."""
MAX_BEARING_NOISE_STD = np.pi
"""Largest bearing-noise standard deviation: a perturbation of pi on a unit vector already makes the renormalised
bearing nearly uniform on the sphere."""

@dataclass(frozen=True)
class SensingNoise:
    """Measurement noise of eq. 6 (off by default).

    Attributes:
        range_std: standard deviation of additive Gaussian range noise [m].
        bearing_std: standard deviation of the isotropic Gaussian perturbation of the bearing unit vector
            (approximately an angle in rad for small values).
    """

    range_std: float = 0.0
    bearing_std: float = 0.0

    def __post_init__(self) -> None:
        for name, option, high, bound in (("range_std", "range_noise_std", MAX_RANGE_NOISE_STD, "MAX_RANGE_NOISE_STD"),
                                          ("bearing_std", "bearing_noise_std", MAX_BEARING_NOISE_STD,
                                           "MAX_BEARING_NOISE_STD")):
            object.__setattr__(self, name, check_real(f"option {option} (SensingNoise.{name})", getattr(self, name),
                                                      0.0, high, why=f"sensing.{bound}"))

    @property
    def enabled(self) -> bool:
        return self.range_std > 0 or self.bearing_std > 0


@numba.njit(cache=True)
def relative_geometry(states: np.ndarray, chi_LF: np.ndarray, chi_FL: np.ndarray, dist: np.ndarray) -> None:
    """True relative geometry of the star graph (eq. 6), written into the output arrays.

    Args:
        states: (M + 1, 13), row 0 the leader.
        chi_LF: out (M, 3), follower i in the leader's body frame, R_L^T (x_Fi - x_L) [m].
        chi_FL: out (M, 3), the leader in follower i's body frame, R_Fi^T (x_L - x_Fi) [m].
        dist: out (M,), d_{L F_i} = d_{F_i L} [m].
    """
    rot_L = np.empty((3, 3))
    rot_F = np.empty((3, 3))
    _rotation_row(states[0, 6:10], rot_L)
    for i in range(states.shape[0] - 1):
        _rotation_row(states[i + 1, 6:10], rot_F)
        rx = states[i + 1, 0] - states[0, 0]
        ry = states[i + 1, 1] - states[0, 1]
        rz = states[i + 1, 2] - states[0, 2]
        dist[i] = np.sqrt(rx * rx + ry * ry + rz * rz)
        for a in range(3):
            chi_LF[i, a] = rot_L[0, a] * rx + rot_L[1, a] * ry + rot_L[2, a] * rz
            chi_FL[i, a] = -(rot_F[0, a] * rx + rot_F[1, a] * ry + rot_F[2, a] * rz)


@numba.njit(cache=True)
def _measure_rows(
    chi: np.ndarray,
    dist: np.ndarray,
    visible: np.ndarray,
    range_noise: np.ndarray,
    bearing_noise: np.ndarray,
    d_out: np.ndarray,
    beta_out: np.ndarray,
) -> None:
    for i in range(chi.shape[0]):
        if not visible[i] or dist[i] <= 1e-12:
            d_out[i] = 0.0
            beta_out[i, 0] = 0.0
            beta_out[i, 1] = 0.0
            beta_out[i, 2] = 0.0
            continue
        d_out[i] = max(dist[i] + range_noise[i], 0.0)
        bx = chi[i, 0] / dist[i] + bearing_noise[i, 0]
        by = chi[i, 1] / dist[i] + bearing_noise[i, 1]
        bz = chi[i, 2] / dist[i] + bearing_noise[i, 2]
        norm = np.sqrt(bx * bx + by * by + bz * bz)
        beta_out[i, 0] = bx / norm
        beta_out[i, 1] = by / norm
        beta_out[i, 2] = bz / norm


def measure(
    chi: np.ndarray,
    dist: np.ndarray,
    visible: np.ndarray,
    noise: SensingNoise,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """Range and bearing measurements (eq. 6) from true relative positions ``chi`` (M, 3) and ranges (M,).

    Noise is drawn from ``rng`` (the env's generator) only when enabled. Returns ``(d, beta)`` of shapes (M,),
    (M, 3), zero where ``visible`` is False.
    """
    m = chi.shape[0]
    range_noise, bearing_noise = draw_noise(noise, m, rng)
    d_out = np.empty(m)
    beta_out = np.empty((m, 3))
    _measure_rows(chi, dist, visible, range_noise, bearing_noise, d_out, beta_out)
    return d_out, beta_out


def draw_noise(noise: SensingNoise, m: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The noise of one measurement of M neighbours: range (M,) then bearing (M, 3), drawn from ``rng`` in that
    order, each only when its standard deviation is > 0 (read-only zeros otherwise)."""
    if not noise.enabled:
        return _zeros(m)
    range_noise = rng.normal(0.0, noise.range_std, m) if noise.range_std > 0 else np.zeros(m)
    bearing_noise = rng.normal(0.0, noise.bearing_std, (m, 3)) if noise.bearing_std > 0 else np.zeros((m, 3))
    return range_noise, bearing_noise


@functools.lru_cache(maxsize=32)
def _zeros(m: int) -> tuple[np.ndarray, np.ndarray]:
    """Read-only zero noise arrays (cached: the noise-free hot path allocates nothing)."""
    a, b = np.zeros(m), np.zeros((m, 3))
    a.flags.writeable = b.flags.writeable = False
    return a, b
