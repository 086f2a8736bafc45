"""Fly the shipped PPO follower policy on paper-2 (PD leader) and save a plot of the formation.

Run: python examples/fly_shipped_ppo.py   (add --short for a 5 s flight)
"""

import sys
from pathlib import Path

import formation_env
from baselines import plots
from baselines.ppo.policy import make_ppo_policies
from baselines.rollout import run_episode

short = "--short" in sys.argv
env = formation_env.parallel_env("paper-2", max_cycles=100 if short else 800)
policies = make_ppo_policies(env, "shipped")  # one shared network drives every follower; the PD leader
trajectory = run_episode(env, policies, seed=0)
print(f"time to formation: {trajectory.time_to_formation():.2f} s, "
      f"final RMS formation error: {100 * trajectory.final_rms_error():.2f} cm, "
      f"follower compute: {1e3 * trajectory.compute_time[:, 1:].mean():.3f} ms/step")
print("wrote", plots.plot_xy(trajectory, Path("out/examples") / "ppo_paper2_xy.png", title="PPO followers, PD leader"))
env.close()
