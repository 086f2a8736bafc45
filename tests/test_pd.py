"""The simple baseline shows the task is controllable, acting from local observations only."""

import numpy as np
import pytest

import formation_env
from baselines.pd import make_pd_policies
from baselines.rollout import run_episode


@pytest.mark.parametrize("scenario", ["paper-2", "paper-5"])
def test_pd_reaches_formation_and_respects_speed_limit(scenario):
    env = formation_env.parallel_env(scenario, max_cycles=400)
    traj = run_episode(env, make_pd_policies(env), seed=0)
    assert traj.termination_reason == ""
    assert traj.time_to_formation() < 10.0  # the paper's formation time
    assert traj.final_rms_error() < 0.03
    assert traj.connected.all()
    assert traj.speed.max() <= 0.1 + 1e-3


def test_pd_action_depends_only_on_its_observation():
    env = formation_env.parallel_env("paper-2")
    obs, _ = env.reset(seed=0)
    policies = make_pd_policies(env)
    a = policies["follower_1"](obs["follower_1"])
    env.reset(seed=5)  # a different global situation, same local observation -> same action
    assert np.array_equal(policies["follower_1"](obs["follower_1"].copy()), a)
    assert a.dtype == np.float32 and env.action_space("follower_1").contains(a)
