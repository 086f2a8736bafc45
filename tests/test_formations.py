"""Ring and grid formation generators, and a 50-follower formation in both envs."""

import numpy as np
import pytest

import formation_env
from formation_env.formations import grid_offsets, ring_offsets


@pytest.mark.parametrize("n", [1, 2, 5, 12, 50])
def test_ring_offsets_spacing_and_radius(n):
    offsets = np.array(ring_offsets(n, spacing=1.0))
    assert offsets.shape == (n, 3) and np.allclose(offsets[:, 2], 0.0)
    radius = np.linalg.norm(offsets, axis=1)
    assert np.allclose(radius, radius[0]) and radius[0] >= 1.0 - 1e-12
    if n > 1:
        gaps = np.linalg.norm(offsets - np.roll(offsets, 1, axis=0), axis=1)
        assert gaps.min() >= 1.0 - 1e-9  # neighbours at least `spacing` apart
    if n >= 6:
        assert np.allclose(gaps, 1.0)


@pytest.mark.parametrize("n", [1, 8, 24, 50])
def test_grid_offsets_distinct_cells_nearest_first(n):
    offsets = np.array(grid_offsets(n, spacing=0.8))
    assert len({tuple(o) for o in offsets.tolist()}) == n and not np.any(np.all(offsets == 0, axis=1))
    pair = np.linalg.norm(offsets[:, None] - offsets[None], axis=2) + np.eye(n) * 9
    assert pair.min() >= 0.8 - 1e-12
    assert np.all(np.diff(np.linalg.norm(offsets, axis=1)) >= -1e-12)  # nearest cells first


def test_generators_reject_nonsense():
    with pytest.raises(ValueError, match="n_followers"):
        ring_offsets(0)
    with pytest.raises(ValueError, match="spacing"):
        grid_offsets(3, spacing=-1.0)
    with pytest.raises(ValueError, match="radius"):
        ring_offsets(3, radius=float("nan"))


@pytest.mark.parametrize("make", [formation_env.ring_scenario, formation_env.grid_scenario])
def test_fifty_followers_fly_in_parallel_env_and_vector_env_alike(make):
    sc = make(50, max_cycles=20)
    env = formation_env.parallel_env(sc)
    obs, infos = env.reset(seed=3)
    assert len(env.possible_agents) == 51 and all(i["connected"] for i in infos.values())
    venv = formation_env.vector_env(sc, 2, seed=3)
    v_obs, _ = venv.reset()
    assert v_obs["followers"].shape[:2] == (2, 50)
    rng = np.random.default_rng(0)
    for _ in range(20):
        a = rng.uniform(-0.02, 0.02, (51, 4)).astype(np.float32)
        obs, rew, *_ = env.step(dict(zip(env.possible_agents, a)))
        v_obs, v_rew, _, _, v_info = venv.step({"leader": np.stack([a[0], a[0]]),
                                                "followers": np.stack([a[1:], a[1:]])})
        v_obs = v_info.get("final_obs", v_obs)  # the last step ends the episode (autoreset)
        assert v_obs["followers"][0].tobytes() == np.stack([obs[f"follower_{i}"] for i in range(1, 51)]).tobytes()
    assert not env.agents  # ran to the time limit of 20 steps
