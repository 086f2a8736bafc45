"""Train one PPO policy shared by every follower of paper-2 (the leader flies the PD baseline), then fly it.

Run: python examples/train_ppo.py   (200k steps, about 1-2 minutes; add --short for a few seconds)
200k steps teach the followers to stay up for a while, not yet to hold the formation; the shipped policy takes a few
million (``formation-env train``, see baselines/ppo/shipped/README.md).
"""

import sys

import torch
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecMonitor

import formation_env
from baselines.pd import make_pd_policies
from baselines.ppo.vec_env import SharedFollowerVecEnv
from baselines.rollout import run_episode
from baselines.training.features import FollowerFeatures
from baselines.training.reward import TrainReward

short = "--short" in sys.argv
torch.set_num_threads(1)

# every follower of 2 formations is one slot of the VecEnv (4 slots); the leader is fixed ("pd")
venv = VecMonitor(SharedFollowerVecEnv("paper-2", n_envs=2, leader="pd", reward=TrainReward(formation_l1=1.0),
                                       seed=0))
model = PPO("MlpPolicy", venv, n_steps=1024, batch_size=512, seed=0, device="cpu",
            policy_kwargs={"log_std_init": -2.0})  # a small action std: the quads are stiff
model.learn(4_096 if short else 200_000)

# fly it: the same network for both followers, each fed its own observation
env = formation_env.parallel_env("paper-2", max_cycles=100 if short else 800)
features = FollowerFeatures(env.observation_layout("follower_1"))
policies = {f: (lambda obs: model.predict(features(obs), deterministic=True)[0]) for f in env.possible_agents[1:]}
policies["leader"] = make_pd_policies(env)["leader"]
trajectory = run_episode(env, policies, seed=0)
print(f"after {model.num_timesteps} steps: episode of {len(trajectory.t) - 1} steps "
      f"({trajectory.termination_reason or 'time limit'}), mean formation error "
      f"{100 * trajectory.formation_error.mean():.1f} cm")
