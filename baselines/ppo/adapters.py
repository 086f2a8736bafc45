"""The SB3 training adapters under their first import path. They live by concept: ``baselines.ppo.vec_env``
(``SharedFollowerVecEnv``), ``baselines.ppo.subproc`` (``SubprocSharedFollowerVecEnv``), ``baselines.ppo.gym_env``
(``FollowerGymEnv``), and, shared with the RLlib path, ``baselines.training`` (``TrainReward``, the fixed policies,
the batched leader)."""

from baselines.controllers import HoverPolicy
from baselines.ppo.gym_env import FollowerGymEnv
from baselines.ppo.subproc import SubprocSharedFollowerVecEnv
from baselines.ppo.vec_env import SharedFollowerVecEnv
from baselines.training.fixed import fixed_policy_names, make_fixed_policies
from baselines.training.leaders import BatchedLeader, batched_leader
from baselines.training.reward import TrainReward

__all__ = ["BatchedLeader", "FollowerGymEnv", "HoverPolicy", "SharedFollowerVecEnv", "SubprocSharedFollowerVecEnv",
           "TrainReward", "batched_leader", "fixed_policy_names", "make_fixed_policies"]
