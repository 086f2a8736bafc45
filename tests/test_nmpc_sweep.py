"""The region-of-attraction sweep (``formation-env bench nmpc --sweep``, issue 7 section 2): its attitude helpers,
its case grid, a tiny closed-loop run and the CLI flag. No assertion here that the fast solver succeeds on a
perturbed start: this tests the harness, and that a failure is reported as a failure."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

import formation_env
from formation_env.dynamics import rotation_matrix
from formation_env.scenarios import make_scenario

sweep = pytest.importorskip("baselines.nmpc.sweep")  # needs casadi only when flying; the module imports without


def _rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


@pytest.mark.parametrize("ypr", [(0, 0, 0), (90, 0, 0), (30, -20, 10), (-135, 25, -30), (180, 0, 0), (10, 80, 45)])
def test_quat_from_ypr_matches_rotation_matrix(ypr):
    yaw, pitch, roll = ypr
    q = sweep.quat_from_ypr(yaw, pitch, roll)
    assert q.shape == (4,) and abs(np.linalg.norm(q) - 1) < 1e-12
    expected = _rz(math.radians(yaw)) @ _ry(math.radians(pitch)) @ _rx(math.radians(roll))
    np.testing.assert_allclose(rotation_matrix(q), expected, atol=1e-12)
    back = sweep.yaw_pitch_roll_deg(q)  # round trip (angles may differ by 360 deg)
    np.testing.assert_allclose(rotation_matrix(sweep.quat_from_ypr(*back)), expected, atol=1e-9)


def test_scalar_last_convention():
    """A pure yaw of 90 deg is (0, 0, sin 45, cos 45) scalar last and maps body x to inertial y."""
    q = sweep.quat_from_ypr(90)
    np.testing.assert_allclose(q, [0, 0, math.sqrt(0.5), math.sqrt(0.5)], atol=1e-12)
    np.testing.assert_allclose(rotation_matrix(q) @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    composed = sweep.quat_multiply(sweep.quat_from_ypr(30), sweep.quat_from_ypr(0, 0, 20))
    np.testing.assert_allclose(rotation_matrix(composed), rotation_matrix(sweep.quat_from_ypr(30, 0, 20)), atol=1e-12)


def test_tilt_deg():
    states = np.zeros((3, 13))
    states[0, 6:10] = sweep.quat_from_ypr(70, 0, 0)  # yaw only: no tilt
    states[1, 6:10] = sweep.quat_from_ypr(0, 0, 25)
    states[2, 6:10] = sweep.quat_from_ypr(40, 30, 0)
    np.testing.assert_allclose(sweep.tilt_deg(states), [0, 25, 30], atol=1e-9)


def _nominal(name):
    env = formation_env.parallel_env(name)
    env.reset(seed=0)
    return env.unwrapped.true_states(), make_scenario(name)


@pytest.mark.parametrize("name", ["paper-2", "paper-5"])
def test_grid_builds_valid_perturbed_states(name):
    nominal, scenario = _nominal(name)
    cases = [c for c in sweep.full_cases() if c.scenario == name]
    assert len({c.name for c in cases}) == len(cases) >= 25
    env = formation_env.parallel_env(name)
    for case in cases:
        states = case.initial_states(nominal, scenario)
        assert states.shape == nominal.shape
        np.testing.assert_allclose(np.linalg.norm(states[:, 6:10], axis=1), 1.0, atol=1e-12)
        touched = {p.agent for p in case.perturbations}
        for agent in set(range(len(states))) - touched:
            np.testing.assert_array_equal(states[agent], nominal[agent])
        env.reset(seed=0, options={"initial_states": states})  # the env accepts every start
        np.testing.assert_allclose(env.unwrapped.true_states(), states, atol=1e-12)


def test_grid_perturbations_are_the_requested_ones():
    nominal, scenario = _nominal("paper-2")
    cases = {c.name: c for c in sweep.full_cases(("paper-2",))}
    for angle in (45, 90, 135, 180):
        q = cases[f"F1 yaw {angle}"].initial_states(nominal, scenario)[1, 6:10]
        yaw, pitch, roll = sweep.yaw_pitch_roll_deg(q)
        assert abs(abs(yaw) - angle) < 1e-9 if angle == 180 else abs(yaw - angle) < 1e-9
        assert abs(pitch) < 1e-9 and abs(roll) < 1e-9
    for angle in (10, 20, 30):
        states = cases[f"F1 roll {angle}"].initial_states(nominal, scenario)
        assert sweep.tilt_deg(states)[1] == pytest.approx(angle)
        assert sweep.yaw_pitch_roll_deg(states[1, 6:10])[2] == pytest.approx(angle)
    assert sweep.yaw_pitch_roll_deg(cases["L yaw 60"].initial_states(nominal, scenario)[0, 6:10])[0] == \
        pytest.approx(60)
    states = cases["F1 vel -z 0.5"].initial_states(nominal, scenario)
    np.testing.assert_allclose(states[1, 3:6], [0, 0, -0.5])
    combined = cases["L yaw 60, F1 -30, F2 +45"].initial_states(nominal, scenario)
    yaws = [sweep.yaw_pitch_roll_deg(combined[i, 6:10])[0] for i in range(3)]
    np.testing.assert_allclose(yaws, [60, -30, 45], atol=1e-9)
    r = scenario.sensing_radius
    slot = nominal[0, 0:3] - scenario.chi_hat_FL_array[0]
    for direction in ("in+x", "in+z", "in-z", "+x"):
        states = cases[f"F1 disp 0.8r {direction}"].initial_states(nominal, scenario)
        assert np.linalg.norm(states[1, 0:3] - slot) == pytest.approx(0.8 * r)
        geometry = sweep.start_geometry(states, scenario)
        assert geometry["inside_r"] == direction.startswith("in"), direction  # "+x" leaves r: flagged
        assert geometry["min_pair"] > scenario.collision_distance


def test_quick_cases_are_the_issue_starts():
    names = [c.name for c in sweep.quick_cases()]
    assert names == ["F1 yaw 20", "L yaw 40", "L yaw 60, F1 -30, F2 +45", "L roll 10", "F1 roll 10", "L vel +x 0.5"]
    assert {c.scenario for c in sweep.quick_cases()} == {"paper-2"}


def test_bad_perturbation_rejected():
    with pytest.raises(ValueError, match="direction"):
        sweep.AgentPerturbation(1, displacement_r=0.5, direction="sideways")
    with pytest.raises(ValueError, match="slot"):
        sweep.AgentPerturbation(0, displacement_r=0.5)
    nominal, scenario = _nominal("paper-2")
    case = sweep.SweepCase("F3 on paper-2", "paper-2", "x", (sweep.AgentPerturbation(3, yaw_deg=10),))
    with pytest.raises(ValueError, match="agent 3"):
        case.initial_states(nominal, scenario)


@pytest.fixture(scope="module")
def tiny_report(tmp_path_factory):
    pytest.importorskip("casadi")
    nominal_case = sweep.SweepCase("nominal", "paper-2", "nominal", ())
    # a start that is already over (e.g. F1 upside down) is rejected by reset: F1 is thrown at the leader instead,
    # fast enough to reach it in the first step (the sweep's starts are env.reset(seed=0)'s, perturbed)
    start = formation_env.parallel_env("paper-2")
    start.reset(seed=0)
    states = start.true_states()
    at_leader = tuple(float(v) for v in (states[0, 0:3] - states[1, 0:3]) / start.scenario.delta)
    flipping = sweep.SweepCase("F1 thrown at the leader", "paper-2", "test",
                               (sweep.AgentPerturbation(1, velocity=at_leader),))
    path = tmp_path_factory.mktemp("sweep") / "sweep.csv"
    report = sweep.run_sweep([nominal_case, flipping], ("fast",), max_time=1.0, csv_path=path)
    return report, path


def test_tiny_sweep_fields_and_table(tiny_report):
    report, path = tiny_report
    assert [(r.case, r.solver) for r in report.results] == [("nominal", "fast"), ("F1 thrown at the leader", "fast")]
    nominal = report.results[0]
    assert nominal.termination == "none" and nominal.steps == 20 and nominal.t_end == pytest.approx(1.0)
    assert not nominal.early_stopped  # min_time 8 s > 1 s
    assert nominal.success == math.isfinite(nominal.time_to_formation)
    for r in report.results:
        assert 0 < r.follower_p50_ms <= r.follower_p99_ms <= r.follower_max_ms
        assert 0 < r.leader_p50_ms <= r.leader_p99_ms <= r.leader_max_ms
        assert r.leader_times_ms.size == r.steps and r.follower_times_ms.size == 2 * r.steps
        assert r.not_ok_steps >= 0 and r.fallbacks >= 0 and r.max_tilt_deg >= 0
    rows = list(csv.DictReader(open(path)))
    assert [row["case"] for row in rows] == ["nominal", "F1 thrown at the leader"]
    assert set(rows[0]) == set(sweep.CSV_FIELDS)
    text = sweep.format_report(report)
    assert "early stop" in text and "F1 thrown at the leader" in text and "p50/p99/max" in text
    assert "fast  : succeeds on" in text


def test_terminated_case_is_a_failure(tiny_report):
    report, _ = tiny_report
    flipped = report.results[1]
    assert flipped.termination == "collision" and flipped.steps <= 2  # it reaches the leader in the first step
    assert not flipped.success and flipped.time_to_formation == math.inf
    assert "NO collision" in sweep.format_report(report)


def test_aggregate_counts_fast_against_ipopt():
    def result(case, solver, success):
        return sweep.CaseResult("paper-2", case, "f", solver, success, "none" if success else "flipped", 1.0, False,
                                0.5 if success else math.inf, 1.0, 3.0, 20, 0, 0, "", *([0.5] * 6), 1, "", True,
                                1.0, np.full(20, 0.5), np.full(40, 0.5))

    results = [result("a", "fast", True), result("a", "ipopt", True), result("b", "fast", False),
               result("b", "ipopt", True), result("c", "fast", True), result("c", "ipopt", False)]
    report = sweep.SweepReport(results, ("fast", "ipopt"), 1.0, None, {"fast": 0, "ipopt": 0},
                               {"fast": 1, "ipopt": 1})
    text = "\n".join(sweep.aggregate_lines(report))
    assert "fast succeeds on 1 of the 2 cases where IPOPT does; and on 1 where IPOPT does not" in text
    assert "fast fails where IPOPT succeeds: paper-2 b" in text


def test_extra_stats_keys_summarised():
    stats = [{"status": "ok", "solve_time": 1e-3, "rung": "rti"}, {"status": "ok", "rung": "sqp", "kkt": 1e-3},
             {"status": "ok", "rung": "rti", "kkt": 2e-2}]
    text = sweep._extra_summary(stats)
    assert "rung rti:2/sqp:1" in text and "kkt max 0.02" in text


def test_cli_sweep_flag_in_help():
    from click.testing import CliRunner

    from baselines.cli import main

    out = CliRunner().invoke(main, ["bench", "nmpc", "--sweep", "--help"])
    assert out.exit_code == 0, out.output
    for flag in ("--sweep", "--solvers", "--quick", "--csv", "--no-early-stop", "--scenario"):
        assert flag in out.output


def test_cli_rejects_unknown_solver():
    pytest.importorskip("casadi")
    from click.testing import CliRunner

    from baselines.cli import main

    out = CliRunner().invoke(main, ["bench", "nmpc", "--sweep", "--solvers", "acados"])
    assert out.exit_code != 0 and "acados" in out.output


def test_early_stop_only_when_held_in_formation():
    pytest.importorskip("casadi")
    from baselines.nmpc import make_policies

    env = formation_env.parallel_env("paper-2", max_cycles=200)
    policies = make_policies(env, solver="fast")
    env.reset(seed=0)
    nominal = env.unwrapped.true_states()
    case = sweep.SweepCase("nominal", "paper-2", "nominal", ())
    rule = sweep.EarlyStop(hold=0.5, min_time=1.0, max_tilt_deg=10.0)
    stopped = sweep.fly_case(case, "fast", env, policies, nominal, max_time=6.0, early_stop=rule)
    assert stopped.early_stopped and 1.0 <= stopped.t_end < 6.0
    assert stopped.success and stopped.final_max_error_cm < 5.0 and stopped.time_to_formation <= stopped.t_end - 0.5
    full = sweep.fly_case(case, "fast", env, policies, nominal, max_time=6.0, early_stop=None)
    assert not full.early_stopped and full.t_end == pytest.approx(6.0) and full.steps == 120


def test_cli_tiny_sweep_runs():
    pytest.importorskip("casadi")
    from click.testing import CliRunner

    from baselines.cli import main

    out = CliRunner().invoke(main, ["bench", "nmpc", "--sweep", "--quick", "--solvers", "fast", "--case", "F1 yaw 20",
                                    "--max-time", "0.5"])
    assert out.exit_code == 0, out.output
    assert "F1 yaw 20" in out.output and "fast  : succeeds on" in out.output and "early stop" in out.output


@pytest.mark.parametrize("m", [1, 10, 20, 50])
def test_scaling_ring_starts_are_valid(m):
    bench = pytest.importorskip("baselines.nmpc.bench")
    scenario = bench.ring_scenario(m)
    env = formation_env.parallel_env(scenario)
    env.reset(seed=0)  # DisplacedStart's rejection sampling finds a start (it raises otherwise)
    states = env.unwrapped.true_states()
    geometry = sweep.start_geometry(states, scenario)
    assert geometry["inside_r"] and geometry["min_pair"] >= 0.5


def test_scaling_reports_a_failed_m(monkeypatch):
    bench = pytest.importorskip("baselines.nmpc.bench")

    def fail(m, *args):
        raise RuntimeError(f"compiling leader for M={m} failed")

    monkeypatch.setattr(bench, "_scaling_episode", fail)
    lines = bench._scaling_lines((20, 50), 10, 0, {}, {}, None)
    assert sum("FAILED" in line for line in lines) == 2
    assert any(line.strip().startswith("50") and "M=50 failed" in line for line in lines)


def test_interrupted_sweep_reports_partial(monkeypatch, tmp_path):
    pytest.importorskip("casadi")
    real = sweep.fly_case
    calls = []

    def fly_then_interrupt(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(sweep, "fly_case", fly_then_interrupt)
    cases = [sweep.SweepCase(f"c{i}", "paper-2", "x", ()) for i in range(3)]
    path = tmp_path / "partial.csv"
    report = sweep.run_sweep(cases, ("fast",), max_time=0.2, csv_path=path)
    assert report.interrupted and report.planned == 3 and [r.case for r in report.results] == ["c0"]
    assert sweep.format_report(report).startswith("INTERRUPTED: only 1 of 3")
    assert [row["case"] for row in csv.DictReader(open(path))] == ["c0"]


def test_sweep_seed_sets_the_nominal_start_and_the_episodes(monkeypatch):
    pytest.importorskip("casadi")
    seen = []

    def record(case, solver, env, policies, nominal, max_time, early_stop, seed):
        seen.append((nominal.copy(), seed))
        raise KeyboardInterrupt  # enough: the sweep reports itself partial

    monkeypatch.setattr(sweep, "fly_case", record)
    case = sweep.SweepCase("nominal", "paper-2", "nominal", ())
    for seed in (0, 7):
        assert sweep.run_sweep([case], ("fast",), max_time=0.2, seed=seed).interrupted
    (start0, s0), (start7, s7) = seen
    assert (s0, s7) == (0, 7)
    env = formation_env.parallel_env("paper-2")
    env.reset(seed=7)
    np.testing.assert_array_equal(start7, env.true_states())
    assert not np.array_equal(start0, start7)  # another displaced start of the followers
