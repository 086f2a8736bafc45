"""The NMPC reference away from the nominal start (issue 7): recovery, honest statuses, the escalation ladder,
failure injection, the policies' handling of bad observations, and the stage cost pinned to the env's reward."""

import dataclasses

import numpy as np
import pytest

pytest.importorskip("casadi")

import casadi as ca  # noqa: E402

import formation_env  # noqa: E402
from baselines.nmpc import FollowerNmpc, NmpcWeights, SolverOptions, make_policies  # noqa: E402
from baselines.nmpc.follower import follower_spec  # noqa: E402
from baselines.nmpc.leader import leader_spec  # noqa: E402
from baselines.nmpc.rti import CondensedRti  # noqa: E402
from baselines.nmpc.sweep import quat_from_ypr  # noqa: E402
from baselines.rollout import run_episode  # noqa: E402
from formation_env.dynamics import QuadrotorParams, hover_state, rotation_matrix, step  # noqa: E402
from formation_env.rewards import CostWeights, input_scale, stage_costs  # noqa: E402

PARAMS = QuadrotorParams()
DT = 0.05


def _perturbed_start(scenario: str, changes: dict) -> np.ndarray:
    """The seeded nominal start (seed 0) with ``{agent index: {"yaw"/"roll": deg, "v": (3,)}}`` applied."""
    env = formation_env.parallel_env(scenario)
    env.reset(seed=0)
    states = env.true_states().copy()
    for index, change in changes.items():
        if "yaw" in change or "roll" in change:
            states[index, 6:10] = quat_from_ypr(change.get("yaw", 0.0), roll_deg=change.get("roll", 0.0))
        if "v" in change:
            states[index, 3:6] = change["v"]
    return states


# The ladder's capability is tested without the real-time budget (``SolverOptions.budget`` is CPU time: whether an
# IPOPT rescue fits in one control period depends on the machine; with the budget, the starts below still recovered
# on a slow 2-core machine, with some budget-cut steps falling back to the shifted plan).
LADDER = SolverOptions(budget=None)

# The starts of issue 7's table: each flipped the plain RTI within about 1 s while reporting "ok" at every step.
PERTURBED = {
    "follower yawed 20 deg": ("paper-2", {1: {"yaw": 20.0}}),
    "leader yawed 40 deg": ("paper-2", {0: {"yaw": 40.0}}),
    "leader 60 deg, followers -30 / +45 deg": ("paper-2", {0: {"yaw": 60.0}, 1: {"yaw": -30.0}, 2: {"yaw": 45.0}}),
    "leader rolled 10 deg": ("paper-2", {0: {"roll": 10.0}}),
    "follower rolled 10 deg": ("paper-2", {1: {"roll": 10.0}}),
    "leader at 0.5 m/s": ("paper-2", {0: {"v": (0.5, 0.0, 0.0)}}),
    "paper-5: follower yawed 45 deg": ("paper-5", {3: {"yaw": 45.0}}),
}


@pytest.mark.parametrize("case", sorted(PERTURBED))
def test_fast_solver_recovers_from_perturbed_start(case):
    scenario, changes = PERTURBED[case]
    env = formation_env.parallel_env(scenario, max_cycles=160)
    traj = run_episode(env, make_policies(env, options=LADDER), seed=0,
                       options={"initial_states": _perturbed_start(scenario, changes)})
    assert traj.termination_reason == "", case
    assert np.asarray(traj.formation_error)[-1].max() < 0.05, case  # in formation by t = 8 s
    stats = [s for st in traj.stats.values() for s in st]
    assert not any(s["fallback"] for s in stats), case
    # every step ended on a checked rung, and every "ok" step's plan is no worse than the shifted plan
    assert {s["rung"] for s in stats} <= {"rti", "sqp", "ipopt"}
    assert all(s["merit"] <= s["cost_shift"] * (1 + 1e-9) + 1e-9 for s in stats if s["rung"] in ("rti", "sqp"))


def test_nominal_start_stays_one_iteration_per_step():
    env = formation_env.parallel_env("paper-2", max_cycles=100)
    traj = run_episode(env, make_policies(env), seed=0)
    stats = [s for st in traj.stats.values() for s in st]
    assert all(s["status"] == "ok" for s in stats)
    assert np.mean([s["rung"] == "rti" for s in stats]) > 0.98  # one real-time iteration is the normal case


