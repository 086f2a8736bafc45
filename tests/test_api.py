"""PettingZoo / Gymnasium API conformance, spaces, determinism, episode end."""

import functools
import pickle

import numpy as np
import pytest
from _util import same
from pettingzoo.test import api_test, max_cycles_test, parallel_api_test, render_test

import formation_env
from baselines.pd import make_pd_policies
from formation_env import dynamics as dyn
from formation_env.termination import COLLISION_CODE, DISCONNECTED_CODE, FLIPPED_CODE


@pytest.mark.parametrize("scenario", ["paper-2", "paper-5"])
def test_parallel_api(scenario):
    parallel_api_test(formation_env.parallel_env(scenario, max_cycles=60), num_cycles=200)


def test_aec_api():
    api_test(formation_env.env("paper-2", max_cycles=60), num_cycles=100)


class _SeededModule:
    """``formation_env`` for PettingZoo's max_cycles_test with seeded resets and action sampling: with unseeded
    full-box random actions a quad flips before step 4 now and then, and the test failed at random."""

    @staticmethod
    def _seeded(env, base):
        for agent in base.possible_agents:
            base.action_space(agent).seed(0)
        env.reset = functools.partial(env.reset, seed=0)
        return env

    @classmethod
    def parallel_env(cls, **kwargs):
        env = formation_env.parallel_env(**kwargs)
        return cls._seeded(env, env)

    @classmethod
    def env(cls, **kwargs):
        env = formation_env.env(**kwargs)
        return cls._seeded(env, env.unwrapped)


def test_pettingzoo_max_cycles():
    max_cycles_test(_SeededModule)  # parallel_env(max_cycles=) and env(max_cycles=) end exactly at max_cycles


def test_render_rgb_array_and_aec_render_test():
    env = formation_env.parallel_env("paper-2", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3 and frame.std() > 0
    env.close()
    render_test(lambda render_mode="rgb_array": formation_env.env("paper-2", max_cycles=20, render_mode=render_mode))


def test_metadata_and_agents():
    env = formation_env.parallel_env("paper-5")
    assert env.metadata["name"] == "formation_v0" and env.metadata["is_parallelizable"]
    assert env.possible_agents == ["leader"] + [f"follower_{i}" for i in range(1, 6)]
    env.reset(seed=0)
    assert env.agents == env.possible_agents and env.agents is not env.possible_agents
    first = env.observation_space("follower_1")
    assert all(env.observation_space(a) == first for a in env.possible_agents[1:])  # parameter sharing
    with pytest.raises(TypeError, match="valid options"):
        formation_env.parallel_env("paper-2", sensing_radius=3.0)
    with pytest.raises(ValueError, match="unknown scenario"):
        formation_env.parallel_env("paper-3")


def rollout(env, seed, n_steps, policy_seed):
    rng = np.random.default_rng(policy_seed)
    obs, infos = env.reset(seed=seed)
    trace = [obs, infos]
    for _ in range(n_steps):
        if not env.agents:
            obs, infos = env.reset()
            trace += [obs, infos]
            continue
        actions = {a: rng.uniform(-0.15, 0.15, 4).astype(np.float32) for a in env.agents}
        trace += list(env.step(actions))
    return trace


def assert_same(a, b):
    assert same(a, b)


def test_determinism_full_episodes_bit_identical():
    kw = dict(range_noise_std=0.01, bearing_noise_std=0.01, message_loss=0.3, message_delay=1, max_cycles=150)
    a = rollout(formation_env.parallel_env("paper-5", **kw), 7, 400, 0)
    np.random.seed(123)  # the global generator must not matter
    b = rollout(formation_env.parallel_env("paper-5", **kw), 7, 400, 0)
    assert_same(a, b)
    c = rollout(formation_env.parallel_env("paper-5", **kw), 8, 400, 0)
    assert not same(c[0], a[0])


def test_observations_in_space_long_random_rollout():
    env = formation_env.parallel_env("paper-5", max_cycles=300, message_loss=0.2, bearing_noise_std=0.01)
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=0)
    steps = 0
    while steps < 3000:
        for agent, o in obs.items():
            assert o.dtype == np.float32 and o.shape == env.observation_space(agent).shape
            assert np.all(np.isfinite(o)) and env.observation_space(agent).contains(o), agent
        states = env.true_states()
        assert np.all(np.abs(np.linalg.norm(states[:, dyn.QUAT], axis=1) - 1.0) < 1e-9)
        if not env.agents:
            obs, _ = env.reset()
            continue
        actions = {a: rng.uniform(-0.3, 0.3, 4).astype(np.float32) for a in env.agents}
        obs, rewards, terms, truncs, infos = env.step(actions)
        assert all(type(r) is float and np.isfinite(r) for r in rewards.values())
        assert all(type(t) is bool for t in [*terms.values(), *truncs.values()])
        steps += 1


