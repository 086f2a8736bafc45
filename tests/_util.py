"""Test helpers."""

import numpy as np


def same(a, b) -> bool:
    """Bit-identical comparison of nested dicts / lists / tuples / arrays / scalars (dtype and type included)."""
    if type(a) is not type(b):
        return False
    if isinstance(a, dict):
        return list(a) == list(b) and all(same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()
    if isinstance(a, float):
        return np.float64(a).tobytes() == np.float64(b).tobytes()
    return a == b


def check_acts_from_own_observation(env, policies, seed=0):
    """Assert that each policy's action is a function of its own agent's observation, and that it reads it.

    For every agent: the action from its observation (1) is unchanged when the world is replaced by another one
    (a reset with another seed, then every true state set to NaN, so a policy that reads the env, its state or other
    agents' observations gives another action or NaN), and (2) changes when its own observation changes (bearing /
    range for a follower, the reference velocity and its preview for the leader), so a constant policy fails.
    """
    obs, _ = env.reset(seed=seed)
    for agent, policy in policies.items():
        own = obs[agent].copy()
        reset = getattr(policy, "reset", lambda: None)
        reset()
        first = np.array(policy(own.copy()))
        env.reset(seed=seed + 1)
        env._states[:] = np.nan  # the world is gone; only `own` is left to act on
        reset()
        again = np.array(policy(own.copy()))
        assert np.array_equal(first, again), f"{agent}: action depends on more than its own observation"
        layout = env.observation_layout(agent)
        changed = own.copy()
        if agent == "leader":
            for name in ("v_hat_L", "v_hat_preview"):
                changed[layout.slices[name]] += np.float32(0.03)
        else:
            beta = layout.get(changed, "beta_FL") + np.float32([0.3, 0.2, 0.0])
            changed[layout.slices["beta_FL"]] = beta / np.linalg.norm(beta)
            changed[layout.slices["d_FL"]] *= np.float32(1.2)
        reset()
        assert not np.array_equal(first, np.array(policy(changed))), f"{agent}: action ignores its observation"
        assert first.dtype == np.float32 and env.action_space(agent).contains(first), agent
        env.reset(seed=seed)
