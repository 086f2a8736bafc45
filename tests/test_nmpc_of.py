"""The offset-free NMPC (``nmpc-of``, issue 17): the disturbance EKF, the closed loops it fixes, the real-time budget
of the ladder and the paper NMPC left as it was."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("casadi")

import formation_env  # noqa: E402
from baselines import controllers  # noqa: E402
from baselines.nmpc import SolverOptions, make_policies  # noqa: E402
from baselines.nmpc.estimator import DisturbanceEkf, EstimatorConfig  # noqa: E402
from baselines.nmpc.follower import FollowerNmpc  # noqa: E402
from baselines.nmpc.model import step_function  # noqa: E402
from baselines.nmpc.offset_free import make_offset_free_policies  # noqa: E402
from baselines.rollout import run_episode  # noqa: E402
from formation_env.dynamics import QuadrotorParams, hover_input, hover_state, step  # noqa: E402

DATA = Path(__file__).parent / "data" / "nmpc_paper_closed_loops.npz"
DELTA = 0.05


def _params() -> QuadrotorParams:
    return formation_env.parallel_env("paper-2").unwrapped.scenario.agent_params(1)


def _one_step_error(params, xi, u, xi_next, d) -> float:
    """||v, omega of the model's prediction (eq. 2 with the disturbance d) - the plant's||."""
    import casadi as ca

    from baselines.nmpc.model import discrete_step

    pred = np.asarray(ca.evalf(discrete_step(ca.DM(xi), ca.DM(u), params, DELTA, disturbance=ca.DM(d)))).ravel()
    return float(np.linalg.norm(np.r_[pred[3:6] - xi_next[3:6], pred[10:13] - xi_next[10:13]]))


# ------------------------------------------------------------------------------------------------ the estimator
def test_estimator_finds_the_force_of_a_heavier_hovering_quad_within_one_second():
    """A quad 20 % heavier than the model hovers on its true hover thrust; the model's prediction is then off by
    the missing weight, f_z = -0.2 m g. Within 1 s (20 steps) the EKF has it to 1 % (and nothing on the other
    axes), and the prediction with the estimate matches the plant where the one without it (the estimator off) does
    not."""
    nominal = _params()
    heavy = dataclasses.replace(nominal, mass=1.2 * nominal.mass)
    u = hover_input(heavy)
    ekf = DisturbanceEkf(nominal, DELTA)
    xi, u_prev = hover_state((0.0, 0.0, 1.0)), None
    for _ in range(21):  # t = 0 .. 1 s
        d = ekf.update(xi, u_prev)
        xi_next = step(xi, u, heavy, DELTA)
        xi, u_prev = xi_next, u
    truth = np.array([0.0, 0.0, -0.2 * nominal.mass * nominal.gravity, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(d, truth, atol=0.01 * abs(truth[2]))
    stats = ekf.stats()
    assert stats["estimator_status"] == "ok" and stats["estimator_resets"] == 0
    assert np.isfinite(stats["estimator_trace"]) and stats["innovation"] < 1e-3
    xi_next = step(xi, u, heavy, DELTA)
    assert _one_step_error(nominal, xi, u, xi_next, d) < 1e-4
    assert _one_step_error(nominal, xi, u, xi_next, np.zeros(6)) > 0.05  # estimator off: 0.098 m/s per step


def test_estimator_finds_a_wind_force_in_the_env_from_the_own_observation():
    """The env's wind (a constant inertial force on every quad), every quad on the hover command: each agent's EKF,
    fed only that agent's own observation (v, q, omega), has the force within 1 s to 5 mN."""
    wind = (0.15, -0.1, 0.0)
    env = formation_env.parallel_env("paper-2", max_cycles=30, wind_force=wind)
    base = env.unwrapped
    obs, _ = env.reset(seed=0)
    params = {a: base.scenario.agent_params(i) for i, a in enumerate(base.possible_agents)}
    ekfs = {a: DisturbanceEkf(params[a], base.scenario.delta) for a in base.possible_agents}
    layouts = {a: base.observation_layout(a) for a in base.possible_agents}
    u_prev = dict.fromkeys(base.possible_agents)
    for _ in range(21):
        for a in base.possible_agents:
            lay = layouts[a]
            xi = np.zeros(13)
            xi[3:6], xi[6:10], xi[10:13] = lay.get(obs[a], "v"), lay.get(obs[a], "q"), lay.get(obs[a], "omega")
            ekfs[a].update(xi, u_prev[a])
            u_prev[a] = hover_input(params[a])
        obs, *_ = env.step({a: np.zeros(4, np.float32) for a in env.agents})
    for a, ekf in ekfs.items():
        np.testing.assert_allclose(ekf.disturbance[:3], wind, atol=5e-3, err_msg=a)
        np.testing.assert_allclose(ekf.disturbance[3:], 0.0, atol=1e-4, err_msg=a)


