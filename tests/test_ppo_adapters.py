"""The PPO training adapters: checkers, truncation / terminal observations, seeding, features."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import formation_env  # noqa: E402
from baselines.ppo.gym_env import FollowerGymEnv  # noqa: E402
from baselines.ppo.vec_env import SharedFollowerVecEnv  # noqa: E402
from baselines.training.features import FollowerFeatures  # noqa: E402
from baselines.training.reward import TrainReward  # noqa: E402


@pytest.mark.parametrize("leader", ["hover", "pd"])
def test_single_agent_wrapper_passes_sb3_check_env(leader):
    from stable_baselines3.common.env_checker import check_env

    env = FollowerGymEnv("paper-2", leader=leader, others=leader, max_cycles=50)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no warnings either
        check_env(env, warn=True)


def test_single_agent_wrapper_passes_gymnasium_check_env():
    from gymnasium.utils.env_checker import check_env

    env = FollowerGymEnv("paper-2", follower="follower_2", leader="pd", others="pd", max_cycles=50)
    check_env(env, skip_render_check=True)
    env_raw = FollowerGymEnv("paper-5", follower="follower_3", features="raw", reward=None, max_cycles=30)
    check_env(env_raw, skip_render_check=True)


def test_single_agent_wrapper_episode_and_reward():
    env = FollowerGymEnv("paper-2", leader="pd", others="pd", max_cycles=7, reward=None)
    obs, info = env.reset(seed=3)
    assert obs.dtype == np.float32 and env.observation_space.contains(obs)
    steps = 0
    while True:
        obs, r, term, trunc, info = env.step(np.zeros(4, np.float32))
        steps += 1
        assert type(r) is float and type(term) is bool and type(trunc) is bool
        if term or trunc:
            break
    assert steps == 7 and trunc and not term
    with pytest.raises(RuntimeError):
        env.step(np.zeros(4, np.float32))
    with pytest.raises(ValueError, match="follower must be one of"):
        FollowerGymEnv("paper-2", follower="leader")


def _features_after(seed: int, steps: int, max_cycles: int) -> np.ndarray:
    """Features of both followers after ``steps`` hover steps of a fresh env (hover leader), for comparison."""
    env = formation_env.parallel_env("paper-2", max_cycles=max_cycles)
    feats = FollowerFeatures(env.observation_layout("follower_1"))
    obs, _ = env.reset(seed=seed)
    for _ in range(steps):
        obs, *_ = env.step({a: np.zeros(4, np.float32) for a in env.agents})
    return feats(np.stack([obs["follower_1"], obs["follower_2"]]))


def test_vecenv_time_limit_sets_truncated_and_terminal_observation():
    venv = SharedFollowerVecEnv("paper-2", n_envs=2, leader="hover", max_cycles=5, seed=10)
    assert venv.num_envs == 4
    first = venv.reset()
    np.testing.assert_array_equal(first[:2], _features_after(10, 0, 5))
    np.testing.assert_array_equal(first[2:], _features_after(11, 0, 5))
    zeros = np.zeros((4, 4), np.float32)
    for _ in range(4):
        obs, rewards, dones, infos = venv.step(zeros)
        assert not dones.any()
        assert all("TimeLimit.truncated" not in i and "terminal_observation" not in i for i in infos)
    obs, rewards, dones, infos = venv.step(zeros)
    assert dones.all()
    assert all(i["TimeLimit.truncated"] is True for i in infos)
    terminal = np.stack([i["terminal_observation"] for i in infos])
    np.testing.assert_array_equal(terminal[:2], _features_after(10, 5, 5))
    np.testing.assert_array_equal(terminal[2:], _features_after(11, 5, 5))
    # the returned observation is the first of the next episode, not the terminal one
    assert not np.array_equal(obs, terminal)
    assert obs.dtype == np.float32 and rewards.dtype == np.float32 and dones.dtype == bool
    assert all(venv.observation_space.contains(o) for o in obs)


def test_vecenv_crash_is_terminal_not_truncated():
    venv = SharedFollowerVecEnv("paper-2", n_envs=1, leader="hover", max_cycles=800, seed=0)
    venv.reset()
    roll = np.tile(np.array([0.0, 1.0, 0.0, 0.0], np.float32), (2, 1))  # full roll torque: flips within steps
    for _ in range(50):
        obs, rewards, dones, infos = venv.step(roll)
        if dones.any():
            break
    assert dones.all(), "a quad driven by full roll torque should flip and end the team's episode"
    assert all(i["TimeLimit.truncated"] is False for i in infos)
    assert all(i["termination_reason"] == formation_env.TERMINATION_REASONS.index("flipped") for i in infos)
    assert all(i["terminal_observation"].shape == (venv.features.size,) for i in infos)


def test_vecenv_seeding_is_reproducible_and_seed_method_works():
    def rollout(venv, n=30):
        out = [venv.reset()]
        rng = np.random.default_rng(0)
        for _ in range(n):
            out.append(venv.step(rng.uniform(-0.05, 0.05, (venv.num_envs, 4)).astype(np.float32))[0])
        return np.stack(out)

    a = rollout(SharedFollowerVecEnv("paper-2", n_envs=2, leader="pd", seed=5))
    b = rollout(SharedFollowerVecEnv("paper-2", n_envs=2, leader="pd", seed=5))
    np.testing.assert_array_equal(a, b)
    c = SharedFollowerVecEnv("paper-2", n_envs=2, leader="pd", seed=99)
    seeds = c.seed(5)
    assert list(seeds) == [5, 5, 6, 6]
    np.testing.assert_array_equal(rollout(c), a)
    assert not np.array_equal(rollout(SharedFollowerVecEnv("paper-2", n_envs=2, leader="pd", seed=6)), a)


def test_subprocess_vecenv_matches_in_process():
    from baselines.ppo.subproc import SubprocSharedFollowerVecEnv

    local = SharedFollowerVecEnv("paper-2", n_envs=2, leader="pd", max_cycles=6, seed=4)
    sub = SubprocSharedFollowerVecEnv("paper-2", n_envs=2, n_workers=2, leader="pd", max_cycles=6, seed=4)
    try:
        assert sub.num_envs == local.num_envs == 4
        np.testing.assert_array_equal(sub.reset(), local.reset())
        rng = np.random.default_rng(1)
        for _ in range(6):
            a = rng.uniform(-0.05, 0.05, (4, 4)).astype(np.float32)
            o1, r1, d1, i1 = local.step(a)
            o2, r2, d2, i2 = sub.step(a)
            np.testing.assert_array_equal(o1, o2)
            np.testing.assert_array_equal(r1, r2)
            np.testing.assert_array_equal(d1, d2)
        assert all(i["TimeLimit.truncated"] for i in i2)
        np.testing.assert_array_equal(np.stack([i["terminal_observation"] for i in i1]),
                                      np.stack([i["terminal_observation"] for i in i2]))
        assert sub.timers["env_step"] > 0
    finally:
        sub.close()


def test_vecenv_trains_with_sb3_under_nan_check():
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecCheckNan, VecMonitor

    torch.set_num_threads(1)
    venv = VecCheckNan(VecMonitor(SharedFollowerVecEnv("paper-2", n_envs=1, leader="pd", max_cycles=40, seed=0)),
                       raise_exception=True)
    model = PPO("MlpPolicy", venv, n_steps=128, batch_size=128, n_epochs=1, seed=0, device="cpu",
                policy_kwargs={"log_std_init": -2.0})
    model.learn(512)
    assert model.num_timesteps >= 512
    assert venv.get_attr("max_cycles") == [40, 40]


def test_supersuit_chain_drops_time_limit_truncated():
    """Why the project has its own adapter: SuperSuit's SB3 chain loses ``TimeLimit.truncated`` (pitfall B)."""
    ss = pytest.importorskip("supersuit")
    env = ss.pad_observations_v0(formation_env.parallel_env("paper-2", max_cycles=3))
    venv = ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(env), 1, num_cpus=0, base_class="stable_baselines3")
    venv.reset()
    for _ in range(3):
        _, _, dones, infos = venv.step(np.zeros((3, 4), np.float32))
    assert dones.all()
    assert all("terminal_observation" in i for i in infos)
    assert not any(i.get("TimeLimit.truncated") for i in infos), (
        "SuperSuit now reports TimeLimit.truncated; update the note in baselines/ppo/vec_env.py")


