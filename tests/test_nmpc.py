"""NMPC reference policies (issue 3): convergence, fallbacks, locality, and the fast solver against IPOPT."""

import dataclasses

import numpy as np
import pytest

pytest.importorskip("casadi")

import formation_env  # noqa: E402
from baselines.nmpc import (  # noqa: E402
    FollowerNmpc,
    LeaderNmpc,
    NmpcWeights,
    SolverOptions,
    codegen,
    make_policies,
    ocp,  # noqa: E402
)
from baselines.rollout import run_episode  # noqa: E402
from formation_env.dynamics import QuadrotorParams, hover_state, rotation_matrix, step  # noqa: E402
from formation_env.rewards import CostWeights  # noqa: E402

WEIGHTS = dict(q_A=1000.0)  # the tuned attitude weight (see the report in baselines/nmpc/leader.py)
# The ladder's tests fly without the real-time budget (SolverOptions.budget: CPU time, so whether the IPOPT rung fits
# in it depends on the machine; a rescue from the offset start below takes 11 IPOPT iterations, 100-200 ms). The
# budget's own tests are in test_nmpc_of.py.
LADDER = SolverOptions(budget=None)
PARAMS = QuadrotorParams()
DT = 0.05


def _in_U(u, params=PARAMS):
    lever = params.arm_length / 4
    return (np.all(np.isfinite(u)) and -1e-12 <= u[0] <= params.thrust_max + 1e-9
            and abs(u[1]) <= u[0] * lever + 1e-9 and abs(u[2]) <= u[0] * lever + 1e-9
            and abs(u[3]) <= params.tau_z_max + 1e-12)


def _follower_run(controller, steps, start=(0.3, 1.35, 0.15), v_leader=(0.05, 0.0, 0.0)):
    v_l = np.array(v_leader)
    x_l = np.zeros(3)
    xi = hover_state(start)
    errors, speeds = [], []
    for _ in range(steps):
        chi = rotation_matrix(xi[6:10]).T @ (x_l - xi[:3])  # eq. 6
        u = controller.solve(xi, chi, v_l, v_l)
        assert _in_U(u)
        xi = step(xi, u, PARAMS, DT)
        x_l = x_l + DT * v_l
        errors.append(np.linalg.norm(controller.chi_hat - rotation_matrix(xi[6:10]).T @ (x_l - xi[:3])))
        speeds.append(np.linalg.norm(xi[3:6]))
    return np.array(errors), np.array(speeds), xi


def test_follower_reaches_slot_behind_constant_velocity_leader():
    ctrl = FollowerNmpc(PARAMS, [0.0, -1.0, 0.0], NmpcWeights(**WEIGHTS), options=LADDER)
    errors, speeds, xi = _follower_run(ctrl, 200)
    assert errors[0] > 0.3
    assert errors[-1] < 0.02  # within 2 cm after 10 s
    assert speeds.max() < PARAMS.v_max * 1.01  # eq. 3 (soft, 1 % tolerance)
    assert abs(np.linalg.norm(xi[3:6]) - 0.05) < 0.01  # moving with the leader
    assert ctrl.last_stats["status"] == "ok" and ctrl.last_stats["fallback"] is False
    assert ctrl.solver.counters["fallbacks"] == 0


def test_warm_start_plan_is_shifted_and_reset_forgets_it():
    ctrl = FollowerNmpc(PARAMS, [0.0, -1.0, 0.0], NmpcWeights(**WEIGHTS))
    _follower_run(ctrl, 5)
    plan = ctrl.plan.copy()
    assert not np.allclose(plan, np.tile(ctrl.spec.limits.u_hover, (ctrl.horizon, 1)))
    ctrl.reset()
    assert np.allclose(ctrl.plan, np.tile(ctrl.spec.limits.u_hover, (ctrl.horizon, 1)))


