"""Examples run in their short mode; the CLI's env-only commands work."""

import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from baselines.cli import main

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ["random_rollout.py", "pd_paper5.py", "nmpc_closed_loop.py"]


@pytest.mark.parametrize("name", EXAMPLES)
def test_example_runs_short(name, tmp_path):
    result = subprocess.run([sys.executable, str(ROOT / "examples" / name), "--short"], cwd=tmp_path,
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.strip()


def test_cli_help_and_demo(tmp_path):
    runner = CliRunner()
    result = runner.invoke(main, ["--help"])
    assert result.exit_code == 0 and "demo" in result.output and "bench" in result.output
    out = tmp_path / "demo"
    result = runner.invoke(main, ["demo", "--scenario", "paper-2", "--max-cycles", "60", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "formation RMS error" in result.output
    assert (out / "paper-2_xy.png").stat().st_size > 0 and (out / "paper-2_errors.png").stat().st_size > 0


def test_cli_bench_env_prints_ratio():
    result = CliRunner().invoke(main, ["bench", "env", "--seconds", "0.2"])
    assert result.exit_code == 0, result.output
    assert "paper-5" in result.output and "steps/s" in result.output


def test_cli_paper_short_run_writes_figures_and_table(tmp_path):
    pytest.importorskip("casadi")
    out = tmp_path / "paper"
    result = CliRunner().invoke(main, ["paper", "--max-cycles", "40", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "| paper-2 |" in result.output and "| paper-5 |" in result.output and "real-time factor" in result.output
    for name in ("fig2_paper-2_xy.png", "fig3_paper-2_bearing_error.png", "fig4_paper-2_velocity_error.png",
                 "fig5_paper-5_xy.png", "fig6_paper-5_leader_errors.png", "results.md"):
        assert (out / name).stat().st_size > 0, name