def test_train_reward():
    r = TrainReward(env_clip=1.0, alive_bonus=1.0, formation_l1=2.0, crash_penalty=5.0)
    assert r(-0.5, 0.1, False) == pytest.approx(0.3)
    assert r(-40.0, 0.0, False) == pytest.approx(0.0)
    assert r(-0.5, 0.1, True) == pytest.approx(-4.7)


def test_relative_features_from_local_observation():
    env = formation_env.parallel_env("paper-2")
    obs, infos = env.reset(seed=1)
    layout = env.observation_layout("follower_1")
    feats = FollowerFeatures(layout)
    f = feats(obs["follower_1"])
    assert f.shape == (feats.size,) and f.dtype == np.float32
    # e_body is the reward's formation error (eq. 9b), scaled by 0.25 m
    assert np.linalg.norm(f[3:6]) * 0.25 == pytest.approx(infos["follower_1"]["formation_error"], abs=1e-5)
    # at level attitude the inertial error is the follower's offset from its slot
    pos = env.positions()
    slot = pos[0] - env.scenario.chi_hat_FL_array[0]
    np.testing.assert_allclose(f[0:3] * 0.25, pos[1] - slot, atol=1e-5)
    batch = feats(np.stack([obs["follower_1"], obs["follower_2"]]))
    np.testing.assert_array_equal(batch[0], f)
    with pytest.raises(ValueError, match="unknown feature set"):
        FollowerFeatures(layout, "bogus")
    with pytest.raises(ValueError, match="entries"):
        feats(np.zeros(3))


