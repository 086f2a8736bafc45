"""Examples run in their short mode and print what they claim; the CLI's commands work and reject bad values with
usage errors."""

import re
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from baselines.cli import main

ROOT = Path(__file__).resolve().parents[1]
NUMBER = r"(-?\d+(?:\.\d+)?)"


def run_example(name, tmp_path):
    result = subprocess.run([sys.executable, str(ROOT / "examples" / name), "--short"], cwd=tmp_path,
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    return result.stdout


def test_random_rollout_example(tmp_path):
    out = run_example("random_rollout.py", tmp_path)
    m = re.search(rf"50 steps, (\d+) episode\(s\); summed rewards: \{{'leader': {NUMBER}, 'follower_1': {NUMBER}, "
                  rf"'follower_2': {NUMBER}\}}", out)
    assert m, out
    episodes = int(m.group(1))
    assert episodes >= 1 and out.count("episode ended:") == episodes - 1
    assert all(float(r) < 0 for r in m.groups()[1:])  # rewards are negative costs


def test_pd_paper5_example(tmp_path):
    from PIL import Image

    out = run_example("pd_paper5.py", tmp_path)
    m = re.search(rf"time to formation: {NUMBER} s, final RMS formation error: {NUMBER} cm", out)
    assert m, out
    assert float(m.group(1)) < 5.0  # the 5 s short flight reaches the formation
    png, gif = tmp_path / "out/examples/pd_paper5_xy.png", tmp_path / "out/examples/pd_paper5.gif"
    assert f"wrote {png.relative_to(tmp_path)}" in out and f"wrote {gif.relative_to(tmp_path)}" in out
    with Image.open(png) as image:
        assert image.size[0] > 100 and image.size[1] > 100
    with Image.open(gif) as animation:
        assert animation.n_frames == 25  # every 4th of the 100 steps


def test_nmpc_closed_loop_example(tmp_path):
    pytest.importorskip("casadi")
    out = run_example("nmpc_closed_loop.py", tmp_path)
    lines = re.findall(rf"^(\w+)\s+solve median {NUMBER} ms, max {NUMBER} ms, fallbacks (\d+), final formation "
                       rf"error {NUMBER} cm$", out, flags=re.M)
    assert [line[0] for line in lines] == ["leader", "follower_1", "follower_2"], out
    for _, median, peak, fallbacks, error in lines:
        assert 0 < float(median) <= float(peak) and int(fallbacks) == 0
        assert float(error) < 5.0  # in formation after 5 s


def test_cli_help_and_demo(tmp_path):
    runner = CliRunner()
    result = runner.invoke(main, ["--help"])
    assert result.exit_code == 0
    for command in ("demo", "bench", "paper", "train", "evaluate"):
        assert re.search(rf"^\s+{command}\s", result.output, flags=re.M), command
    out = tmp_path / "demo"
    result = runner.invoke(main, ["demo", "--scenario", "paper-2", "--max-cycles", "60", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "scenario paper-2, seed 0, PD baseline, 3.0 s simulated" in result.output
    rms = re.search(rf"formation RMS error, last 10 s: {NUMBER} cm", result.output)
    speed = re.search(rf"max speed: {NUMBER} m/s", result.output)
    assert rms and 0 < float(rms.group(1)) < 30 and speed and 0 < float(speed.group(1)) < 0.2
    for name in ("paper-2_xy.png", "paper-2_errors.png"):
        assert f"wrote {out / name}" in result.output and (out / name).stat().st_size > 1000


def test_cli_bench_env_prints_ratios_against_mpe2():
    result = CliRunner().invoke(main, ["bench", "env", "--seconds", "0.2", "--no-batched"])  # batched rows:
    assert result.exit_code == 0, result.output  # tests/test_bench_vector.py
    for name in ("paper-2 (random)", "paper-2 (random-small)", "paper-5 (random)", "paper-5 (random-small)"):
        row = re.search(rf"formation {re.escape(name)}\s+(\d+)\s+([\d,]+)\s+([\d,]+)\s+(\d+)\s+(\S+)", result.output)
        assert row, (name, result.output)
        assert float(row.group(2).replace(",", "")) > 0
    try:
        import mpe2  # noqa: F401
    except ImportError:
        assert "no MPE2 reference run: MPE2 not installed" in result.output
        return
    # mpe2 installed: the reference row is there, whatever the module's version suffix, and ours have ratios
    assert re.search(r"^mpe2 simple_spread_v\d+ N=6 \(random\)\s+6\s", result.output, flags=re.M), result.output
    assert len(re.findall(r"\d+\.\dx$", result.output, flags=re.M)) == 5


def _fake_mpe2(tmp_path, monkeypatch, init="", modules=()):
    package = tmp_path / "fake" / "mpe2"
    package.mkdir(parents=True)
    (package / "__init__.py").write_text(init)
    for name in modules:
        (package / f"{name}.py").write_text("def parallel_env(**kwargs):\n    raise RuntimeError('fake')\n")
    monkeypatch.syspath_prepend(str(tmp_path / "fake"))
    for name in [m for m in sys.modules if m == "mpe2" or m.startswith("mpe2.")]:
        monkeypatch.delitem(sys.modules, name)


def test_bench_finds_simple_spread_whatever_its_version_suffix(tmp_path, monkeypatch):
    from baselines.bench_env import find_simple_spread

    _fake_mpe2(tmp_path, monkeypatch, modules=("simple_spread_v3", "simple_spread_v12", "simple_tag_v4"))
    assert find_simple_spread().__name__ == "mpe2.simple_spread_v12"


@pytest.mark.parametrize("init, modules, reason", [
    ("raise ModuleNotFoundError('No module named pygame', name='pygame')", (),
     "mpe2 is installed but does not import: No module named pygame"),
    ("__version__ = '9.0'", ("simple_tag_v4",), "mpe2 9.0 has no simple_spread_v<N> module"),
    ("", ("simple_spread_v5",), "mpe2.simple_spread_v5 does not import"),
])
def test_bench_says_why_the_reference_is_missing(tmp_path, monkeypatch, init, modules, reason):
    from baselines import bench_env

    _fake_mpe2(tmp_path, monkeypatch, init=init, modules=modules)
    if modules == ("simple_spread_v5",):
        (tmp_path / "fake/mpe2/simple_spread_v5.py").write_text("import no_such_dependency_xyz\n")
    with pytest.raises(bench_env.ReferenceUnavailable, match=re.escape(reason)):
        bench_env.find_simple_spread()
    text = bench_env.run_env_bench(0.05)
    assert f"no MPE2 reference run: {reason}" in text.replace("\n", " ") and "not installed" not in text


@pytest.mark.parametrize("args", [
    ["demo", "--scenario", "paper-3"],
    ["paper", "--scenario", "paper-3"],
    ["train", "--scenario", "nope", "--out", "x"],
    ["evaluate", "--scenario", "paper-7"],
])
def test_unknown_scenario_is_a_usage_error(args):
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 2, result.output
    assert "Invalid value for '--scenario'" in result.output and "built-in scenarios: paper-2, paper-5" in result.output
    assert not isinstance(result.exception, ValueError)


def test_bad_solver_and_counts_are_usage_errors(tmp_path):
    runner = CliRunner()
    result = runner.invoke(main, ["paper", "--solver", "foo", "--out", str(tmp_path)])
    assert result.exit_code == 2 and "Invalid value for '--solver'" in result.output and "'ipopt'" in result.output
    for args in (["train", "--timesteps", "0", "--out", str(tmp_path / "t")],
                 ["train", "--timesteps", "-5", "--out", str(tmp_path / "t")],
                 ["evaluate", "--episodes", "0"], ["demo", "--max-cycles", "0"]):
        result = runner.invoke(main, args)
        assert result.exit_code == 2, (args, result.output)
        assert "Invalid value for" in result.output and "x>=" in result.output.replace(" ", "")
    assert not (tmp_path / "t").exists()  # rejected before anything ran


def test_cli_solver_names_are_the_nmpcs():
    pytest.importorskip("casadi")
    from baselines.cli_options import solver_choice
    from baselines.nmpc.policies import SOLVER_ALIASES

    assert solver_choice.choices == tuple(SOLVER_ALIASES)
    result = CliRunner().invoke(main, ["paper", "--solver", "nope"])
    assert result.exit_code == 2 and all(name in result.output for name in SOLVER_ALIASES), result.output


def test_cli_paper_short_run_writes_figures_and_table(tmp_path):
    pytest.importorskip("casadi")
    out = tmp_path / "paper"
    result = CliRunner().invoke(main, ["paper", "--max-cycles", "40", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "| paper-2 |" in result.output and "| paper-5 |" in result.output and "real-time factor" in result.output
    for name in ("fig2_paper-2_xy.png", "fig3_paper-2_bearing_error.png", "fig4_paper-2_velocity_error.png",
                 "fig5_paper-5_xy.png", "fig6_paper-5_leader_errors.png", "results.md"):
        assert (out / name).stat().st_size > 0, name
    assert (out / "results.md").read_text().strip() in result.output


def test_robustness_conditions_example(tmp_path):
    pytest.importorskip("casadi")
    pytest.importorskip("stable_baselines3")
    out = run_example("robustness_conditions.py", tmp_path)
    rows = re.findall(r"^(.+?)\s+(nmpc|ppo-robust|pd)\s+reached (True|False)\s+final RMS\s+(\S+) cm\s+crashed (\S+)"
                      r"\s+left the team: (.+)$", out, flags=re.M)
    assert len(rows) == 12, out
    for condition, _, _, _, _, left in rows:
        assert (left == "['follower_1']") == condition.startswith("follower 1 fails"), (condition, left)
    nominal = [r for r in rows if r[0].strip() == "nominal"]
    # 5 s flights (--short) are too short for the held-formation rule (in the band for the last 5 s): the nominal
    # teams are near their slots and did not crash
    assert all(float(r[3]) < 5.0 and r[4] == "no" for r in nominal), nominal


def test_thrust_loss_recovery_example(tmp_path):
    """The offset-free NMPC's follower 1 is back within 3 cm of its slot 5 s after losing 20 % of its thrust (the
    paper NMPC is not: docs/nmpc.md has the 20-episode figures of the full run)."""
    pytest.importorskip("casadi")
    out = run_example("thrust_loss_recovery.py", tmp_path)
    m = re.search(rf"nmpc-of: follower 1 at t = 15 s: median {NUMBER} cm, max {NUMBER} cm; within 3 cm in 1 of 1", out)
    assert m, out
    assert float(m.group(2)) < 3.0
