"""One definition of each formula, imported where it is used: the NMPC's cost terms are the env's reward terms, the
NMPC sweep composes rotations with the env's Hamilton product, the command line's solver names are the NMPC's."""

from __future__ import annotations

import numpy as np
import pytest

from formation_env import dynamics, rewards
from formation_env.dynamics import QuadrotorParams


def test_the_stage_cost_kernel_uses_the_one_attitude_error():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(3, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    states = np.zeros((3, 13))
    states[:, 6:10] = q
    params = [QuadrotorParams()] * 3
    out = {k: np.zeros(3) for k in ("cost", "formation_error", "velocity_error", "att_error", "speed")}
    rewards.stage_costs(states, np.zeros((3, 4)), np.zeros((3, 4)), np.stack([rewards.input_scale(p) for p in params]),
                        np.ones(3), np.zeros(3), np.zeros((2, 3)), np.zeros((2, 3)), np.zeros((2, 3)),
                        np.ones(2, dtype=np.bool_), np.ones(3, dtype=np.bool_), rewards.CostWeights().packed(),
                        out["cost"], out["formation_error"], out["velocity_error"], out["att_error"], out["speed"])
    np.testing.assert_array_equal(out["att_error"], rewards.unit_attitude_error(q[:, 0], q[:, 1], q[:, 2]))
    np.testing.assert_allclose(rewards.attitude_error(q), out["att_error"], rtol=1e-15)


def test_the_nmpc_cost_takes_the_envs_input_scale_and_attitude_error(monkeypatch):
    pytest.importorskip("casadi")
    from baselines.nmpc import model

    params = QuadrotorParams(mass=0.9, arm_length=0.2)
    limits = model.InputLimits.from_params(params)
    np.testing.assert_array_equal(limits.u_scale, rewards.input_scale(params))  # bit for bit, not close
    monkeypatch.setattr(model, "input_scale_of", lambda *args: ("env's", args))
    assert limits.u_scale == ("env's", (limits.hover_thrust, limits.lever, limits.tau_z_max))
    monkeypatch.setattr(model, "unit_attitude_error", lambda qx, qy, qz: ("env's", qx, qy, qz))
    assert model.attitude_error([1.0, 2.0, 3.0, 4.0]) == ("env's", 1.0, 2.0, 3.0)


def test_the_sweep_composes_rotations_with_the_envs_hamilton_product():
    pytest.importorskip("casadi")
    from baselines.nmpc import sweep

    assert sweep.quat_multiply is dynamics.quat_multiply