def test_leader_tracks_reference_velocity():
    chi_hat = np.array([[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]])
    ctrl = LeaderNmpc(PARAMS, chi_hat, weights=NmpcWeights(**WEIGHTS))
    xi = hover_state()
    errs = []
    for k in range(160):
        t = (k + np.arange(ctrl.horizon + 1)) * DT
        v_hat = np.stack([0.05 + 0 * t, 0.06 * np.sin(0.5 * t), 0 * t], axis=1)  # eq. 19
        chi = chi_hat @ rotation_matrix(xi[6:10])  # followers on their slots: R^T chi_hat (leader body frame)
        u = ctrl.solve(xi, chi, np.ones(2), v_hat)
        assert _in_U(u)
        xi = step(xi, u, PARAMS, DT)
        errs.append(np.linalg.norm(v_hat[1] - xi[3:6]))
    assert max(errs[-40:]) < 0.005  # tracks v_hat within 5 mm/s after 6 s
    assert ctrl.solver.counters["fallbacks"] == 0


def test_leader_mask_drops_invisible_follower():
    chi_hat = np.array([[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]])
    ctrl = LeaderNmpc(PARAMS, chi_hat, weights=NmpcWeights(**WEIGHTS))
    v_hat = np.tile([0.05, 0.0, 0.0], (ctrl.horizon + 1, 1))
    u_a = ctrl.solve(hover_state(), chi_hat + [0.3, 0.0, 0.0], np.array([1.0, 0.0]), v_hat)
    ctrl.reset()
    far = chi_hat.copy()
    far[1] = [0.0, -40.0, 0.0]  # an invisible follower's measurement is ignored whatever it says
    u_b = ctrl.solve(hover_state(), far + [0.3, 0.0, 0.0] * np.array([[1], [0]]), np.array([1.0, 0.0]), v_hat)
    np.testing.assert_allclose(u_a, u_b, atol=1e-9)


def test_forced_failures_fall_back_to_shifted_plan_then_hover():
    ctrl = FollowerNmpc(PARAMS, [0.0, -1.0, 0.0], NmpcWeights(**WEIGHTS), options=LADDER)
    _follower_run(ctrl, 3)
    plan = ctrl.plan.copy()
    xi = hover_state((0.3, 1.35, 0.15))
    xi_nan = xi.copy()
    xi_nan[4] = np.nan
    u = ctrl.solve(xi_nan, [0.0, -1.0, 0.0], np.zeros(3), np.zeros(3))  # NaN state: shifted plan
    assert _in_U(u) and ctrl.last_stats["fallback"] and "fallback_shift" in ctrl.last_stats["status"]
    np.testing.assert_allclose(u, ctrl.spec.limits.project(plan[0]))
    ctrl.solver.options = dataclasses.replace(ctrl.solver.options, time_limit=0.0)  # every solve too slow now
    statuses = []
    for _ in range(ctrl.horizon + 2):
        u = ctrl.solve(xi, [0.0, -1.0, 0.0], np.zeros(3), np.zeros(3))
        assert _in_U(u)
        statuses.append(ctrl.last_stats["status"])
    assert statuses[0].startswith("fallback_shift (slow")
    assert statuses[-1].startswith("fallback_hover")
    np.testing.assert_allclose(u, ctrl.spec.limits.u_hover)
    assert ctrl.last_stats["fallbacks"] == ctrl.horizon + 3
    assert ctrl.solver.counters["slow"] == ctrl.horizon + 2


def test_failed_ipopt_solve_is_reported_and_safe():
    opts = SolverOptions(solver="ipopt", ipopt_options={"max_iter": 1})
    ctrl = FollowerNmpc(PARAMS, [0.0, -1.0, 0.0], NmpcWeights(**WEIGHTS), options=opts)
    u = ctrl.solve(hover_state((0.3, 1.35, 0.15)), [-0.3, -1.35, -0.15], np.zeros(3), np.zeros(3))
    assert _in_U(u)
    assert ctrl.last_stats["fallback"] and "fallback_hover" in ctrl.last_stats["status"]
    assert "Maximum_Iterations" in ctrl.last_stats["status"]


def test_nlpsol_options_reach_casadi_and_the_rest_ipopt():
    """``ipopt_options`` keys that are CasADi nlpsol options (``compiler``, ``jit``...) are not prefixed with
    ``ipopt.`` (IPOPT would reject them); the others are IPOPT's."""
    opts = SolverOptions(solver="ipopt", ipopt_options={"jit": False, "compiler": "shell", "max_iter": 1})
    ctrl = FollowerNmpc(PARAMS, [0.0, -1.0, 0.0], NmpcWeights(**WEIGHTS), options=opts)
    ctrl.solve(hover_state((0.3, 1.35, 0.15)), [-0.3, -1.35, -0.15], np.zeros(3), np.zeros(3))
    assert "Maximum_Iterations" in ctrl.last_stats["status"]  # max_iter reached IPOPT


