"""Formation geometry generators: the offsets chi_hat_{F_i L} (eq. 7) of rings and grids of any size.

``custom_scenario(name, ring_offsets(50, spacing=1.0), sensing_radius=...)`` builds a 50-follower task without typing
offsets by hand; ``ring_scenario`` / ``grid_scenario`` also pick a sensing radius r that covers every slot with a
margin (the built-in scenarios' r = 1.5 m only reaches about 1.25 m of slot distance).

Offsets follow the scenarios' convention (R_hat = I): follower i's slot is ``x_L - chi_hat_{F_i L}``, so the
offsets below are minus the slot positions relative to the leader. All slots lie in the leader's horizontal plane.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from formation_env.scenarios import Scenario, custom_scenario

REACH_MARGIN = 1.5  # sensing radius = margin * the farthest slot (the paper scenarios: 1.5 m for 1 m)


def ring_offsets(n_followers: int, spacing: float = 1.0, radius: float | None = None) -> list[tuple[float, ...]]:
    """``n_followers`` slots evenly on a circle around the leader, follower 1 ahead (+x), counter-clockwise.

    Args:
        n_followers: M >= 1.
        spacing: distance between neighbouring slots [m] (sets the radius, ``spacing / (2 sin(pi / M))``); for
            M < 6 the radius is at least ``spacing`` so that no slot is closer to the leader than to a neighbour.
        radius: the circle's radius [m] instead (overrides ``spacing``).
    """
    m = _count(n_followers)
    if radius is None:
        if not (np.isfinite(spacing) and spacing > 0):
            raise ValueError(f"spacing must be finite and > 0, got {spacing!r}")
        radius = max(spacing, spacing / (2.0 * np.sin(np.pi / m))) if m > 1 else spacing
    if not (np.isfinite(radius) and radius > 0):
        raise ValueError(f"radius must be finite and > 0, got {radius!r}")
    angle = 2.0 * np.pi * np.arange(m) / m
    return [(-radius * float(np.cos(a)), -radius * float(np.sin(a)), 0.0) for a in angle]


def grid_offsets(n_followers: int, spacing: float = 1.0) -> list[tuple[float, ...]]:
    """``n_followers`` slots on a square grid of pitch ``spacing`` [m] centred on the leader (its cell left free),
    nearest cells first (ties by angle), so the grid is as compact as possible."""
    m = _count(n_followers)
    if not (np.isfinite(spacing) and spacing > 0):
        raise ValueError(f"spacing must be finite and > 0, got {spacing!r}")
    half = int(np.ceil(np.sqrt(m + 1) / 2.0)) + 1
    cells = [(i, j) for i in range(-half, half + 1) for j in range(-half, half + 1) if (i, j) != (0, 0)]
    cells.sort(key=lambda c: (c[0] ** 2 + c[1] ** 2, np.arctan2(c[1], c[0])))
    return [(-spacing * i, -spacing * j, 0.0) for i, j in cells[:m]]


def ring_scenario(n_followers: int, spacing: float = 1.0, name: str | None = None, **fields: Any) -> Scenario:
    """A ``custom_scenario`` with ``ring_offsets``; ``sensing_radius`` defaults to 1.5 x the ring radius."""
    return _scenario(name or f"ring-{n_followers}", ring_offsets(n_followers, spacing), fields)


def grid_scenario(n_followers: int, spacing: float = 1.0, name: str | None = None, **fields: Any) -> Scenario:
    """A ``custom_scenario`` with ``grid_offsets``; ``sensing_radius`` defaults to 1.5 x the farthest slot."""
    return _scenario(name or f"grid-{n_followers}", grid_offsets(n_followers, spacing), fields)


def _scenario(name: str, offsets: list[tuple[float, ...]], fields: dict[str, Any]) -> Scenario:
    reach = max(float(np.linalg.norm(o)) for o in offsets)
    fields.setdefault("sensing_radius", REACH_MARGIN * reach)
    return custom_scenario(name, offsets, **fields)


def _count(n_followers: int) -> int:
    if isinstance(n_followers, bool) or int(n_followers) != n_followers or n_followers < 1:
        raise ValueError(f"n_followers must be an integer >= 1, got {n_followers!r}")
    return int(n_followers)
