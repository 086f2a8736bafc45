"""Episode ends: a non-finite or out-of-bounds state gets the crash penalty, rendering never breaks a step, and the
AEC view continues after a rejected action."""

import numpy as np
import pytest

import formation_env
from formation_env import dynamics as dyn
from formation_env.rewards import CostWeights
from formation_env.termination import termination_name


def _hover(positions):
    return np.array([dyn.hover_state(p) for p in positions])


def _nan_dynamics(env):
    """follower_1's body rate blows up: the next step integrates it into a non-finite state (the step is compiled in
    the world, so the state is poked rather than the dynamics patched)."""
    env._world.states[0, 1, 10] = np.nan


def test_non_finite_state_ends_with_the_crash_penalty(monkeypatch):
    env = formation_env.parallel_env("paper-2")
    env.reset(seed=0)
    _nan_dynamics(env)
    obs, rewards, terms, _, infos = env.step({a: np.zeros(4, np.float32) for a in env.agents})
    assert all(terms.values()) and termination_name(infos["leader"]["termination_reason"]) == "non_finite_state"
    assert rewards == dict.fromkeys(env.possible_agents, -CostWeights().crash_penalty)
    assert all(np.isfinite(o).all() for o in obs.values())
    # the penalty is a weight like the others
    env = formation_env.parallel_env("paper-2", cost_weights=CostWeights(crash_penalty=7.0))
    env.reset(seed=0)
    _nan_dynamics(env)
    _, rewards, *_ = env.step({a: np.zeros(4, np.float32) for a in env.agents})
    assert set(rewards.values()) == {-7.0}


def test_out_of_bounds_state_terminates_with_the_crash_penalty():
    env = formation_env.parallel_env("paper-2")
    states = _hover([(0, 0, 1), (0, 1, 1), (0, -1, 1)])
    states[2, 5] = 9_999.5  # climbing at just under the 10^4 m/s bound; full thrust adds 1.5 m/s in one step
    env.reset(seed=0, options={"initial_states": states})
    actions = {a: np.zeros(4, np.float32) for a in env.agents}
    actions["follower_2"] = np.array([1.0, 0, 0, 0], np.float32)
    obs, rewards, terms, _, infos = env.step(actions)
    assert termination_name(infos["leader"]["termination_reason"]) == "state_out_of_bounds" and all(terms.values())
    assert set(rewards.values()) == {-1000.0}
    assert all(np.isfinite(o).all() for o in obs.values())


def test_human_render_never_breaks_a_step(monkeypatch):
    import matplotlib.pyplot as plt

    plt.switch_backend("Agg")
    env = formation_env.parallel_env("paper-2", render_mode="human")
    env.reset(seed=0)
    _nan_dynamics(env)
    result = env.step({a: np.zeros(4, np.float32) for a in env.agents})  # used to raise inside render()
    assert termination_name(result[4]["leader"]["termination_reason"]) == "non_finite_state" and all(result[2].values())
    env.close()

    from formation_env.rendering import FormationRenderer

    def broken(self, *args, **kwargs):
        raise RuntimeError("display went away")

    monkeypatch.undo()  # real dynamics again
    monkeypatch.setattr(FormationRenderer, "render", broken)
    env = formation_env.parallel_env("paper-2", render_mode="human")
    with pytest.warns(UserWarning, match="render failed.*display went away"):
        obs, _ = env.reset(seed=0)
    with pytest.warns(UserWarning, match="render failed"):
        obs, rewards, *_ = env.step({a: np.zeros(4, np.float32) for a in env.agents})
    assert set(rewards) == set(env.possible_agents)
    env.close()


def test_aec_continues_after_a_rejected_action():
    env = formation_env.env("paper-2", max_cycles=5)
    env.reset(seed=0)
    assert env.agent_selection == "leader"
    env.step(np.zeros(4, np.float32))
    with pytest.raises(ValueError, match="follower_1.*not finite"):
        env.step(np.array([np.nan, 0, 0, 0], np.float32))
    assert env.agent_selection == "follower_1"  # the turn stays with the agent that gave the bad action
    env.step(np.zeros(4, np.float32))  # a valid action for the same agent continues the episode
    env.step(np.zeros(4, np.float32))
    steps = 1
    while env.agents:
        *_, term, trunc, _ = env.last()
        env.step(None if term or trunc else np.zeros(4, np.float32))
        steps += 1
    assert steps > 5  # the cycle completed and the episode ran to its time limit
    with pytest.raises(ValueError, match="shape"):
        env.reset(seed=0)
        env.step(np.zeros(3, np.float32))
