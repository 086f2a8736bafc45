"""Robustness conditions as env options: the NMPC leader with NMPC, robust PPO and PD followers under wind, a heavier
airframe and a follower failure, on the same seed. Prints one line per condition and controller.

Run: python examples/robustness_conditions.py   (add --short for 5 s flights; the failure then comes at 2 s)

The full comparison is ``formation-env evaluate --suite robustness`` (README, "Robustness suite").
"""

import sys

import formation_env
from baselines.evaluate import episode_metrics, make_policies, parse_controllers
from baselines.rollout import run_episode

short = "--short" in sys.argv
steps = 100 if short else 400
failure_time = 2.0 if short else 10.0
conditions = {
    "nominal": {},
    "wind": {"wind_force": (0.15, 0.0, 0.0), "wind_gust_std": 0.1},  # [N]: a steady breeze and gusts
    "followers +20 % mass": {"mass_scale": 1.2, "airframe_leader": False},  # the controllers keep the nominal model
    "follower 1 fails": {"failure_follower": 1, "failure_time": failure_time},  # it falls and leaves env.agents
}
for name, options in conditions.items():
    env = formation_env.parallel_env("paper-2", max_cycles=steps, ground=True, **options)
    for spec in parse_controllers("nmpc,ppo-robust,pd"):
        trajectory = run_episode(env, make_policies(env, spec, leader="nmpc"), seed=0)
        m = episode_metrics(trajectory, env, seed=0)
        left = [a for a, still in zip(env.possible_agents[1:], trajectory.team()[-1]) if not still]
        print(f"{name:22s} {spec.label:11s} reached {m.reached!s:5s} final RMS {100 * m.final_rms:6.2f} cm  "
              f"crashed {m.termination_reason or 'no':8s} left the team: {left or 'none'}")
