"""PPO follower baselines (stable-baselines3): training adapters, training, saved policies, CLI commands.

* ``baselines.ppo.vec_env``: ``SharedFollowerVecEnv`` (parameter-shared followers as SB3 VecEnv slots, fixed
  leader); ``baselines.ppo.subproc``: the same split over processes; ``baselines.ppo.gym_env``: ``FollowerGymEnv``
  (one follower as a single-agent Gymnasium env). Their reward, features and fixed policies are the training layer's
  (``baselines.training``), shared with RLlib.
* ``baselines.ppo.train``: ``TrainConfig`` and ``train`` (checkpoints, TensorBoard, resume, evaluation callback);
  ``baselines.ppo.fit``: behaviour cloning of an SB3 actor (the warm start, and the imitation students).
* ``baselines.ppo.policy``: ``make_ppo_policies(env, path)`` -> ``{agent: policy}`` from a saved policy
  (``path=None``: the shipped paper-2 policy in ``baselines/ppo/shipped/``).
* ``baselines.ppo.commands``: the ``train`` and ``evaluate`` click commands of ``formation-env``.

Needs the ``train`` extra (stable-baselines3, torch).
"""

from __future__ import annotations

_LAZY = {
    "SharedFollowerVecEnv": "baselines.ppo.vec_env",
    "FollowerGymEnv": "baselines.ppo.gym_env",
    "TrainReward": "baselines.training.reward",
    "TrainConfig": "baselines.ppo.train",
    "train": "baselines.ppo.train",
    "make_ppo_policies": "baselines.ppo.policy",
    "load_policy": "baselines.ppo.policy",
    "SHIPPED_POLICY": "baselines.ppo.policy",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'baselines.ppo' has no attribute {name!r}")
