"""Batched evaluation (``baselines.batched``, ``baselines.cells``): the same episodes as one by one, bit for bit."""

from __future__ import annotations

from dataclasses import asdict

import numpy as np
import pytest

import formation_env
from baselines import controllers as registry
from baselines.batched import run_batched
from baselines.cells import Cell, run_cells
from baselines.evaluate import episode_metrics
from baselines.rollout import run_episode

TRAJECTORY_FIELDS = ("t", "positions", "slots", "formation_error", "bearing_error", "leader_error", "velocity_error",
                     "speed", "connected", "rewards", "actions", "active")
TIMES = ("follower_compute_ms", "leader_compute_ms", "follower_cpu_ms", "leader_cpu_ms", "first_call_ms", "wall_s")


def _same_episode(a, b) -> None:
    for name in TRAJECTORY_FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape and np.array_equal(x, y, equal_nan=True), name
    assert a.termination_reason == b.termination_reason


def _metrics_without_times(m) -> dict:
    return {k: ("nan" if isinstance(v, float) and v != v else v) for k, v in asdict(m).items()
            if k not in TIMES and k != "compute_steps"}  # NaN compared as equal to NaN


@pytest.mark.parametrize("options", [
    {},
    {"failure_follower": 1, "failure_time": 1.0, "ground": True},  # a follower leaves the team mid-episode
    {"airframe_spread": 0.3, "random_start": True, "ground": True},  # episodes of different lengths (crashes)
    {"wind_gust_std": 0.1, "range_noise_std": 0.02, "message_loss": 0.3},  # every draw of the generator
])
@pytest.mark.parametrize("controller", ["pd", "ppo"])
def test_batched_episodes_equal_one_by_one_bit_for_bit(controller, options):
    if controller == "ppo":
        pytest.importorskip("stable_baselines3")
    env = formation_env.parallel_env("paper-2", max_cycles=120, **options)
    policies = registry.make_policies(controller, env, None, "pd")
    seeds = [11, 12, 13]
    one_by_one = [run_episode(env, policies, seed=s) for s in seeds]
    batched = run_batched("paper-2", policies, seeds, max_cycles=120, env_options=options)
    lengths = set()
    for a, b, s in zip(one_by_one, batched, seeds):
        _same_episode(a, b)
        assert _metrics_without_times(episode_metrics(a, env, s)) == _metrics_without_times(episode_metrics(b, env, s))
        lengths.add(len(a.t))
    if "random_start" in options:
        assert len(lengths) > 1, "the case meant to end episodes at different steps did not"
    if "failure_follower" in options:
        assert not one_by_one[0].active[-1, 0] and batched[0].active[0, 0]


def test_run_cells_batches_pd_and_ppo_and_gives_the_one_by_one_rows():
    pytest.importorskip("stable_baselines3")
    cells = [Cell(("nominal", c, "pd"), "paper-2", {"ground": True}, ((c, None, ""),), "pd", (3, 4), 60)
             for c in ("pd", "ppo")]
    assert all(c.batched() for c in cells)
    assert not Cell(("x",), "paper-2", {}, (("pd", None, ""),), "nmpc", (1,), 10).batched()  # an NMPC leader
    results = run_cells(cells, workers=1)
    for cell, (metrics, _) in zip(cells, results):
        env = formation_env.parallel_env("paper-2", max_cycles=60, ground=True)
        policies = registry.make_policies(cell.members[0][0], env, None, "pd")
        expected = [episode_metrics(run_episode(env, policies, seed=s), env, s) for s in cell.seeds]
        assert [_metrics_without_times(m) for m in metrics] == [_metrics_without_times(m) for m in expected]
        assert np.isfinite(metrics[0].first_call_ms) and np.isnan(metrics[1].first_call_ms)
        assert all(np.isfinite(m.follower_compute_ms) and m.follower_compute_ms > 0 for m in metrics)
