"""``baselines.rollout``: what a recorded episode holds."""

import numpy as np

import formation_env
from baselines.controllers import HoverPolicy
from baselines.rollout import run_episode
from formation_env import dynamics as dyn


def test_leader_error_sums_only_the_followers_the_leader_sees():
    env = formation_env.parallel_env("paper-2", max_cycles=1)
    states = np.array([dyn.hover_state(p) for p in [(0, 0, 1), (0.1, 1.0, 1.0), (0.0, -2.0, 1.0)]])  # F2 beyond r
    traj = run_episode(env, {a: HoverPolicy() for a in env.possible_agents}, seed=0,
                       options={"initial_states": states})
    assert traj.connected[0].tolist() == [True, False]
    chi_hat_LF1 = -env.scenario.chi_hat_FL_array[0]
    expected = np.linalg.norm(chi_hat_LF1 - (states[1, 0:3] - states[0, 0:3]))  # eq. 9a over N_L = {F1}
    assert traj.leader_error[0] == np.float64(expected)
    assert traj.leader_error[0] > 0.09  # F1's 0.1 m offset, not cancelled or inflated by F2