def test_a_diverging_estimate_is_reported_and_reset():
    """A state jump no force within the bound explains (a 1 m/s kick) resets the filter, is reported, and the step
    predicts with d = 0."""
    params = _params()
    ekf = DisturbanceEkf(params, DELTA)
    xi = hover_state((0.0, 0.0, 1.0))
    ekf.update(xi, None)
    kicked = step(xi, hover_input(params), params, DELTA)
    kicked[5] += 1.0
    d = ekf.update(kicked, hover_input(params))
    stats = ekf.stats()
    assert stats["estimator_status"].startswith("reset (f[2]") and stats["estimator_degraded"]
    assert stats["estimator_resets"] == 1
    np.testing.assert_array_equal(d, np.zeros(6))
    ekf.update(step(kicked, hover_input(params), params, DELTA), hover_input(params))
    assert ekf.stats()["estimator_status"] == "ok" and not ekf.stats()["estimator_degraded"]
    nan = xi.copy()
    nan[4] = np.nan
    ekf.update(nan, hover_input(params))
    assert ekf.stats()["estimator_status"] == "reset (non-finite estimate)"


def test_the_compiled_ekf_update_is_the_equations_of_the_module_docstring():
    """``_ekf_correct`` against the EKF's equations written out in numpy (predict, update, Joseph form, the
    quaternion sign and renormalisation), on random matrices and a measurement with the flipped quaternion sign."""
    from baselines.nmpc.estimator import EKF_DIM, MEASURED, _ekf_correct

    rng = np.random.default_rng(4)
    F = np.eye(EKF_DIM) + 0.1 * rng.normal(size=(EKF_DIM, EKF_DIM))
    A = rng.normal(size=(EKF_DIM, EKF_DIM))
    P, Q = A @ A.T / EKF_DIM, np.diag(rng.uniform(1e-6, 1e-3, EKF_DIM))
    R = np.diag(rng.uniform(1e-6, 1e-4, MEASURED))
    s_pred = rng.normal(size=EKF_DIM)
    s_pred[3:7] /= np.linalg.norm(s_pred[3:7])
    y = s_pred[:MEASURED] + 0.01 * rng.normal(size=MEASURED)
    y[3:7] *= -1.0  # the same attitude, the other sign
    P_ref = F @ P @ F.T + Q
    y_ref = y.copy()
    y_ref[3:7] *= -1.0
    nu = y_ref - s_pred[:MEASURED]
    K = P_ref[:, :MEASURED] @ np.linalg.inv(P_ref[:MEASURED, :MEASURED] + R)
    s_ref = s_pred + K @ nu
    s_ref[3:7] /= np.linalg.norm(s_ref[3:7])
    H = np.zeros((MEASURED, EKF_DIM))
    H[:, :MEASURED] = np.eye(MEASURED)
    I_KH = np.eye(EKF_DIM) - K @ H
    P_ref = I_KH @ P_ref @ I_KH.T + K @ R @ K.T
    s_out, P_out = np.empty(EKF_DIM), np.empty((EKF_DIM, EKF_DIM))
    F_colmajor = np.asfortranarray(F)  # as the estimator holds it (CasADi's dense, column-major output)
    innovation = _ekf_correct(s_pred, F_colmajor, P.copy(), Q, R, y, s_out, P_out)
    np.testing.assert_allclose(s_out, s_ref, rtol=0, atol=1e-10)
    np.testing.assert_allclose(P_out, P_ref, rtol=0, atol=1e-10)
    assert innovation == pytest.approx(np.linalg.norm(nu)) and np.array_equal(y, y_ref)


def test_estimator_config_rejects_nonsense():
    with pytest.raises(ValueError, match="EstimatorConfig.force_walk"):
        EstimatorConfig(force_walk=-1.0)
    with pytest.raises(ValueError, match="EstimatorConfig.max_force"):
        EstimatorConfig(max_force=float("nan"))
    with pytest.raises(TypeError, match="EstimatorConfig"):
        FollowerNmpc(_params(), [0.0, -1.0, 0.0], estimator={"force_walk": 1.0})
    with pytest.raises(ValueError, match="motor_lag_model"):
        FollowerNmpc(_params(), [0.0, -1.0, 0.0], motor_lag_model=0.0)


# ------------------------------------------------------------------------------------------------ closed loops
def _flight(factory, steps: int, **env_options):
    env = formation_env.parallel_env("paper-2", max_cycles=steps, **env_options)
    return run_episode(env, factory(env), seed=0)


