"""Follower 1's formation error 10 s after it loses 20 % of its thrust (the suite's ``thrust-loss`` condition).

The suite's final RMS error averages the last quarter of a 40 s episode; this asks how soon the follower is back on
its slot: each controller leads itself, the episodes stop at t = 20 s (10 s after the loss at t = 10 s), on the
suite's evaluation seeds 1,000,000 onwards, and the script prints follower 1's error ||chi_hat_FL - chi_FL||
(eq. 16's formation term) at t = 20 s and its maximum over 15-20 s.

    python examples/thrust_loss_recovery.py                       # nmpc-of and nmpc, 20 episodes
    python examples/thrust_loss_recovery.py --controllers nmpc-of --episodes 5
"""

from __future__ import annotations

import argparse

import numpy as np

import formation_env
from baselines import controllers
from baselines.rollout import run_episode
from baselines.seeds import EVAL_SEED_BASE
from baselines.suite import COMMON_OPTIONS, select_conditions

WITHIN_CM = 3.0
"""[cm] Back on the slot: follower 1 within this of it 10 s after the loss."""


def recovery(name: str, episodes: int, max_cycles: int = 400) -> tuple[float, np.ndarray, np.ndarray]:
    """The episodes' end time t = max_cycles delta [s], and per episode follower 1's error at that time and its
    maximum over the last 5 s [cm] (inf for an episode that crashed)."""
    condition = select_conditions("thrust-loss")[0]
    env = formation_env.parallel_env("paper-2", max_cycles=max_cycles, **COMMON_OPTIONS, **condition.options)
    policies = controllers.make_policies(name, env, leader=name)
    delta = env.unwrapped.scenario.delta
    last_5s = int(round(5.0 / delta))
    at_end, worst = [], []
    for seed in range(EVAL_SEED_BASE, EVAL_SEED_BASE + episodes):
        trajectory = run_episode(env, policies, seed=seed)
        error_cm = 100.0 * trajectory.formation_error[:, 0]  # follower 1
        if trajectory.termination_reason:
            error_cm = np.full_like(error_cm, np.inf)  # a crash is never back on its slot
        at_end.append(error_cm[-1])
        worst.append(np.max(error_cm[-last_5s:]))
    env.close()
    return max_cycles * delta, np.array(at_end), np.array(worst)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--controllers", default="nmpc-of,nmpc", help="comma-separated, each leading itself")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--short", action="store_true", help="nmpc-of, one episode of 15 s (smoke test)")
    args = parser.parse_args()
    if args.episodes < 1:
        parser.error(f"--episodes must be at least 1 (got {args.episodes})")
    episodes, max_cycles = (1, 300) if args.short else (args.episodes, 400)
    names = ["nmpc-of"] if args.short else args.controllers.split(",")
    for name in names:
        t_end, at_end, worst = recovery(name, episodes, max_cycles)
        print(f"{name}: follower 1 at t = {t_end:.0f} s: median {np.median(at_end):.2f} cm, max {at_end.max():.2f} cm; "
              f"within {WITHIN_CM:.0f} cm in {(at_end <= WITHIN_CM).sum()} of {episodes} episodes; "
              f"max over the last 5 s {worst.max():.2f} cm")


if __name__ == "__main__":
    main()
