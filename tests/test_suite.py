"""``baselines.suite``: ``formation-env evaluate --suite robustness``: its files, its rows, its conditions."""

from __future__ import annotations

import contextlib
import csv
import re

import numpy as np
import pytest
from click.testing import CliRunner

import formation_env
from baselines import controllers
from baselines import suite as su
from baselines.cli import main as cli_main
from baselines.evaluate import summarise


def _rows(path):
    with path.open() as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def tiny_suite(tmp_path_factory):
    """Two episodes of 40 steps, two cheap conditions, the pd and hover followers with the PD leader."""
    out = tmp_path_factory.mktemp("suite")
    result = su.run_suite(controllers="pd,hover", conditions="nominal,loss", episodes=2, seed=5, max_cycles=40,
                          leaders="pd", out=out, log=None)
    return out, result


def test_two_episode_suite_writes_its_files_with_a_row_per_condition_and_controller(tiny_suite):
    out, result = tiny_suite
    for name in ("suite.md", "suite.csv", "suite_episodes.csv", "suite_heatmap.png"):
        assert (out / name).stat().st_size > 0, name
    assert (out / "suite_heatmap.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = _rows(out / "suite.csv")
    assert [(r["condition"], r["controller"], r["leader"]) for r in rows] == [
        ("nominal", "pd", "pd"), ("nominal", "hover", "pd"), ("loss", "pd", "pd"), ("loss", "hover", "pd")]
    for column in ("reached_pct", "time_to_formation_s", "final_rms_cm", "crashes", "connected_pct",
                   "speed_violation_pct", "follower_compute_ms", "leader_compute_ms"):
        assert column in rows[0], column
    # the csv holds the summarise figures of the episodes flown
    for row, metrics in zip(rows, result.episodes.values()):
        expected = summarise(metrics)
        assert int(row["episodes"]) == 2 and float(row["final_rms_cm"]) == pytest.approx(expected["final_rms_cm"])
        assert float(row["reached_pct"]) == expected["reached_pct"]
    episodes = _rows(out / "suite_episodes.csv")
    assert [int(e["seed"]) for e in episodes] == [5, 6] * 4  # the same seeds everywhere
    # pd flies to its slots, hover does not move its followers
    assert float(rows[0]["final_rms_cm"]) < float(rows[1]["final_rms_cm"])
    assert float(rows[0]["follower_compute_ms"]) > 0
    # the condition changed what the followers saw: 30 % broadcast loss, another flight than nominal
    nominal, loss = result.episodes[("nominal", "pd", "pd")], result.episodes[("loss", "pd", "pd")]
    assert [m.mean_error for m in nominal] != [m.mean_error for m in loss]
    md = (out / "suite.md").read_text()
    assert "seeds 5..6" in md and "40 steps (2 s)" in md and "Command: `formation-env evaluate --suite robustness" in md
    assert "| loss | `message_loss=0.3` |" in md and "`ground=True`" in md
    assert "| nominal | pd | pd | 2 |" in md and "| loss | hover | pd | 2 |" in md
    assert "Quick size" not in md and "Skipped" not in md


def test_every_condition_sets_the_ground_and_the_env_accepts_it():
    names = su.condition_names()
    for required in ("nominal", "noise", "loss", "delay", "mass", "wind", "random-start", "failure", "motor-lag",
                     "random-path"):
        assert required in names, required
    by_name = {c.name: c for c in su.ROBUSTNESS_CONDITIONS}
    assert by_name["loss"].options == {"message_loss": 0.3} and by_name["delay"].options == {"message_delay": 5}
    assert by_name["mass"].options == {"mass_scale": 1.2} and by_name["failure"].options["failure_follower"] == 1
    for condition in su.ROBUSTNESS_CONDITIONS:
        assert condition.env_options["ground"] is True, condition.name
        assert condition.summary and condition.rationale, condition.name
        env = formation_env.parallel_env("paper-2", **condition.env_options)  # every option exists and is valid
        for key, value in condition.options.items():
            got = getattr(env.config, key)
            assert (tuple(got) if isinstance(value, tuple) else got) == value, (condition.name, key)


def test_condition_validation_errors(monkeypatch):
    with pytest.raises(ValueError, match=r"unknown condition\(s\) \['windy'\] in suite 'robustness'; valid: nominal, "
                                         r"noise, loss"):
        su.select_conditions("nominal,windy")
    with pytest.raises(ValueError, match=r"\['loss'\] named more than once"):
        su.select_conditions("loss,nominal,loss")
    with pytest.raises(ValueError, match="no conditions given; valid: nominal"):
        su.select_conditions(" , ")
    with pytest.raises(ValueError, match="unknown suite 'fast'; valid: robustness"):
        su.select_conditions(None, suite="fast")
    assert [c.name for c in su.select_conditions(["wind", "nominal"])] == ["wind", "nominal"]
    odd = su.Condition("odd", {"not_an_env_option": 1.0})
    monkeypatch.setitem(su.SUITE_CONDITIONS, "robustness", (*su.ROBUSTNESS_CONDITIONS, odd))
    with pytest.raises(ValueError, match=r"condition 'odd' needs env option\(s\) \['not_an_env_option'\]"):
        su.select_conditions("nominal,odd")
    with pytest.raises(ValueError, match="unknown controller 'lqr'"):
        su.run_suite(controllers="lqr", conditions="nominal", out=None, log=None)
    with pytest.raises(ValueError, match="unknown leader 'ppo'"):
        su.run_suite(controllers="pd", conditions="nominal", leaders="ppo", out=None, log=None)


def test_sizes_quick_and_explicit():
    assert su.resolve_size(False, None, None) == (20, None)
    assert su.resolve_size(True, None, None) == (su.QUICK_EPISODES, su.QUICK_MAX_CYCLES)
    assert su.resolve_size(True, 5, 100) == (5, 100)
    with pytest.raises(ValueError, match="episodes must be >= 1"):
        su.resolve_size(True, 0, None)


def test_a_missing_default_controller_is_skipped_and_noted_an_explicit_one_is_an_error(tmp_path, monkeypatch):
    monkeypatch.setattr(controllers, "ROBUST_PPO_FILE", tmp_path / "paper2_follower_ppo_robust.zip")
    monkeypatch.setattr(su, "DEFAULT_CONTROLLERS", "hover,ppo-robust")
    lines: list[str] = []
    result = su.run_suite(conditions="nominal", episodes=1, max_cycles=10, leaders="pd", out=tmp_path / "r",
                          plots=False, log=lines.append)
    assert list(result.skipped) == ["ppo-robust"] and [r["controller"] for r in result.rows] == ["hover"]
    assert any(line.startswith("WARNING: skipping controller 'ppo-robust'") for line in lines)
    md = (tmp_path / "r" / "suite.md").read_text()
    assert "**Skipped controller `ppo-robust`**" in md and "formation-env train --recipe robust" in md
    with pytest.raises(RuntimeError, match="controller 'ppo-robust' cannot be built here"):
        su.run_suite(controllers="hover,ppo-robust", conditions="nominal", episodes=1, max_cycles=10,
                     leaders="pd", out=None, log=None)


def test_one_progress_bar_over_every_step_of_the_suite(monkeypatch):
    import tqdm

    bars = []

    class Recorder:
        def __init__(self, total, **kwargs):
            self.total, self.n = total, 0
            bars.append(self)

        def update(self, n=1):
            self.n += n

        @contextlib.contextmanager
        def external_write_mode(self):
            yield

        def close(self):
            pass

    monkeypatch.setattr(tqdm, "tqdm", Recorder)
    lines: list[str] = []
    su.run_suite(controllers="pd,hover", conditions="nominal,delay,noise", episodes=2, max_cycles=15, leaders="pd",
                 out=None, progress=True, log=lines.append)
    assert len(bars) == 1 and bars[0].total == 3 * 2 * 2 * 15 and bars[0].n == bars[0].total
    assert len(lines) == 3 * 2  # one line per condition and controller, written beside the bar
    assert re.fullmatch(r" *nominal \| +pd \| leader pd +\| reached +[\d.]+ % \| final RMS +[\d.]+ cm \| crashes 0",
                        lines[0]), lines[0]


def test_cli_suite_entry(tmp_path):
    runner = CliRunner()
    out = tmp_path / "cli"
    res = runner.invoke(cli_main, ["evaluate", "--suite", "robustness", "--conditions", "nominal,delay",
                                   "--controllers", "hover", "--leaders", "pd", "--episodes", "1", "--max-cycles",
                                   "10", "--out", str(out), "--no-progress", "--no-plots"])
    assert res.exit_code == 0, res.output
    assert "| nominal | hover | pd | 1 |" in res.output and "| delay | hover | pd | 1 |" in res.output
    assert len(_rows(out / "suite.csv")) == 2 and not (out / "suite_heatmap.png").exists()
    bad = runner.invoke(cli_main, ["evaluate", "--suite", "robustness", "--conditions", "windy", "--out",
                                   str(out), "--no-progress"])
    assert bad.exit_code == 1 and "unknown condition(s) ['windy']" in bad.output and "valid: nominal" in bad.output
    assert "Traceback" not in bad.output
    bad = runner.invoke(cli_main, ["evaluate", "--suite", "speed", "--no-progress"])
    assert bad.exit_code == 2 and "unknown suite 'speed'; valid: robustness" in bad.output
    bad = runner.invoke(cli_main, ["evaluate", "--quick", "--controllers", "pd", "--no-progress"])
    assert bad.exit_code == 2 and "--quick can only be used with --suite" in bad.output
    helptext = runner.invoke(cli_main, ["evaluate", "--help"])
    assert helptext.exit_code == 0 and "--suite" in helptext.output and "--conditions" in helptext.output


def test_heatmap_grid_places_every_row():
    rows = [{"condition": c, "controller": k, "leader": "nmpc", "reached_pct": float(i), "final_rms_cm": i / 10,
             "crashes": 3 - i, "episodes": 4} for i, (c, k) in enumerate([("a", "x"), ("b", "x"), ("a", "y")])]
    rows.append({**rows[0], "leader": "pd", "reached_pct": 50.0})
    ctrls, conds, grids = su.heatmap_grid(rows, "nmpc")
    assert ctrls == ["x", "y"] and conds == ["a", "b"]
    np.testing.assert_array_equal(grids["reached_pct"], [[0.0, 1.0], [2.0, np.nan]])
    np.testing.assert_array_equal(grids["final_rms_cm"], [[0.0, 0.1], [0.2, np.nan]])
    np.testing.assert_array_equal(grids["crashes"], [[3, 2], [1, np.nan]])
    np.testing.assert_array_equal(grids["episodes"], [[4, 4], [4, np.nan]])
    assert np.isnan(grids["reached_pct_lo"]).all()  # rows without intervals
    assert su.heatmap_grid(rows, "pd")[2]["reached_pct"].tolist() == [[50.0]]


def test_best_overlap_marks_the_cells_not_resolved_from_the_best():
    estimate = np.array([[90.0, 10.0], [50.0, 12.0], [85.0, 50.0]])
    lo, hi = estimate - 5, estimate + 5
    marked = su.best_overlap(lo, hi, estimate, higher_is_better=True)
    # column 0: best 90 [85, 95]; 85 [80, 90] overlaps, 50 does not; column 1: best 50, nobody overlaps
    np.testing.assert_array_equal(marked, [[True, False], [False, False], [True, True]])
    marked_low = su.best_overlap(lo, hi, estimate, higher_is_better=False)  # an error: lower is better
    np.testing.assert_array_equal(marked_low[:, 1], [True, True, False])


def test_docs_condition_table_matches_the_code():
    """The docs' condition table (generated by docs/hooks.py from this module's source) has every condition."""
    import importlib.util
    from pathlib import Path

    hooks_file = Path(__file__).resolve().parents[1] / "docs" / "hooks.py"
    spec = importlib.util.spec_from_file_location("docs_hooks", hooks_file)
    hooks = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(hooks)
    table = hooks.render("conditions")
    for c in su.ROBUSTNESS_CONDITIONS:
        assert f"| `{c.name}` | {su._format_options(c.options)} | {c.summary} | {c.rationale} |" in table, c.name


def test_condition_texts_keep_the_markdown_table_intact():
    for c in su.ROBUSTNESS_CONDITIONS:
        for text in (c.name, c.summary, c.rationale, su._format_options(c.options)):
            assert "|" not in text and "\n" not in text, (c.name, text)


def test_a_failed_follower_is_out_of_the_team_in_the_suite_figures():
    # follower 1 stops at 10 s; the PD team (PD leader) holds the formation without it
    res = su.run_suite(controllers="pd", conditions="nominal,failure", episodes=1, max_cycles=240, leaders="pd",
                       out=None, log=None)
    nominal, failure = res.rows
    assert failure["condition"] == "failure" and failure["crashes"] == 0
    (m,) = res.episodes[("failure", "pd", "pd")]
    assert m.steps == 240 and m.termination_reason == ""  # the team went on to the time limit
    assert nominal["reached_pct"] == 100.0 and failure["reached_pct"] == 100.0  # the fallen follower is not counted
    assert failure["connected_pct"] == 100.0 and np.isfinite(failure["final_rms_cm"])


def test_an_interrupt_keeps_the_complete_rows_and_says_the_table_is_partial(tmp_path, monkeypatch):
    from baselines import cells

    real, calls = cells.fly_task, []

    def fly_then_interrupt(*args, **kwargs):
        calls.append(1)
        if len(calls) == 3:  # the third row's episodes
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(cells, "fly_task", fly_then_interrupt)
    out = tmp_path / "partial"
    res = CliRunner().invoke(cli_main, ["evaluate", "--suite", "robustness", "--conditions", "nominal,loss",
                                        "--controllers", "pd,hover", "--leaders", "pd", "--episodes", "1",
                                        "--max-cycles", "10", "--out", str(out), "--no-progress", "--no-plots"])
    assert res.exit_code == 130, res.output
    assert [(r["condition"], r["controller"]) for r in _rows(out / "suite.csv")] == [("nominal", "pd"),
                                                                                      ("nominal", "hover")]
    assert "**Interrupted**: 2 of 4 rows" in (out / "suite.md").read_text()
    calls.clear()
    monkeypatch.setattr(cells, "fly_task", lambda *a, **k: (_ for _ in ()).throw(KeyboardInterrupt))
    res = su.run_suite(controllers="pd", conditions="nominal", episodes=1, max_cycles=5, leaders="pd",
                       out=tmp_path / "none", log=None)
    assert res.interrupted and res.rows == [] and res.files == {} and not (tmp_path / "none" / "suite.md").exists()