@pytest.mark.slow
def test_nmpc_of_removes_the_steady_offset_of_heavier_followers_and_the_paper_nmpc_does_not():
    """mass-followers (followers 20 % heavier, the leader nominal), 6 s: the paper NMPC's followers sag off their
    slots, nmpc-of's are in formation, its EKF holding the missing weight."""
    options = {"mass_scale": 1.2, "airframe_leader": False}
    paper = _flight(make_policies, 120, **options)
    of = _flight(make_offset_free_policies, 120, **options)
    assert paper.formation_error[-1].min() > 0.08
    assert of.formation_error[-1].max() < 0.02
    weight = _params().mass * _params().gravity
    for agent in of.agents[1:]:
        assert abs(of.stats[agent][-1]["d_fz"] + 0.2 * weight) < 0.02 * weight
    assert abs(of.stats["leader"][-1]["d_fz"]) < 0.02 * weight


def test_motor_lag_with_the_lag_model_needs_no_escalation():
    """motor-lag (a 50 ms plant lag), nmpc-of with the lag model and a real-time budget of one control period: the
    RTI's judge trusts (nearly) every step and IPOPT never runs."""

    def factory(env):
        return make_offset_free_policies(env, motor_lag_model=0.05, options=SolverOptions(budget=1.0))

    traj = _flight(factory, 60, motor_lag=0.05)
    assert not traj.termination_reason
    stats = [s for a in traj.agents for s in traj.stats[a]]
    rungs = [s["rung"] for s in stats]
    assert rungs.count("ipopt") == 0 and rungs.count("rti") >= 0.95 * len(rungs)
    assert all(s["budget"] == pytest.approx(DELTA) for s in stats)
    assert traj.formation_error[-1].max() < 0.05


def test_budget_stops_the_ladder_and_is_reported():
    """The budget honoured: with a budget no iteration fits in (1e-6 control periods), a step the judge rejects
    (a 90 deg yaw error from rest) runs its first (real-time) iteration only, never reaches IPOPT, and is reported
    as stopped at and over the budget. Without a budget the same step iterates and escalates (the paper ladder)."""
    params = _params()
    xi = hover_state((0.0, 0.0, 1.0))
    xi[6:10] = [0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)]

    def first_step(budget):
        ctrl = FollowerNmpc(params, [0.0, -1.0, 0.0], options=SolverOptions(solver="rti", budget=budget,
                                                                            max_sqp_iterations=2))
        ctrl.solve(xi, [0.3, -0.8, 0.1], np.zeros(3), np.zeros(3))
        return ctrl

    cut = first_step(1e-6)
    s = cut.last_stats
    assert s["rung"] != "ipopt" and s["iterations"] == 1 and s["budget_stop"] and s["over_budget"]
    assert cut.solver.counters["ipopt"] == 0 and s["budget_stops"] == 1 and s["over_budget_steps"] == 1
    assert "budget reached after 1 iterations" in s["detail"]
    assert "budget spent, no ipopt" in s["detail"] and "over budget" in s["detail"]
    free = first_step(None)
    assert free.last_stats["rung"] == "ipopt" and free.last_stats["iterations"] > 2 and "budget" not in free.last_stats


def test_the_budget_counts_cpu_time_and_is_off_by_default(monkeypatch):
    """The real-time budget (``SolverOptions.budget``) is off by default (a closed loop in which it binds depends on
    the machine's load: see ``ocp.SolverOptions``) and both NMPCs take it; it counts the process's CPU time: a step
    whose SQP spent the budget in CPU time (faked here) does not start IPOPT, though almost no wall time passed."""
    import types

    import baselines.nmpc.rti as rti_module
    import baselines.nmpc.solver as solver_module

    assert SolverOptions().budget is None
    env = formation_env.parallel_env("paper-2", max_cycles=3)
    obs, _ = env.reset(seed=0)
    for factory in (make_policies, make_offset_free_policies):
        for options, budget in ((None, None), (SolverOptions(budget=1.0), DELTA)):
            pols = factory(env, options=options)
            for agent in env.possible_agents:
                pols[agent](obs[agent])
                assert pols[agent].last_stats.get("budget") == (None if budget is None else pytest.approx(budget))

    params = _params()
    xi = hover_state((0.0, 0.0, 1.0))
    xi[6:10] = [0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)]  # a step the judge rejects (as above)
    ctrl = FollowerNmpc(params, [0.0, -1.0, 0.0], options=SolverOptions(solver="rti", max_sqp_iterations=2,
                                                                        budget=1.0))
    cpu = iter(np.arange(100) * 0.3 * DELTA)  # every read of the CPU clock: 30 % more of the budget spent
    fake = types.SimpleNamespace(perf_counter=solver_module.time.perf_counter, process_time=lambda: float(next(cpu)))
    monkeypatch.setattr(solver_module, "time", fake)
    monkeypatch.setattr(rti_module, "time", fake)
    ctrl.solve(xi, [0.3, -0.8, 0.1], np.zeros(3), np.zeros(3))
    s = ctrl.last_stats
    assert s["rung"] != "ipopt" and ctrl.solver.counters["ipopt"] == 0
    assert s["budget_stop"] and "budget spent, no ipopt" in s["detail"]
    assert s["over_budget"] and "ms CPU" in s["detail"]
    assert s["solve_time"] < DELTA  # in wall time the step was within the budget