def test_compiled_code_is_cached(monkeypatch):
    first = FollowerNmpc(PARAMS, [0.0, 1.0, 0.0], NmpcWeights(**WEIGHTS))
    if not first.solver.compiled:
        pytest.skip("no C compiler: nothing is compiled, so nothing is cached")

    def no_compiler(*args, **kwargs):
        raise AssertionError(f"the C compiler ran again: {args[0] if args else kwargs}")

    monkeypatch.setattr(codegen.subprocess, "run", no_compiler)  # a cache hit never compiles
    again = FollowerNmpc(PARAMS, [0.0, 1.0, 0.0], NmpcWeights(**WEIGHTS))
    assert again.solver.compiled and again.solver.build_info["cached"] == "memory"
    monkeypatch.setattr(codegen, "_FUNCTION_CACHE", {})  # a new process: the library comes from the disk cache
    from_disk = FollowerNmpc(PARAMS, [0.0, 1.0, 0.0], NmpcWeights(**WEIGHTS))
    assert from_disk.solver.compiled and from_disk.solver.build_info["cached"] == "disk"
    xi = hover_state((0.3, 1.35, 0.15))
    np.testing.assert_array_equal(again.solve(xi, -xi[:3], np.zeros(3), np.zeros(3)),
                                  from_disk.solve(xi, -xi[:3], np.zeros(3), np.zeros(3)))


def test_no_compiler_falls_back(monkeypatch):
    monkeypatch.setattr(ocp, "find_compiler", lambda: None)
    with pytest.warns(UserWarning, match="IPOPT"):
        auto = FollowerNmpc(PARAMS, [0.0, -1.0, 0.0], NmpcWeights(**WEIGHTS), options=SolverOptions(solver="auto"))
    assert auto.solver.solver == "ipopt"
    with pytest.warns(UserWarning, match="IPOPT"):
        pols = make_policies(_env(), solver="fast")
    assert all(p.controller.solver.solver == "ipopt" for p in pols.values())
    with pytest.warns(UserWarning, match="virtual machine"):
        rti = FollowerNmpc(PARAMS, [0.0, -1.0, 0.0], NmpcWeights(**WEIGHTS),
                           options=SolverOptions(solver="rti", compile=True, budget=None))  # VM: ~8 ms an iteration
    assert rti.solver.solver == "rti" and not rti.solver.compiled
    u = rti.solve(hover_state((0.3, 1.35, 0.15)), [-0.3, -1.35, -0.15], np.zeros(3), np.zeros(3))
    assert _in_U(u) and rti.last_stats["status"] == "ok"


def _env(scenario="paper-2", max_cycles=200, **options):
    return formation_env.parallel_env(scenario, max_cycles=max_cycles, cost_weights=CostWeights(**WEIGHTS),
                                      **options)


def test_make_policies_act_in_action_space_from_own_observation_only():
    env_a, env_b = _env(), _env()
    pol_a, pol_b = make_policies(env_a), make_policies(env_b)
    obs_a, _ = env_a.reset(seed=1)
    env_b.reset(seed=2)  # a different world: policies built on it must not read it
    for agent, obs in obs_a.items():
        a1 = pol_a[agent](obs)
        a2 = pol_b[agent](obs)
        assert a1.dtype == np.float32 and a1.shape == (4,)
        assert env_a.action_space(agent).contains(a1)
        np.testing.assert_array_equal(a1, a2)
        assert {"solve_time", "iterations", "status", "cost", "fallback"} <= set(pol_a[agent].last_stats)


def test_paper2_closed_loop_reaches_formation():
    env = _env(max_cycles=200)  # 10 s
    traj = run_episode(env, make_policies(env), seed=0)
    assert traj.termination_reason == ""
    err = np.asarray(traj.formation_error)
    assert err[-1].max() < 0.02  # every follower within 2 cm of its slot at t = 10 s
    assert traj.time_to_formation() < 10.0  # below the 5 cm threshold from then on (the paper: t = 10 s)
    assert np.max(traj.speed) < 1.01 * PARAMS.v_max
    assert not any(s["fallback"] for st in traj.stats.values() for s in st)


