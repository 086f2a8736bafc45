"""``TrainReward``: the shaped training reward of every learner (SB3 followers, RLlib leader and followers).

The env's reward (the negative stage cost, eq. 17) plus an alive bonus, so that crashing early is never the cheapest
way out of a negative-reward episode (the env ends the episode when a quad flips). The evaluation
(``baselines/evaluate.py``) never uses it: it measures the env's infos.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class TrainReward:
    """Training reward of one follower: ``scale * (max(env_reward, -env_clip) + alive_bonus - formation_l1 * ||e||)``,
    and ``-crash_penalty`` more on a real termination (never on a time limit).

    The defaults are the training recipe's (``TrainConfig`` and ``RLlibTrainConfig`` read them from here), so an
    adapter built directly trains on the same reward as ``formation-env train``.

    Attributes:
        env_clip: the env's reward is clipped below at ``-env_clip`` (its speed penalty reaches tens per step
            while a quad falls, which swamps everything else early in training); ``inf`` = no clip.
        alive_bonus: added every step (the env's reward is <= 0, so without it ending early pays).
        formation_l1: weight of the formation error norm ||e|| [1/m] (a sharper pull near the slot than the
            env's squared error).
        crash_penalty: one-off cost of a termination (flip, collision).
        scale: overall factor.
    """

    env_clip: float = 1.0
    alive_bonus: float = 1.0
    formation_l1: float = 1.0
    crash_penalty: float = 50.0
    scale: float = 1.0

    def __call__(self, env_reward: float, formation_error: float, terminated: bool) -> float:
        r = max(env_reward, -self.env_clip) + self.alive_bonus - self.formation_l1 * formation_error
        if terminated:
            r -= self.crash_penalty
        return float(self.scale * r)

    def batch(self, env_reward: np.ndarray, formation_error: np.ndarray, terminated: np.ndarray) -> np.ndarray:
        """``__call__`` over arrays (n,), as float32 (n,) (the same values, rounded to float32)."""
        r = np.maximum(env_reward, -self.env_clip) + self.alive_bonus - self.formation_l1 * formation_error
        r = np.where(terminated, r - self.crash_penalty, r)
        return (self.scale * r).astype(np.float32)

    def as_dict(self) -> dict[str, float]:
        return asdict(self)