def test_relative_leader_features_add_the_broadcast_leader_attitude_and_rates():
    """``relative-leader`` = ``relative`` and the broadcast w_q_L (sign fixed, w >= 0) and w_omega_L of eq. 8, read
    from the follower's own observation (a leader that rolls and spins, so the entries are not the hover ones)."""
    env = formation_env.parallel_env("paper-2")
    obs, _ = env.reset(seed=1)
    for _ in range(3):
        actions = {a: np.zeros(4, np.float32) for a in env.agents}
        actions["leader"] = np.array([0.0, 0.3, -0.2, 0.4], np.float32)
        obs, *_ = env.step(actions)
    layout = env.observation_layout("follower_1")
    plain, aware = FollowerFeatures(layout), FollowerFeatures(layout, "relative-leader")
    o = obs["follower_1"].copy()
    o[layout.slices["w_q_L"]] *= -1.0  # the same attitude with the other sign
    f = aware(o)
    assert aware.size == 34 and f.shape == (34,) and aware.space.shape == (34,)
    np.testing.assert_array_equal(f[:27], plain(o))
    q_l = obs["follower_1"][layout.slices["w_q_L"]]
    np.testing.assert_allclose(f[27:31], q_l if q_l[3] >= 0 else -q_l, atol=1e-7)
    omega_l = obs["follower_1"][layout.slices["w_omega_L"]]
    assert np.abs(omega_l).max() > 1e-3
    np.testing.assert_allclose(f[31:34], omega_l, atol=1e-7)
    np.testing.assert_array_equal(aware(np.stack([o, o]))[1], f)
    # non-finite and huge broadcast entries: NaN -> 0, beyond +-CLIP -> +-CLIP, as every feature
    odd = np.stack([o, o])
    odd[0, layout.slices["w_q_L"]] = [np.nan, np.inf, -np.inf, -0.5]
    odd[1, layout.slices["w_omega_L"]] = [np.nan, 1e9, -np.inf]
    g = aware(odd)
    np.testing.assert_array_equal(g[0, 27:31], [-0.0, -10.0, 10.0, 0.5])  # sign fixed (w < 0), then clipped
    np.testing.assert_array_equal(g[1, 31:34], [0.0, 10.0, -10.0])
    assert np.isfinite(g).all()

def test_vecenv_reward_of_a_running_formation_when_another_one_ends():
    """The shaped reward's formation-error term of a formation that goes on uses its own error of the step, not the
    zero rows that ``final_info`` holds for the formations that did not end."""
    from baselines.training.reward import TrainReward

    venv = SharedFollowerVecEnv("paper-2", n_envs=2, leader="hover", max_cycles=800, seed=0)
    venv.reset()
    roll = np.zeros((4, 4), np.float32)
    roll[:2, 1] = 1.0  # formation 0 flips, formation 1 hovers on
    for _ in range(50):
        obs, rewards, dones, infos = venv.step(roll)
        if dones.any():
            break
    assert dones[:2].all() and not dones[2:].any()
    world = venv.venv.world
    error = world.metrics[1, 1, 1:]  # formation 1's followers' formation error of this step (it was not reset)
    expected = TrainReward().batch(-world.metrics[1, 0, 1:], error, np.zeros(2, dtype=bool))
    assert error.min() > 0.01
    np.testing.assert_allclose(rewards[2:], expected, rtol=1e-6)