def test_truncation_at_max_cycles_and_team_end():
    env = formation_env.parallel_env("paper-2", max_cycles=30)
    pols = make_pd_policies(env)
    obs, _ = env.reset(seed=0)
    for k in range(30):
        obs, rewards, terms, truncs, infos = env.step({a: pols[a](obs[a]) for a in env.agents})
        if k < 29:
            assert env.agents == env.possible_agents and not any(truncs.values())
    assert all(truncs.values()) and not any(terms.values()) and env.agents == []
    assert set(truncs) == set(env.possible_agents)
    assert env.possible_agents == ["leader", "follower_1", "follower_2"]


def test_collision_and_flip_terminate_the_team():
    env = formation_env.parallel_env("paper-2")
    states = np.tile(dyn.hover_state(), (3, 1))
    states[1, dyn.POS] = [0, 0.35, 0]  # 5 cm outside collision_distance 0.3 m, closing at 2 m/s: 0.25 m after a step
    states[1, dyn.VEL] = [0, -2.0, 0]
    states[2, dyn.POS] = [0, -1, 0]
    env.reset(seed=0, options={"initial_states": states})
    _, _, terms, truncs, infos = env.step({a: np.zeros(4, np.float32) for a in env.agents})
    assert all(terms.values()) and not any(truncs.values()) and infos["leader"]["termination_reason"] == COLLISION_CODE
    states[1, dyn.POS], states[1, dyn.VEL] = [0, 1, 0], 0.0
    states[0, dyn.QUAT] = [np.sin(0.5), 0, 0, np.cos(0.5)]  # 57.3 deg roll, rolling on at 5 rad/s: > 60 deg
    states[0, dyn.OMEGA] = [5.0, 0, 0]
    env.reset(seed=0, options={"initial_states": states})
    _, _, terms, _, infos = env.step({a: np.zeros(4, np.float32) for a in env.agents})
    assert all(terms.values()) and infos["follower_1"]["termination_reason"] == FLIPPED_CODE


def test_terminate_on_disconnect_option():
    env = formation_env.parallel_env("paper-2", terminate_on_disconnect=True)
    states = np.tile(dyn.hover_state(), (3, 1))
    states[1, dyn.POS] = [0, 1, 0]
    states[2, dyn.POS] = [0, -1.6, 0]
    env.reset(seed=0, options={"initial_states": states})
    _, rewards, terms, _, infos = env.step({a: np.zeros(4, np.float32) for a in env.agents})
    assert all(terms.values()) and infos["leader"]["termination_reason"] == DISCONNECTED_CODE
    assert rewards["follower_2"] < -10 + 1e-9  # the disconnect penalty


def test_state_space_and_pickle():
    env = formation_env.parallel_env("paper-2")
    env.reset(seed=0)
    s = env.state()
    assert s.shape == env.state_space.shape and s.dtype == np.float32
    clone = pickle.loads(pickle.dumps(env))
    hover = {a: np.zeros(4, np.float32) for a in env.agents}
    a, b = env.step(hover), clone.step(hover)
    assert same(a, b)


def test_env_imports_without_optional_dependencies():
    import subprocess
    import sys

    code = (
        "import sys\n"
        "for name in ('casadi', 'torch', 'stable_baselines3', 'matplotlib', 'baselines'):\n"
        "    sys.modules[name] = None  # importing any of them now raises ImportError\n"
        "import numpy as np, formation_env\n"
        "env = formation_env.parallel_env('paper-2')\n"
        "env.reset(seed=0)\n"
        "env.step({a: np.zeros(4, np.float32) for a in env.agents})\n"
        "print('ok')\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0 and result.stdout.strip() == "ok", result.stderr[-2000:]
