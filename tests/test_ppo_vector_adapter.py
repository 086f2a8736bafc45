"""The SB3 adapter on vector_env: env_method once, subprocess get_attr per worker, one reward definition, resume with
VecNormalize keeps its count."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import formation_env  # noqa: E402
from baselines.ppo.subproc import SubprocSharedFollowerVecEnv  # noqa: E402
from baselines.ppo.train import TrainConfig  # noqa: E402
from baselines.ppo.vec_env import SharedFollowerVecEnv  # noqa: E402
from baselines.training.reward import TrainReward  # noqa: E402


def test_env_method_is_called_once_not_once_per_slot():
    venv = SharedFollowerVecEnv("paper-5", n_envs=2, leader="hover", seed=0)
    calls = []
    venv.venv.ping = lambda x: calls.append(x) or x * 2
    assert venv.env_method("ping", 21) == [42] * 10
    assert calls == [21]
    assert venv.env_method("ping", 1, indices=[3, 7]) == [2, 2] and calls == [21, 1]
    assert venv.get_attr("max_cycles", indices=[0]) == [800]


def test_subprocess_get_attr_and_env_method_ask_the_worker_of_each_slot():
    sub = SubprocSharedFollowerVecEnv("paper-2", n_envs=4, n_workers=2, leader="hover", seed=30)
    try:
        assert sub.get_attr("base_seed") == [30, 30, 30, 30, 32, 32, 32, 32]  # worker 1 holds formations 2, 3
        assert sub.get_attr("base_seed", indices=[5, 1]) == [32, 30]
        sub.reset()
        steps = sub.env_method("true_states", indices=[0, 6])
        assert steps[0].shape == (2, 3, 13) and not np.array_equal(steps[0], steps[1])
        with pytest.raises(AttributeError):
            sub.get_attr("no_such_attribute")
    finally:
        sub.close()


def test_train_reward_defaults_are_the_training_recipe():
    assert TrainConfig().reward() == TrainReward()
    assert TrainReward().formation_l1 == 1.0 and TrainReward().crash_penalty == 50.0


def test_batched_reward_equals_the_scalar_one():
    reward = TrainReward(env_clip=0.5, scale=2.0)
    rng = np.random.default_rng(0)
    env_r, err = -rng.exponential(0.5, 50), rng.uniform(0, 0.3, 50)
    term = rng.random(50) < 0.3
    expected = np.array([reward(a, b, c) for a, b, c in zip(env_r, err, term)], dtype=np.float32)
    assert reward.batch(env_r, err, term).tobytes() == expected.tobytes()


def test_rewards_and_terminal_observations_match_the_parallel_env():
    """Slot rewards are TrainReward of the parallel env's follower rewards, also in the step that ends an episode."""
    reward = TrainReward()
    venv = SharedFollowerVecEnv("paper-2", n_envs=1, leader="hover", max_cycles=4, seed=3, reward=reward)
    env = formation_env.parallel_env("paper-2", max_cycles=4)
    venv.reset()
    env.reset(seed=3)
    a = np.full((2, 4), 0.01, np.float32)
    for _ in range(4):
        _, rewards, dones, infos = venv.step(a)
        _, rew, term, _, info = env.step({"leader": np.zeros(4, np.float32), "follower_1": a[0], "follower_2": a[1]})
        expected = [reward(rew[f], info[f]["formation_error"], term[f]) for f in ("follower_1", "follower_2")]
        assert rewards.tolist() == np.array(expected, np.float32).tolist()
    assert dones.all() and infos[0]["termination_reason"] == 0 and infos[1]["TimeLimit.truncated"] is True


def test_resume_with_normalize_obs_restores_the_running_count(tmp_path):
    from baselines.ppo.policy import read_meta
    from baselines.ppo.train import train

    cfg = dict(n_envs=1, n_steps=256, batch_size=256, n_epochs=1, max_cycles=60, checkpoint_every=512,
               eval_every=100_000, eval_episodes=1, normalize_obs=True)
    run = tmp_path / "norm"
    first = train(TrainConfig(timesteps=512, **cfg), run, progress_bar=False, log=lambda *_: None)
    count_first = read_meta(first)["obs_norm"]["count"]
    assert count_first > 500  # 2 slots x 256 steps (+ the reset)
    final = train(TrainConfig(timesteps=1024, **cfg), run, resume=True, progress_bar=False, log=lambda *_: None)
    count_final = read_meta(final)["obs_norm"]["count"]
    assert count_final == pytest.approx(count_first + 512 + 2, abs=4)  # continued, not restarted from ~0
