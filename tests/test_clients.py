"""Optional RL-library clients, each skipped when its package is absent (extras ``[torchrl]``, ``[rllib]``).

TorchRL: ``PettingZooWrapper`` on the env as shipped (no user wrapper) passes ``check_env_specs``; its groups are
``leader`` and ``follower``. RLlib: ``ParallelPettingZooEnv`` rolls out, ``render()`` included.
"""

import numpy as np
import pytest

import formation_env


def test_torchrl_pettingzoo_wrapper_passes_check_env_specs():
    pytest.importorskip("torchrl")
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper
    from torchrl.envs.utils import check_env_specs

    env = PettingZooWrapper(env=formation_env.parallel_env("paper-5", max_cycles=15), return_state=True)
    assert env.group_map == {"leader": ["leader"], "follower": [f"follower_{i}" for i in range(1, 6)]}
    check_env_specs(env, seed=0)
    td = env.rollout(40, break_when_any_done=True)
    assert td["next", "follower", "observation"].shape[-2:] == (5, env.observation_spec["follower", "observation"]
                                                                .shape[-1])
    assert td["next", "done"][-1].all()  # the episode of 15 steps ended
    info = td["next", "follower", "info"]
    assert info["formation_error"].shape[-1] == 5 and info["termination_reason"].dtype.is_floating_point


def test_rllib_parallel_pettingzoo_env_rolls_out_and_renders():
    pytest.importorskip("ray.rllib")
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    env = ParallelPettingZooEnv(formation_env.parallel_env("paper-2", max_cycles=10, render_mode="rgb_array"))
    obs, infos = env.reset(seed=0)
    assert set(obs) == {"leader", "follower_1", "follower_2"}
    frame = env.render()
    assert isinstance(frame, np.ndarray) and frame.dtype == np.uint8 and frame.ndim == 3
    rng = np.random.default_rng(0)
    steps, truncated = 0, {"__all__": False}
    while not truncated["__all__"]:
        steps += 1
        actions = {a: rng.uniform(-0.05, 0.05, 4).astype(np.float32) for a in obs}
        obs, rewards, terminated, truncated, infos = env.step(actions)
        assert all(isinstance(v, (int, float, bool, np.number)) for i in infos.values() for v in i.values())
    assert steps == 10  # max_cycles
    env.close()