def test_fast_closed_loop_cost_within_5_percent_of_ipopt():
    costs = {}
    for solver in ("fast", "ipopt"):
        env = _env(max_cycles=30)
        costs[solver] = run_episode(env, make_policies(env, solver=solver), seed=0).closed_loop_cost
    assert abs(costs["fast"] - costs["ipopt"]) <= 0.05 * abs(costs["ipopt"])


@pytest.mark.slow
def test_fast_closed_loop_cost_within_5_percent_of_ipopt_long():
    costs = {}
    for solver in ("fast", "ipopt"):
        env = _env(max_cycles=200)
        costs[solver] = run_episode(env, make_policies(env, solver=solver), seed=0).closed_loop_cost
    assert abs(costs["fast"] - costs["ipopt"]) <= 0.05 * abs(costs["ipopt"])


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["paper-2", "paper-5"])
def test_formation_under_30_percent_message_loss(scenario):
    env = _env(scenario, max_cycles=400, message_loss=0.3)
    traj = run_episode(env, make_policies(env), seed=0)
    assert np.asarray(traj.formation_error)[-1].max() < 0.03
    assert not any(s["fallback"] for st in traj.stats.values() for s in st)


@pytest.mark.parametrize("scenario", ["paper-2", "paper-5"])
def test_formation_under_30_percent_message_loss_short(scenario):
    """CI variant of the 20 s test below: in formation (< 5 cm) by t = 6 s with 30 % of the broadcasts lost."""
    env = _env(scenario, max_cycles=120, message_loss=0.3)
    traj = run_episode(env, make_policies(env), seed=0)
    assert traj.termination_reason == ""
    assert np.asarray(traj.formation_error)[-1].max() < 0.05
    assert all(s["status"] == "ok" for st in traj.stats.values() for s in st)


def test_paper5_closed_loop_reaches_formation_short():
    """CI variant of the 20 s test below: paper-5 in formation (< 5 cm) by t = 6 s, every step ok."""
    env = _env("paper-5", max_cycles=120)
    traj = run_episode(env, make_policies(env), seed=0)
    assert traj.termination_reason == ""
    assert traj.time_to_formation() < 4.0
    assert all(s["status"] == "ok" for st in traj.stats.values() for s in st)


@pytest.mark.slow
def test_paper5_closed_loop_reaches_formation():
    env = _env("paper-5", max_cycles=400)
    traj = run_episode(env, make_policies(env), seed=0)
    assert traj.time_to_formation() < 10.0
    assert np.asarray(traj.formation_error)[-1].max() < 0.02


def test_overspeed_start_uses_soft_qp_and_recovers():
    ctrl = FollowerNmpc(PARAMS, [0.0, -1.0, 0.0], NmpcWeights(**WEIGHTS))
    xi = hover_state((0.0, 1.0, 0.0))
    xi[3:6] = [0.25, 0.0, 0.0]  # 2.5 x v_max: the hard speed rows cannot be met at the first stages
    x_l = np.zeros(3)
    speeds, soft_qps = [], 0
    for _ in range(60):
        chi = rotation_matrix(xi[6:10]).T @ (x_l - xi[:3])
        u = ctrl.solve(xi, chi, np.zeros(3), np.zeros(3))
        assert _in_U(u)
        assert ctrl.last_stats["status"] == "ok"
        soft_qps += ctrl.last_stats["soft_qps"]
        xi = step(xi, u, PARAMS, DT)
        speeds.append(np.linalg.norm(xi[3:6]))
    assert soft_qps > 0
    assert ctrl.solver.counters["fallbacks"] == 0
    assert speeds[-1] <= PARAMS.v_max