def test_nmpc_of_is_registered_as_a_leader():
    for name in ("nmpc-of", "nmpc-of-lag"):
        assert name in controllers.leader_names()
    env = formation_env.parallel_env("paper-2", max_cycles=3)
    pols = controllers.make_policies("nmpc-of", env, leader="nmpc-of")
    obs, _ = env.reset(seed=0)
    for agent in env.possible_agents:
        action = pols[agent](obs[agent])
        assert action.shape == (4,) and np.isfinite(action).all()
        stats = pols[agent].last_stats
        assert stats["status"] == "ok" and stats["estimator_status"] == "init" and "budget" not in stats


# ------------------------------------------------------------------------------------------------ the paper NMPC
@pytest.mark.parametrize("name, options", [("nominal", {}),
                                           pytest.param("motor_lag", {"motor_lag": 0.05}, marks=pytest.mark.slow)])
def test_paper_nmpc_closed_loops_are_unchanged(name, options):
    """The paper's NMPC (no estimator, no lag model) flies the closed loops recorded before issue 17 (paper-2, seed
    0, 40 steps, nominal and under a 50 ms motor lag, which escalates to IPOPT). Recorded with the code of commit
    8103162; identical bit for bit on the machine that recorded them. Nominal also with the real-time budget, which it
    never reaches."""
    traj = _flight(make_policies, 40, **options)
    if name == "nominal":
        budgeted = _flight(lambda env: make_policies(env, options=SolverOptions(budget=1.0)), 40, **options)
        assert all(not s["budget_stop"] and not s["over_budget"] for a in budgeted.agents for s in budgeted.stats[a])
        np.testing.assert_array_equal(budgeted.actions, traj.actions)
    np.testing.assert_allclose(traj.actions.astype(np.float32), np.load(DATA)[name], rtol=0.0, atol=1e-6)


def test_paper_ocp_is_the_same_function_without_the_options():
    """The paper follower OCP's dynamics equal eq. 2 of the simulator, and nmpc-of's with d = 0 equals it."""
    params = _params()
    from baselines.nmpc.follower import follower_spec
    from baselines.nmpc.weights import resolve_weights

    w = resolve_weights(None)
    paper, of = follower_spec(params, w), follower_spec(params, w, offset_free=True)
    assert paper.n_p == 9 and of.n_p == 15 and paper.nz == of.nz == 16
    rng = np.random.default_rng(0)
    z = np.r_[hover_state((0, 0, 1)), 0.1, -0.2, 0.3]
    z[3:6] = rng.normal(scale=0.05, size=3)
    u = hover_input(params) + [0.2, 0.001, -0.002, 0.0005]
    p = rng.normal(size=9)
    a = np.asarray(paper.dynamics(z, u, p, np.zeros(0))).ravel()
    b = np.asarray(of.dynamics(z, u, np.r_[p, np.zeros(6)], np.zeros(0))).ravel()
    np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(a[:13], np.asarray(step_function(params, DELTA)(z[:13], u)).ravel(), atol=1e-12)


def test_episode_metrics_report_the_budget_share_only_where_a_budget_was_flown():
    """``EpisodeMetrics.budget_hit_pct`` is NaN for an NMPC without a budget (not 0 %: nothing was measured against
    one), a share in [0, 100] with one; ``solver_not_ok_pct`` is a share either way."""
    from baselines.metrics import episode_metrics

    env = formation_env.parallel_env("paper-2", max_cycles=5)
    for options in (None, SolverOptions(budget=1.0)):
        m = episode_metrics(run_episode(env, make_policies(env, options=options), seed=0), env, 0)
        assert 0.0 <= m.solver_not_ok_pct <= 100.0
        assert np.isnan(m.budget_hit_pct) if options is None else 0.0 <= m.budget_hit_pct <= 100.0
