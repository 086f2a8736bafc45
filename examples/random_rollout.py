"""Random actions in the paper-2 formation: the PettingZoo parallel loop. Run: python examples/random_rollout.py"""

import sys

import numpy as np

import formation_env

steps = 50 if "--short" in sys.argv else 2000
env = formation_env.parallel_env("paper-2", max_cycles=400)
observations, infos = env.reset(seed=0)
rng = np.random.default_rng(0)
episodes, total = 1, {a: 0.0 for a in env.possible_agents}
for _ in range(steps):
    # small random actions around hover (0): full-box random torques flip a quad within a few steps
    actions = {agent: rng.uniform(-0.1, 0.1, 4).astype(np.float32) for agent in env.agents}
    observations, rewards, terminations, truncations, infos = env.step(actions)
    for agent, reward in rewards.items():
        total[agent] += reward
    if not env.agents:  # the team ends together
        code = infos["leader"]["termination_reason"]  # an int; TERMINATION_REASONS names it
        print("episode ended:", formation_env.TERMINATION_REASONS[code] or "time limit")
        observations, infos = env.reset()
        episodes += 1
env.close()
print(f"{steps} steps, {episodes} episode(s); summed rewards:", {a: round(r, 1) for a, r in total.items()})
