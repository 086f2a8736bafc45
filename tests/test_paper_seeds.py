"""``formation-env paper --also-seeds``: how the headline figures vary over seeds."""

from __future__ import annotations

import numpy as np
from click.testing import CliRunner

from baselines.paper import paper_command, seed_spread
from baselines.rollout import Trajectory


def _traj(cross_s: float, final_error: float) -> Trajectory:
    t = np.arange(0, 40.05, 0.05)
    error = np.where(t[:, None] < cross_s, 0.2, final_error) * np.ones((1, 2))
    n = len(t)
    return Trajectory(agents=["leader", "follower_1", "follower_2"], t=t, positions=np.zeros((n, 3, 3)),
                      slots=np.zeros((n, 2, 3)), formation_error=error, bearing_error=error, leader_error=error[:, 0],
                      velocity_error=np.zeros((n, 3)), speed=np.zeros((n, 3)), connected=np.ones((n, 2), bool),
                      rewards=np.zeros((n - 1, 3)), compute_time=np.zeros((n - 1, 3)),
                      actions=np.zeros((n - 1, 3, 4), np.float32))


def test_seed_spread_lists_every_seed_and_the_range():
    text = seed_spread({"paper-5": [_traj(2.9, 0.004), _traj(5.55, 0.006)]}, [0, 9001])
    assert "| scenario | seed 0 | seed 9001 | range |" in text
    assert "| paper-5 time to formation [s] | 2.90 | 5.55 | 2.90-5.55 |" in text
    assert "| paper-5 final RMS error [cm] | 0.40 | 0.60 | 0.40-0.60 |" in text


def test_bad_also_seeds_is_a_usage_error():
    for bad in ("1,x", "-3"):
        res = CliRunner().invoke(paper_command, ["--also-seeds", bad, "--out", "/tmp/never-written"])
        assert res.exit_code == 2 and "--also-seeds" in res.output, res.output
