"""The simple baseline shows the task is controllable, acting from local observations only."""

import numpy as np
import pytest
from _util import check_acts_from_own_observation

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
    env = formation_env.parallel_env("paper-5")
    check_acts_from_own_observation(env, make_pd_policies(env), seed=0)


def test_the_own_observation_check_catches_a_policy_that_reads_the_env():
    env = formation_env.parallel_env("paper-2")
    policies = make_pd_policies(env)
    honest = policies["follower_1"]

    def cheating(obs):  # also reads the true state of the leader
        return np.clip(honest(obs) + 0.1 * env.true_states()[0, 3:7], -1, 1).astype(np.float32)

    policies["follower_1"] = cheating
    with pytest.raises(AssertionError, match="follower_1: action depends on more than its own observation"):
        check_acts_from_own_observation(env, policies, seed=0)
    policies["follower_1"] = lambda obs: np.zeros(4, np.float32)  # ignores its observation
    with pytest.raises(AssertionError, match="follower_1: action ignores its observation"):
        check_acts_from_own_observation(env, policies, seed=0)
