"""The paper's NMPC leader and followers in closed loop on paper-2, with their solve statistics.

Run: python examples/nmpc_closed_loop.py   (add --short for a 5 s flight)
"""

import sys

import numpy as np

import formation_env
from baselines.nmpc import make_policies

env = formation_env.parallel_env("paper-2", max_cycles=100 if "--short" in sys.argv else 800)
policies = make_policies(env)  # each policy acts from its own agent's observation only
observations, infos = env.reset(seed=0)
solve_ms = {agent: [] for agent in env.possible_agents}
while env.agents:
    actions = {agent: policies[agent](observations[agent]) for agent in env.agents}
    observations, rewards, terminations, truncations, infos = env.step(actions)
    for agent in solve_ms:
        solve_ms[agent].append(1e3 * policies[agent].last_stats["solve_time"])
for agent, times in solve_ms.items():
    print(f"{agent:11s} solve median {np.median(times):.2f} ms, max {np.max(times):.2f} ms, "
          f"fallbacks {policies[agent].last_stats['fallbacks']}, final formation error "
          f"{100 * infos[agent]['formation_error']:.2f} cm")