def _yawed_follower_run(options: SolverOptions, steps: int = 40):
    """A follower yawed 30 deg beside a leader at rest, flown by a FollowerNmpc with ``options``."""
    ctrl = FollowerNmpc(PARAMS, [0.0, -1.0, 0.0], NmpcWeights(q_A=1000.0), options=options)
    xi = hover_state((0.2, 1.2, 0.0))
    xi[6:10] = quat_from_ypr(30.0)
    stats = []
    for _ in range(steps):
        chi = rotation_matrix(xi[6:10]).T @ (-xi[:3])  # eq. 6, leader at the origin
        u = ctrl.solve(xi, chi, np.zeros(3), np.zeros(3))
        stats.append(dict(ctrl.last_stats))
        xi = step(xi, u, PARAMS, DT)
    return ctrl, stats, xi


def test_plain_rti_failure_is_never_reported_ok():
    """Without globalisation (full steps, one iteration, no escalation) a yawed start needs steps the judge
    rejects: those are reported degraded or as fallbacks, never "ok"."""
    plain = SolverOptions(line_search=False, max_sqp_iterations=1, escalate_ipopt=False)
    _, stats, _ = _yawed_follower_run(plain)
    poor = [s for s in stats if s["rung"] != "rti"]
    assert poor, "the plain RTI should meet at least one untrusted step from a 30 deg yaw"
    assert all(s["status"] != "ok" for s in poor)
    assert all(s["status"].startswith(("degraded", "fallback_")) for s in poor)


def test_forced_bad_step_escalates_to_ipopt(monkeypatch):
    """A QP that returns a wild direction: the line search finds no decrease, IPOPT solves the step."""
    original = CondensedRti._qp_step

    def wild(self, key):
        out = original(self, key)
        return None if out is None else (out[0] * 0 + 50.0, out[1], -1e9)

    # the ladder without the real-time budget (the budget's own tests: test_nmpc_of.py)
    ctrl = FollowerNmpc(PARAMS, [0.0, -1.0, 0.0], NmpcWeights(q_A=1000.0), options=SolverOptions(budget=None))
    xi = hover_state((0.2, 1.2, 0.0))
    ctrl.solve(xi, -xi[:3], np.zeros(3), np.zeros(3))
    monkeypatch.setattr(CondensedRti, "_qp_step", wild)
    u = ctrl.solve(xi, -xi[:3], np.zeros(3), np.zeros(3))
    stats = ctrl.last_stats
    assert stats["rung"] == "ipopt" and stats["status"] == "ok"
    assert "line search found no decrease" in stats["detail"]
    assert ctrl.solver.counters["ipopt"] == 1 and stats["escalations"] == 1
    assert np.all(np.isfinite(u))
    # without the IPOPT rung the same step falls back to the shifted plan, reported as such
    ctrl.solver.options = dataclasses.replace(ctrl.solver.options, escalate_ipopt=False)
    ctrl.solve(xi, -xi[:3], np.zeros(3), np.zeros(3))
    assert ctrl.last_stats["status"].startswith("fallback_shift (line search found no decrease")


def test_time_limit_does_not_livelock_after_a_failure(monkeypatch):
    """After a failed step the next one is an ordinary warm-started iteration (no re-run of start-up
    iterations that then exceed the limit forever)."""
    ctrl, _, xi = _yawed_follower_run(SolverOptions(time_limit=5.0), steps=30)
    bad = xi.copy()
    bad[3] = np.nan
    ctrl.solve(bad, -xi[:3], np.zeros(3), np.zeros(3))
    assert ctrl.last_stats["status"].startswith("fallback_shift (non_finite_input")
    calls = []
    original = CondensedRti.iterate
    monkeypatch.setattr(CondensedRti, "iterate", lambda self, *a: calls.append(1) or original(self, *a))
    chi = rotation_matrix(xi[6:10]).T @ (-xi[:3])
    ctrl.solve(xi, chi, np.zeros(3), np.zeros(3))
    assert ctrl.last_stats["status"] == "ok" and len(calls) == ctrl.last_stats["iterations"] <= 3


def test_first_call_iterations_are_timed(monkeypatch):
    spent = []
    original = CondensedRti.iterate

    def timed(self, *args):
        import time

        t0 = time.perf_counter()
        out = original(self, *args)
        spent.append(time.perf_counter() - t0)
        return out

    ctrl = FollowerNmpc(PARAMS, [0.0, -1.0, 0.0], NmpcWeights(q_A=1000.0))
    monkeypatch.setattr(CondensedRti, "iterate", timed)
    xi = hover_state((0.3, 1.35, 0.15))
    ctrl.solve(xi, -xi[:3], np.zeros(3), np.zeros(3))
    assert len(spent) == ctrl.last_stats["iterations"]
    assert ctrl.last_stats["solve_time"] >= sum(spent)


