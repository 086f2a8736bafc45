"""``baselines.evaluate``: same seeds for every controller, the table (md + csv), the plots, the CLI, errors."""

from __future__ import annotations

import csv

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from baselines import evaluate as ev  # noqa: E402
from baselines.ppo.train import TrainConfig, train  # noqa: E402


@pytest.fixture(scope="module")
def tiny_policy(tmp_path_factory):
    out = tmp_path_factory.mktemp("evalrun")
    cfg = TrainConfig(timesteps=1024, n_envs=1, n_steps=256, batch_size=256, n_epochs=1, max_cycles=50,
                      checkpoint_every=10_000, eval_every=10_000)
    return train(cfg, out, progress_bar=False, log=lambda *_: None)


def test_evaluate_two_short_episodes_writes_table_and_plots(tmp_path, tiny_policy):
    out = tmp_path / "eval"
    result = ev.evaluate(f"pd,ppo:{tiny_policy},hover", scenario="paper-2", episodes=2, seed=3, out=out,
                         max_cycles=40, leaders="pd", log=None)
    for name in ("table.md", "table.csv", "episodes.csv", "trajectories.png", "formation_error.png"):
        assert (out / name).exists() and (out / name).stat().st_size > 0, name
    labels = [r["controller"] for r in result.rows]
    assert labels == ["pd", f"ppo:{tiny_policy.parent.name}/{tiny_policy.name}", "hover"]
    md = (out / "table.md").read_text()
    assert "| controller | leader |" in md and "final RMS error [cm]" in md and "seeds 3..4" in md
    with (out / "table.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 3 and rows[0]["leader"] == "pd" and float(rows[0]["episodes"]) == 2
    with (out / "episodes.csv").open() as fh:
        episodes = list(csv.DictReader(fh))
    assert [int(e["seed"]) for e in episodes] == [3, 4] * 3
    # every controller starts from the same initial conditions
    starts = [[t.positions[0] for t in trajs] for trajs in result.trajectories.values()]
    for other in starts[1:]:
        np.testing.assert_array_equal(np.stack(other), np.stack(starts[0]))
    pd_row = result.rows[0]
    assert pd_row["crashes"] == 0 and pd_row["connected_pct"] == 100.0
    assert pd_row["follower_compute_ms"] > 0 and np.isfinite(pd_row["final_rms_cm"])


def test_episode_metrics_definitions():
    import formation_env
    from baselines.pd import make_pd_policies
    from baselines.rollout import run_episode

    env = formation_env.parallel_env("paper-2", max_cycles=200)
    traj = run_episode(env, make_pd_policies(env), seed=0)
    m = ev.episode_metrics(traj, env, 0)
    assert m.steps == 200 and not m.crashed
    # final RMS over the last quarter (50 steps + the boundary sample)
    keep = traj.t >= traj.t[-1] - 0.25 * 200 * 0.05
    assert m.final_rms == pytest.approx(np.sqrt(np.mean(traj.formation_error[keep] ** 2)))
    inside = (traj.formation_error < 0.05).all(axis=1)
    assert m.reached == bool(inside[-1])
    if m.reached:
        k = int(round(m.time_to_formation / 0.05))
        assert inside[k:].all() and (k == 0 or not inside[k - 1])
    assert 0 <= m.speed_violations <= 1 and m.effort >= 0


def test_controller_parsing_and_errors(monkeypatch):
    specs = ev.parse_controllers("nmpc, ppo:runs/x ,pd,ppo")
    assert [(s.kind, s.path) for s in specs] == [("nmpc", None), ("ppo", "runs/x"), ("pd", None), ("ppo", None)]
    assert [s.label for s in specs] == ["nmpc", "ppo:runs/x", "pd", "ppo"]
    with pytest.raises(ValueError, match="unknown controller"):
        ev.parse_controllers("lqr")
    with pytest.raises(ValueError, match="takes no path"):
        ev.parse_controllers("pd:foo")
    with pytest.raises(ValueError, match="unknown leader"):
        ev.evaluate("pd", episodes=1, max_cycles=5, leaders="lqr", out=None, log=None)
    with pytest.raises(FileNotFoundError):
        ev.evaluate("ppo:/nonexistent/policy.zip", episodes=1, max_cycles=5, leaders="pd", out=None, log=None)
    monkeypatch.setattr(ev, "nmpc_available", lambda: False)
    monkeypatch.setitem(__import__("sys").modules, "baselines.nmpc", None)
    with pytest.raises(RuntimeError, match="nmpc"):
        ev.evaluate("nmpc,pd", episodes=1, max_cycles=5, leaders="pd", out=None, log=None)
    # without the NMPC the default leader is pd only
    res = ev.evaluate("pd", episodes=1, max_cycles=5, out=None, log=None)
    assert [r["leader"] for r in res.rows] == ["pd"]


def test_evaluate_command_cli(tmp_path, tiny_policy):
    from click.testing import CliRunner

    from baselines.ppo.commands import evaluate_command

    out = tmp_path / "cli"
    res = CliRunner().invoke(evaluate_command, ["--controllers", f"pd,ppo:{tiny_policy}", "--episodes", "2",
                                                "--max-cycles", "30", "--leaders", "pd", "--out", str(out),
                                                "--no-progress"])
    assert res.exit_code == 0, res.output
    assert "| controller |" in res.output and (out / "table.csv").exists()
    bad = CliRunner().invoke(evaluate_command, ["--controllers", "lqr", "--out", str(out), "--no-progress"])
    assert bad.exit_code != 0 and "unknown controller" in bad.output


@pytest.mark.slow
def test_evaluate_nmpc_short_episode(tmp_path):
    if not ev.nmpc_available():
        pytest.skip("baselines.nmpc.make_policies not available")
    res = ev.evaluate("nmpc,ppo,pd", episodes=1, max_cycles=40, leaders="nmpc,pd", out=tmp_path, log=None)
    assert {(r["controller"], r["leader"]) for r in res.rows} >= {("nmpc", "nmpc"), ("ppo", "pd")}
    nmpc_row = next(r for r in res.rows if r["controller"] == "nmpc")
    assert nmpc_row["follower_compute_ms"] > 0


def test_unwritable_out_fails_before_flying_with_a_clear_error(tmp_path, monkeypatch):
    from click.testing import CliRunner

    from baselines.ppo.commands import evaluate_command

    blocker = tmp_path / "a_file"
    blocker.write_text("")
    from baselines import cells

    flown = []
    real = cells.fly_task
    monkeypatch.setattr(cells, "fly_task", lambda *a, **k: flown.append(1) or real(*a, **k))
    with pytest.raises(OSError, match="output folder .* is not writable"):
        ev.evaluate("pd", episodes=2, max_cycles=5, leaders="pd", out=blocker / "results", log=None)
    assert flown == []  # not a single episode flown
    res = CliRunner().invoke(evaluate_command, ["--controllers", "pd", "--leaders", "pd", "--episodes", "1",
                                                "--max-cycles", "5", "--out", str(blocker / "r"), "--no-progress"])
    assert res.exit_code == 1 and "Error: output folder" in res.output and "not writable" in res.output
    assert "Traceback" not in res.output and flown == []


def test_a_failed_write_keeps_the_table(tmp_path, monkeypatch):
    lines = []

    def full_disk(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(ev, "write_outputs", full_disk)
    with pytest.raises(OSError, match="could not write the evaluation results.*No space left"):
        ev.evaluate("pd", episodes=1, max_cycles=5, leaders="pd", out=tmp_path / "r", log=lines.append)
    assert any(line.startswith("| controller | leader |") for line in lines)  # the results are printed


def test_peak_follower_speed_is_measured(tmp_path):
    res = ev.evaluate("pd,hover", episodes=2, max_cycles=40, leaders="pd", out=tmp_path, plots=False, log=None)
    for row, trajs in zip(res.rows, res.trajectories.values()):
        assert row["peak_speed"] == max(float(t.speed[:, 1:].max()) for t in trajs)
    assert res.rows[0]["peak_speed"] > 0.02 and res.rows[1]["peak_speed"] == 0.0  # pd moves, hover stays at rest
    for metrics, trajs in zip(res.episodes.values(), res.trajectories.values()):
        assert [m.peak_speed for m in metrics] == [float(t.speed[:, 1:].max()) for t in trajs]
        for m, t in zip(metrics, trajs):
            k = int(round(m.peak_speed_time / 0.05))
            assert t.speed[k, 1:].max() == m.peak_speed
    md = (tmp_path / "table.md").read_text()
    assert "peak follower speed [m/s]" in md and f"{res.rows[0]['peak_speed']:.3f}" in md


def test_evaluate_without_matplotlib_writes_the_tables_and_warns(tmp_path, monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_matplotlib(name, *args, **kwargs):
        if name == "matplotlib" or name.startswith("matplotlib."):
            raise ModuleNotFoundError("No module named 'matplotlib'", name="matplotlib")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_matplotlib)
    lines = []
    res = ev.evaluate("pd", episodes=1, max_cycles=20, leaders="pd", out=tmp_path, log=lines.append)
    assert set(res.files) == {"table_md", "table_csv", "episodes_csv"}
    assert any("WARNING: no plots written, matplotlib does not import" in line for line in lines)
    assert "No plots: matplotlib does not import" in (tmp_path / "table.md").read_text()


def test_tables_carry_intervals_the_rule_and_the_interval_settings(tmp_path):
    res = ev.evaluate("pd,hover", episodes=3, max_cycles=140, leaders="pd", out=tmp_path, plots=False, log=None)
    row = res.rows[0]
    for name in ev.INTERVAL_FIGURES:
        assert name + "_lo" in row and name + "_hi" in row, name
    assert row["reached_pct_lo"] <= row["reached_pct"] <= row["reached_pct_hi"]
    assert row["final_rms_cm_lo"] <= row["final_rms_cm"] <= row["final_rms_cm_hi"]
    assert row["ci_resamples"] == 5000 and row["ci_rates"] == "wilson"
    md = (tmp_path / "table.md").read_text()
    assert f"{row['final_rms_cm']:.2f} [{row['final_rms_cm_lo']:.2f}, {row['final_rms_cm_hi']:.2f}]" in md
    assert "for at least the last 5 s" in md and "5000 resamples" in md
    with (tmp_path / "table.csv").open() as fh:
        header = next(csv.reader(fh))
    assert header.index("reached_pct_lo") == header.index("reached_pct") + 1
    # the same inputs give the same intervals
    again = ev.evaluate("pd,hover", episodes=3, max_cycles=140, leaders="pd", out=None, plots=False, log=None)
    assert again.rows[0]["final_rms_cm_lo"] == row["final_rms_cm_lo"]


def test_a_late_crossing_is_reached_and_lost_not_reached():
    from baselines.rollout import Trajectory

    t = np.arange(0, 20.05, 0.05)
    error = np.full((len(t), 2), 0.2)
    error[t >= 19.0] = 0.01  # first inside the band 1 s before the end
    traj = Trajectory(agents=["leader", "follower_1", "follower_2"], t=t, positions=np.zeros((len(t), 3, 3)),
                      slots=np.zeros((len(t), 2, 3)), formation_error=error, bearing_error=error,
                      leader_error=error[:, 0], velocity_error=np.zeros((len(t), 3)), speed=np.zeros((len(t), 3)),
                      connected=np.ones((len(t), 2), bool), rewards=np.zeros((len(t) - 1, 3)),
                      compute_time=np.zeros((len(t) - 1, 3)), actions=np.zeros((len(t) - 1, 3, 4), np.float32))
    assert traj.time_to_formation() == pytest.approx(19.0) and traj.outcome() == "lost"
    error[t >= 14.0] = 0.01
    assert traj.outcome() == "held"  # 6 s in the band at the end
    error[:] = 0.2
    assert traj.outcome() == "never"