def test_leader_sum_of_squares_mode():
    chi_hat = np.array([[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]])
    ctrl = LeaderNmpc(PARAMS, chi_hat, weights=NmpcWeights(leader_error_mode="sum_of_squares", **WEIGHTS))
    v_hat = np.tile([0.05, 0.0, 0.0], (ctrl.horizon + 1, 1))
    # a symmetric displacement cancels in "sum" mode (eq. 9a) but not in "sum_of_squares"
    shifted = chi_hat + [[0.0, 0.2, 0.0], [0.0, -0.2, 0.0]]
    ctrl.solve(hover_state(), shifted, np.ones(2), v_hat)
    cost_sos = ctrl.last_stats["cost"]
    plain = LeaderNmpc(PARAMS, chi_hat, weights=NmpcWeights(**WEIGHTS))
    plain.solve(hover_state(), shifted, np.ones(2), v_hat)
    assert cost_sos > plain.last_stats["cost"] + 1.0
    assert ctrl.last_stats["status"] == "ok"


def test_follower_policy_dead_reckons_when_leader_not_visible():
    env = _env()
    pols = make_policies(env)
    obs, _ = env.reset(seed=0)
    pol = pols["follower_1"]
    lay = env.unwrapped.observation_layout("follower_1")
    pol(obs["follower_1"])
    chi_seen = pol._chi.copy()
    blind = obs["follower_1"].copy()
    for name in ("d_FL", "beta_FL", "visible_L"):
        blind[lay.slices[name]] = 0.0
    action = pol(blind)
    assert np.all(np.isfinite(action)) and env.action_space("follower_1").contains(action)
    q = np.asarray(lay.get(obs["follower_1"], "q"), dtype=float)
    v_f = np.asarray(lay.get(obs["follower_1"], "v"), dtype=float)
    v_l = np.asarray(lay.get(obs["follower_1"], "w_v_L"), dtype=float)
    expected = chi_seen + DT * rotation_matrix(q / np.linalg.norm(q)).T @ (v_l - v_f)  # eq. 18
    np.testing.assert_allclose(pol._chi, expected, atol=1e-9)


# Golden regression: the first 5 actions of paper-2 from fixed initial states (fast solver, explicit weights and
# alpha). A change here means the controllers' behaviour changed: regenerate only on purpose (last: the globalised
# SQP of issue 7 with eq. 4 exact in w coordinates; no untimed start-up iterations).
GOLDEN_ACTIONS = np.array([
    [[0, -0.00848555658, 0.105558544, 0],
     [-0.0810336545, 0.467172623, -0.14078477, 0.057477545],
     [0.018174706, 0.265887141, 0.413160652, 0.0386092402]],
    [[6.93823458e-05, -0.00306252018, -0.0274904892, 2.37969175e-06],
     [0.0137072206, -0.231058434, 0.0725842938, 0.0550952964],
     [-0.00350370537, -0.182866931, -0.272304833, 0.0385867544]],
    [[6.8014022e-05, 0.00484037772, -0.0850424096, 2.11505926e-06],
     [0.0183887556, -0.284745842, 0.0946601778, 0.046723213],
     [-0.0172289535, -0.20227097, -0.303354621, 0.0343481302]],
    [[-5.88966213e-06, 0.00586545561, -0.0523424, 4.6991309e-07],
     [0.00282274489, -0.136094213, 0.0467756093, 0.0347287394],
     [-0.00176468666, -0.0790850893, -0.117783502, 0.027193645]],
    [[-2.15654582e-05, 0.00312246871, -0.00435974263, -4.62165474e-07],
     [-0.0258405674, 0.0183566865, -0.00927449949, 0.0237539336],
     [0.00478989538, 0.0406983644, 0.061584644, 0.0203738008]],
])


def test_golden_five_steps():
    weights = CostWeights(q_F=10.0, q_V=10.0, q_R=0.1, q_A=1000.0, q_N=10.0, leader_error_mode="sum")
    env = formation_env.parallel_env("paper-2", max_cycles=5, cost_weights=weights)
    init = np.stack([hover_state((0, 0, 1.0)), hover_state((0.1, 1.15, 1.05)), hover_state((-0.1, -0.9, 0.95))])
    pols = make_policies(env, alpha=0.5)
    obs, _ = env.reset(seed=0, options={"initial_states": init})
    for k in range(5):
        actions = {a: pols[a](obs[a]) for a in env.agents}
        got = np.stack([actions[a] for a in env.possible_agents])
        np.testing.assert_allclose(got, GOLDEN_ACTIONS[k], atol=1e-5, err_msg=f"step {k}")
        obs, *_ = env.step(actions)