def test_fallback_counts_reset_per_episode_and_accumulate():
    env = formation_env.parallel_env("paper-2", max_cycles=5)
    pols = make_policies(env)
    lay = env.observation_layout("follower_1")
    for episode in range(2):
        for pol in pols.values():
            pol.reset()
        obs, _ = env.reset(seed=episode)
        if episode == 0:
            obs["follower_1"][lay.slices["v"]] = np.nan
        pols["follower_1"](obs["follower_1"])
        stats = pols["follower_1"].last_stats
        assert stats["fallbacks"] == (1 if episode == 0 else 0)
        assert stats["fallbacks_total"] == 1


def test_solver_options_reject_nonsense():
    with pytest.raises(ValueError, match="solver"):
        SolverOptions(solver="foo")
    with pytest.raises(ValueError, match="max_sqp_iterations"):
        SolverOptions(max_sqp_iterations=0)
    with pytest.raises(ValueError, match="time_limit"):
        SolverOptions(time_limit=-1.0)
    with pytest.raises(ValueError, match="armijo"):
        SolverOptions(armijo=float("nan"))


# ---------------------------------------------------------------------------------------------- policies
def test_leader_is_not_rebuilt_by_float32_offsets_or_nan():
    env = formation_env.parallel_env("paper-5", max_cycles=5)
    pols = make_policies(env)
    controller = pols["leader"].controller
    obs, _ = env.reset(seed=0)
    pols["leader"](obs["leader"])
    assert pols["leader"].controller is controller  # float32 chi_hat_LF in the observation: same problem
    assert pols["leader"].last_stats["status"] == "ok"
    bad = obs["leader"].copy()
    bad[env.observation_layout("leader").slices["chi_hat_LF2"]] = np.nan
    action = pols["leader"](bad)
    assert pols["leader"].controller is controller
    assert pols["leader"].last_stats["status"].startswith("fallback_shift (non_finite_observation: chi_hat_LF2")
    assert pols["leader"].last_stats["fallbacks"] == 1 and np.all(np.isfinite(action))


def test_nan_visibility_is_a_fallback_not_invisible():
    env = formation_env.parallel_env("paper-2", max_cycles=5)
    pols = make_policies(env)
    obs, _ = env.reset(seed=0)
    bad = obs["follower_1"].copy()
    bad[env.observation_layout("follower_1").slices["visible_L"]] = np.nan
    pols["follower_1"](bad)
    assert pols["follower_1"].last_stats["status"].startswith("fallback_hover (non_finite_observation: visible_L")


def test_nan_during_dead_reckoning_does_not_poison_memory():
    env = formation_env.parallel_env("paper-2", max_cycles=10)
    pols = make_policies(env, options=LADDER)
    pol, lay = pols["follower_1"], env.observation_layout("follower_1")
    obs, _ = env.reset(seed=0)
    pol(obs["follower_1"])  # leader seen
    blind = obs["follower_1"].copy()
    for name in ("d_FL", "beta_FL", "visible_L"):
        blind[lay.slices[name]] = 0.0
    pol(blind)  # dead reckoning (eq. 18)
    poisoned = blind.copy()
    poisoned[lay.slices["v"]] = np.nan
    pol(poisoned)
    assert pol.last_stats["fallback"]
    assert np.all(np.isfinite(pol._chi))
    pol(blind)  # the next clean observation is solved on again
    assert pol.last_stats["status"] == "ok"


