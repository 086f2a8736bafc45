"""The PPO examples run in their short mode and print what they claim."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")

ROOT = Path(__file__).resolve().parents[1]
NUMBER = r"(-?\d+(?:\.\d+)?)"


def run_example(name, tmp_path):
    result = subprocess.run([sys.executable, str(ROOT / "examples" / name), "--short"], cwd=tmp_path,
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    return result.stdout


def test_train_ppo_example(tmp_path):
    out = run_example("train_ppo.py", tmp_path)
    m = re.search(rf"after (\d+) steps: episode of (\d+) steps \((\w[\w ]*)\), mean formation error {NUMBER} cm", out)
    assert m, out
    assert int(m.group(1)) == 4096 and 1 <= int(m.group(2)) <= 100 and float(m.group(4)) >= 0


def test_fly_shipped_ppo_example(tmp_path):
    out = run_example("fly_shipped_ppo.py", tmp_path)
    m = re.search(rf"time to formation: {NUMBER} s, final RMS formation error: {NUMBER} cm, follower compute: "
                  rf"{NUMBER} ms/step", out)
    assert m, out
    assert float(m.group(1)) < 5.0 and float(m.group(3)) > 0  # the shipped policy reaches the formation in 5 s
    png = tmp_path / "out/examples/ppo_paper2_xy.png"
    assert "wrote out/examples/ppo_paper2_xy.png" in out and png.stat().st_size > 1000
