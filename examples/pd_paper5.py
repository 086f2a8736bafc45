"""The simple PD baseline on paper-5: prints the formation error, saves a plot and a GIF.

Run: python examples/pd_paper5.py   (add --short for a 5 s flight)
"""

import sys
from pathlib import Path

import formation_env
from baselines import plots
from baselines.pd import make_pd_policies
from baselines.rollout import run_episode
from formation_env.rendering import save_video

short = "--short" in sys.argv
out = Path("out/examples")
env = formation_env.parallel_env("paper-5", max_cycles=100 if short else 800, render_mode="rgb_array")
policies = make_pd_policies(env)  # each policy sees only its own agent's observation
frames = []


def grab_frame(_step: int) -> None:
    if round(env.time / env.scenario.delta) % 4 == 0:  # every 4th step: 5 frames/s
        frames.append(env.render())


trajectory = run_episode(env, policies, seed=0, progress=grab_frame)
print(f"time to formation: {trajectory.time_to_formation():.2f} s, "
      f"final RMS formation error: {100 * trajectory.final_rms_error():.2f} cm")
print("wrote", plots.plot_xy(trajectory, out / "pd_paper5_xy.png"))
print("wrote", save_video(frames, out / "pd_paper5.gif", fps=5))
env.close()