# ---------------------------------------------------------------------------------------------- fidelity
def test_nmpc_stage_cost_equals_env_stage_cost():
    """One stage cost: the CasADi residuals of eqs. 12 / 17 against the env's numba ``stage_costs`` on random
    states and inputs (followers visible, inside v_max: the env's extra penalties are zero)."""
    rng = np.random.default_rng(7)
    weights = CostWeights(q_F=(3.0, 5.0, 7.0), q_V=(2.0, 4.0, 6.0), q_R=(0.1, 0.2, 0.3, 0.4), q_A=1000.0)
    m = 3
    lead = leader_spec(PARAMS, m, weights)
    fol = follower_spec(PARAMS, weights)
    scale = input_scale(PARAMS)
    hover = np.array([PARAMS.hover_thrust, 0.0, 0.0, 0.0])
    for _ in range(20):
        states = np.zeros((m + 1, 13))
        for i in range(m + 1):
            q = rng.normal(size=4)
            states[i, 6:10] = q / np.linalg.norm(q)
            v = rng.normal(size=3)
            states[i, 3:6] = v / np.linalg.norm(v) * rng.uniform(0, 0.99 * PARAMS.v_max)
            states[i, 10:13] = rng.normal(size=3)
        u = hover + rng.normal(size=(m + 1, 4)) * scale * 0.3
        v_hat = rng.normal(size=3) * 0.05
        chi_hat_FL = rng.normal(size=(m, 3))
        chi_FL, chi_LF = rng.normal(size=(m, 3)), rng.normal(size=(m, 3))
        cost = np.zeros(m + 1)
        info = [np.zeros(m + 1) for _ in range(4)]
        stage_costs(states, u, np.tile(hover, (m + 1, 1)), np.tile(scale, (m + 1, 1)), np.full(m + 1, PARAMS.v_max),
                    v_hat, chi_hat_FL, chi_LF, chi_FL, np.ones(m, dtype=np.bool_), np.ones(m + 1, dtype=np.bool_),
                    weights.packed(), cost, *info)
        z_lead = np.concatenate([states[0], (-chi_hat_FL - chi_LF).ravel()])  # chi_hat_LF = -chi_hat_FL
        p_lead = np.concatenate([np.ones(m), np.full(m, PARAMS.v_max), -chi_hat_FL.ravel()])
        r = np.asarray(lead.residual(z_lead, u[0], p_lead, v_hat)).ravel()
        assert r @ r == pytest.approx(cost[0], rel=1e-10, abs=1e-12)
        for i in range(m):
            z_f = np.concatenate([states[i + 1], chi_hat_FL[i] - chi_FL[i]])
            r = np.asarray(fol.residual(z_f, u[i + 1], np.concatenate([rng.normal(size=3), v_hat, chi_hat_FL[i]]),
                                        ca.DM.zeros(0, 1))).ravel()
            assert r @ r == pytest.approx(cost[i + 1], rel=1e-10, abs=1e-12)


def test_connectivity_constraint_is_soft_and_on_by_default():
    from baselines.nmpc.weights import CONNECTIVITY_MARGIN, CONNECTIVITY_WEIGHT, connectivity_residual

    chi = ca.SX.sym("chi", 3)
    f = ca.Function("c", [chi], [connectivity_residual(chi, 1.4)])
    assert float(f([0.0, 1.2, 0.0])) == 0.0  # inside the bound: no cost, no gradient
    assert float(f([0.0, 1.5, 0.1])) == pytest.approx(np.sqrt(CONNECTIVITY_WEIGHT) * (np.hypot(1.5, 0.1) - 1.4))
    env = formation_env.parallel_env("paper-2", max_cycles=5)
    pols = make_policies(env)
    radius = env.unwrapped.scenario.sensing_radius - CONNECTIVITY_MARGIN
    assert pols["follower_1"].controller.connectivity_radius == pytest.approx(radius)
    assert pols["leader"].controller.connectivity_radius == pytest.approx(radius)
    assert make_policies(env, connectivity_margin=None)["leader"].controller.connectivity_radius is None
    with pytest.raises(ValueError, match="connectivity_margin"):
        make_policies(env, connectivity_margin=2.0)


def test_leader_connectivity_row_costs_each_follower_beyond_the_bound():
    from baselines.nmpc.weights import CONNECTIVITY_WEIGHT

    m = 3
    spec = leader_spec(PARAMS, m, CostWeights(), connectivity_radius=1.4)
    chi_hat = np.array([[0.0, 1.0, 0.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0]])
    chi = chi_hat.copy()
    chi[0, 1] = 1.6  # 0.2 m beyond the bound
    chi[2, 0] = 1.5  # 0.1 m beyond, but not visible: ignored
    z = np.concatenate([hover_state(), (chi_hat - chi).ravel()])
    p = np.concatenate([[1.0, 1.0, 0.0], np.full(m, PARAMS.v_max), chi_hat.ravel()])
    u = np.array([PARAMS.hover_thrust, 0.0, 0.0, 0.0])
    r = np.asarray(spec.residual(z, u, p, np.zeros(3))).ravel()
    assert r[-1] == pytest.approx(np.sqrt(CONNECTIVITY_WEIGHT) * 0.2, rel=1e-4)
    r_inside = np.asarray(spec.residual(np.concatenate([hover_state(), np.zeros(3 * m)]), u, p, np.zeros(3))).ravel()
    assert r_inside[-1] == 0.0
