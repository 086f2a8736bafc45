"""Bad input: clear errors naming what was wrong, env state unchanged bit for bit."""

import pickle

import numpy as np
import pytest
from _util import same

import formation_env
from formation_env.scenarios import Scenario, custom_scenario


def snapshot(env):
    return pickle.dumps((env._states, env._k, env._channel.__dict__, env._rng.bit_generator.state, env.agents))


@pytest.fixture
def env():
    e = formation_env.parallel_env("paper-2", message_loss=0.2)
    e.reset(seed=0)
    return e


def good(env):
    return {a: np.zeros(4, np.float32) for a in env.agents}


@pytest.mark.parametrize(
    "mutate, error, match",
    [
        (lambda a: a.update(follower_1=np.array([np.nan, 0, 0, 0], np.float32)), ValueError, "follower_1.*not finite"),
        (lambda a: a.update(leader=np.array([np.inf, 0, 0, 0])), ValueError, "leader.*not finite"),
        (lambda a: a.update(follower_2=np.zeros(3, np.float32)), ValueError, "follower_2.*shape"),
        (lambda a: a.update(follower_2=np.zeros((1, 4), np.float32)), ValueError, "follower_2.*shape"),
        (lambda a: a.update(follower_2=np.float32(0.0)), ValueError, "follower_2.*shape"),
        (lambda a: a.update(leader=np.array(["a", "b", "c", "d"])), ValueError, "leader.*dtype"),
        (lambda a: a.pop("follower_1"), ValueError, "missing \\['follower_1'\\]"),
        (lambda a: a.update(follower_9=np.zeros(4)), ValueError, "unknown \\['follower_9'\\]"),
    ],
)
def test_bad_actions_raise_and_leave_state_unchanged(env, mutate, error, match):
    before = snapshot(env)
    actions = good(env)
    mutate(actions)
    with pytest.raises(error, match=match):
        env.step(actions)
    assert snapshot(env) == before
    env.step(good(env))  # still usable


def test_out_of_box_action_is_clipped_like_the_clipped_one():
    a = formation_env.parallel_env("paper-2")
    b = formation_env.parallel_env("paper-2")
    a.reset(seed=1)
    b.reset(seed=1)
    big = {ag: np.array([2.0, -3.0, 0.5, 1.5]) for ag in a.agents}
    clipped = {ag: np.clip(v, -1, 1).astype(np.float32) for ag, v in big.items()}
    ra, rb = a.step(big), b.step(clipped)
    assert same(ra[:4], rb[:4])
    assert ra[4]["leader"]["action_clipped"] is True and rb[4]["leader"]["action_clipped"] is False


def test_lists_and_float64_are_cast(env):
    actions = {a: [0.0, 0.0, 0.0, 0.0] for a in env.agents}
    actions["leader"] = np.zeros(4, np.float64)
    env.step(actions)


def test_step_before_reset_and_after_end():
    env = formation_env.parallel_env("paper-2", max_cycles=2)
    with pytest.raises(RuntimeError, match="before reset"):
        env.step({})
    env.reset(seed=0)
    env.step(good(env))
    env.step(good(env))
    with pytest.raises(RuntimeError, match="episode ended"):
        env.step({a: np.zeros(4) for a in env.possible_agents})


def test_bad_reset_options(env):
    before = snapshot(env)
    with pytest.raises(ValueError, match="shape"):
        env.reset(options={"initial_states": np.zeros((2, 13))})
    bad = np.zeros((3, 13))
    with pytest.raises(ValueError, match="not unit"):
        env.reset(options={"initial_states": bad})
    bad[:, 9] = 1.0
    bad[1, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        env.reset(options={"initial_states": bad})
    assert snapshot(env) == before
    with pytest.warns(UserWarning, match="unknown option"):
        env.reset(options={"start": 1})


def test_bad_configuration():
    with pytest.raises(ValueError, match="max_cycles"):
        formation_env.parallel_env("paper-2", max_cycles=0)
    with pytest.raises(ValueError, match="render_mode"):
        formation_env.parallel_env("paper-2", render_mode="video")
    with pytest.raises(TypeError, match="include_position"):
        formation_env.parallel_env("paper-2", include_position="yes")
    with pytest.raises(ValueError, match="delay_steps"):
        formation_env.parallel_env("paper-2", message_delay=-1)
    with pytest.raises(ValueError, match="range_std"):
        formation_env.parallel_env("paper-2", range_noise_std=-0.1)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(chi_hat_FL=()), "at least one follower"),
        (dict(chi_hat_FL=((0, 2.0, 0),)), "not inside the sensing radius"),
        (dict(chi_hat_FL=((0, 1.0, 0), (0, 1.0, 0))), "share a slot"),
        (dict(chi_hat_FL=((0, 1.0, 0),), delta=0.0), "delta"),
        (dict(chi_hat_FL=((0, 1.0, 0),), delta=-0.05), "delta"),
        (dict(chi_hat_FL=((0, 1.0, 0),), v_hat=lambda t: np.zeros(3)), "v_hat"),
        (dict(chi_hat_FL=((0, 1.0, 0, 2),)), "3-vectors"),
    ],
)
def test_nonsense_scenarios_are_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Scenario(name="bad", **kwargs)


def test_custom_scenario_any_followers_and_velocity():
    sc = custom_scenario("line-3", [(0, -0.8, 0), (0, 0.8, 0), (0.8, 0, 0)],
                         v_hat=lambda t: np.column_stack([0.03 * np.ones_like(t), np.zeros_like(t), np.zeros_like(t)]))
    env = formation_env.parallel_env(sc, max_cycles=10)
    obs, _ = env.reset(seed=0)
    assert len(env.possible_agents) == 4
    with pytest.raises(TypeError, match="unknown field"):
        custom_scenario("x", [(0, 1, 0)], radius=2.0)
