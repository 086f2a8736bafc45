"""The PPO examples run in their short mode."""

import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("name", ["train_ppo.py", "fly_shipped_ppo.py"])
def test_ppo_example_runs_short(name, tmp_path):
    result = subprocess.run([sys.executable, str(ROOT / "examples" / name), "--short"], cwd=tmp_path,
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.strip()
