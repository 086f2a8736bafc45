"""Seed ranges of the imitation data: every seed used for demonstrations or DAgger rollouts is below
``TRAINING_SEED_LIMIT`` (1_000_000), where the evaluation seeds of ``formation-env evaluate`` and the suite start
(``EVAL_SEED_BASE`` of ``baselines.seeds`` on main). Episode i of a demonstration run has seed ``seed + i`` (the same
seeds in every condition, like the suite), DAgger's rollouts of iteration k use ``DAGGER_SEED_BASE + 10_000 k + ...``.
"""

from __future__ import annotations

DEMO_SEED_BASE = 200_000
"""Default first seed of ``formation-env demos``."""
DAGGER_SEED_BASE = 300_000
"""First seed of DAgger's rollouts (``formation-env imitate --algorithm dagger``)."""
TRAINING_SEED_LIMIT = 1_000_000
"""Training-range seeds are below this; evaluation seeds start here."""


def check_training_seeds(first: int, count: int, what: str = "seed") -> None:
    """``ValueError`` unless ``first .. first + count - 1`` are non-negative and below ``TRAINING_SEED_LIMIT``."""
    if isinstance(first, bool) or not isinstance(first, int) or first < 0:
        raise ValueError(f"{what} must be a non-negative integer, got {first!r}")
    if first + count > TRAINING_SEED_LIMIT:
        raise ValueError(f"{what}s {first} .. {first + count - 1} reach the evaluation seeds (from "
                         f"{TRAINING_SEED_LIMIT}); use training-range seeds below {TRAINING_SEED_LIMIT}")
