"""The follower features under their first import path: they live in ``baselines.training.features``, shared with
the RLlib and imitation paths."""

from baselines.training.features import CLIP, FEATURE_SETS, RELATIVE_SIZE, FollowerFeatures

__all__ = ["CLIP", "FEATURE_SETS", "RELATIVE_SIZE", "FollowerFeatures"]
