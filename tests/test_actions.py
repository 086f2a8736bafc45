"""The action box maps into U of eq. 4, and back."""

import numpy as np
import pytest

from formation_env.actions import action_to_input, hover_action, input_to_action
from formation_env.dynamics import QuadrotorParams

P = QuadrotorParams()


def test_zero_action_is_hover():
    np.testing.assert_allclose(action_to_input(hover_action(), P), [P.hover_thrust, 0, 0, 0])


def test_corners_and_round_trip():
    rng = np.random.default_rng(0)
    a = rng.uniform(-1, 1, (1000, 4))
    a[:4] = [[-1, 0, 0, 0], [1, 1, -1, 1], [0, 1, 1, -1], [-1, 1, 1, 1]]
    u = action_to_input(a, P)
    T, tau = u[:, 0], u[:, 1:]
    assert np.all((T >= 0) & (T <= P.thrust_max + 1e-12))
    bound = T * P.arm_length / 4
    assert np.all(np.abs(tau[:, 0]) <= bound + 1e-12) and np.all(np.abs(tau[:, 1]) <= bound + 1e-12)
    assert np.all(np.abs(tau[:, 2]) <= 0.01 + 1e-15)
    assert u[1, 0] == pytest.approx(P.thrust_max)
    back = input_to_action(u, P)
    keep = T > 0  # at zero thrust the torque bound is 0 and the torque action is undetermined
    np.testing.assert_allclose(back[keep], a[keep], atol=1e-6)


def test_input_to_action_rejects_nonfinite():
    with pytest.raises(ValueError, match="non-finite"):
        input_to_action(np.array([np.nan, 0, 0, 0]), P)
