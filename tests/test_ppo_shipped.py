"""The shipped paper-2 PPO follower policy: small, self-contained, flies paper-2; its results files exist."""

from __future__ import annotations

import zipfile

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import formation_env  # noqa: E402
from baselines.ppo.policy import META_NAME, SHIPPED_DIR, SHIPPED_POLICY, make_ppo_policies, read_meta  # noqa: E402
from baselines.rollout import run_episode  # noqa: E402


def test_shipped_files_exist_and_policy_is_small():
    assert SHIPPED_POLICY.exists(), "the shipped policy is missing"
    assert SHIPPED_POLICY.stat().st_size < 5 * 1024 * 1024
    with zipfile.ZipFile(SHIPPED_POLICY) as zf:
        assert META_NAME in zf.namelist()
    meta = read_meta(SHIPPED_POLICY)
    assert meta["scenario"] == "paper-2" and meta["features"] == "relative"
    for name in ("training_curve.png", "evaluate_table.md", "evaluate_table.csv", "README.md"):
        assert (SHIPPED_DIR / name).exists(), name


def test_shipped_policy_reaches_the_formation_on_paper_2():
    env = formation_env.parallel_env("paper-2", max_cycles=300)
    traj = run_episode(env, make_ppo_policies(env, "shipped", leader="pd"), seed=123)
    assert traj.termination_reason == ""  # ran to the time limit
    assert np.isfinite(traj.time_to_formation())  # and holds every follower within 5 cm at the end
    assert traj.final_rms_error(5.0) < 0.05
