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
    traj = run_episode(env, make_ppo_policies(env, "shipped"), seed=123)
    assert traj.termination_reason == ""  # ran to the time limit
    assert np.isfinite(traj.time_to_formation())  # and holds every follower within 5 cm at the end
    assert traj.final_rms_error(5.0) < 0.05


def test_the_docs_quote_the_measured_peak_speed():
    """The overshoot claim (docs/ppo.md and the shipped README) is the ``peak follower speed`` that ``evaluate``
    wrote into the shipped table."""
    import csv
    from pathlib import Path

    with (SHIPPED_DIR / "evaluate_table.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    peak = max(float(r["peak_speed"]) for r in rows if r["controller"] == "ppo")
    for readme in (Path(__file__).resolve().parents[1] / "docs" / "ppo.md", SHIPPED_DIR / "README.md"):
        text = " ".join(readme.read_text().split())  # as rendered: line breaks are spaces
        assert f"peak follower speed is {peak:.2f} m/s" in text, readme
        assert "0.13 m/s" not in text, readme
    table = (SHIPPED_DIR / "evaluate_table.md").read_text()
    assert "peak follower speed [m/s]" in table and f"{peak:.3f}" in table


def test_shipped_policy_peak_speed_on_seed_1():
    from baselines.evaluate import episode_metrics

    env = formation_env.parallel_env("paper-2")
    traj = run_episode(env, make_ppo_policies(env, "shipped"), seed=1)
    metrics = episode_metrics(traj, env, 1)
    assert round(metrics.peak_speed, 3) == 0.280  # the figure the READMEs quote for seed 1
    assert 0.3 <= metrics.peak_speed_time <= 0.5


def test_shipped_policy_acts_from_its_own_observation_only():
    from _util import check_acts_from_own_observation

    env = formation_env.parallel_env("paper-2")
    check_acts_from_own_observation(env, make_ppo_policies(env, "shipped"), seed=3)


def test_shipped_robust_policy_is_small_and_trained_with_the_robust_recipe():
    from baselines.controllers import ROBUST_PPO_FILE
    from baselines.ppo.train import RECIPES

    assert ROBUST_PPO_FILE.exists() and ROBUST_PPO_FILE.stat().st_size < 5 * 1024 * 1024
    meta = read_meta(ROBUST_PPO_FILE)
    recipe = RECIPES["robust"]
    assert meta["train_config"]["env_options"] == recipe["env_options"]
    assert meta["train_config"]["alive_bonus"] == recipe["alive_bonus"]


def test_shipped_robust_policy_holds_the_formation_under_its_training_conditions():
    from baselines.controllers import ROBUST_PPO_FILE
    from baselines.ppo.train import ROBUST_ENV_OPTIONS

    env = formation_env.parallel_env("paper-2", max_cycles=300, **ROBUST_ENV_OPTIONS)
    traj = run_episode(env, make_ppo_policies(env, str(ROBUST_PPO_FILE)), seed=123)
    assert traj.termination_reason == ""
    assert traj.final_rms_error(5.0) < 0.10
