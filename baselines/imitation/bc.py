"""Behaviour cloning into an SB3 ``ActorCriticPolicy``: the student, its loss and its fit.

The student is the actor of an SB3 ``PPO`` model with the follower features of ``baselines.training.features`` as input
(``relative``: 27 features of one follower's own observation) and the normalised action as output, saved in the
self-contained policy format of ``baselines.ppo.policy`` (``save_policy``). So a distilled policy loads wherever a
PPO policy does (``ppo:PATH``, the ``distilled`` controllers, ``formation-env train --init-from``) and runs as the
same numpy actor (``NumpyActor``, a few microseconds a step).

The fit (``fit_policy``, ``baselines.ppo.fit``) minimises the mean squared error between the actor's mean action and
the expert's label over minibatches (Adam), optionally with the critic regressed on (scaled) returns: the
behaviour-cloning warm start of ``formation-env train --bc-samples`` (``baselines.ppo.train.behaviour_clone``) is
this function too.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from baselines.ppo.fit import fit_policy  # noqa: F401  (the student's fit: bc.fit_policy)
from baselines.ppo.policy import NumpyActor, save_policy
from baselines.training.features import POS_SCALE, FollowerFeatures, LeaderFeatures

META_FORMAT = 1
SLOT_ERROR_FLOOR_MAX = 1.0
"""Largest ``slot_error_weights`` floor [m] (beyond it every sample of a formation's size weighs the same)."""


def check_slot_error_floor(floor: float) -> None:
    """``ValueError`` unless ``floor`` is a number in (0, ``SLOT_ERROR_FLOOR_MAX``] [m] (``slot_error_weights``)."""
    if not (isinstance(floor, (int, float)) and not isinstance(floor, bool) and 0.0 < floor <= SLOT_ERROR_FLOOR_MAX):
        raise ValueError(f"slot_error_weights: floor must be in (0, {SLOT_ERROR_FLOOR_MAX}] m, got {floor!r}")


def slot_error_weights(x: np.ndarray, floor: float) -> np.ndarray:
    """Per-sample weights ``1 / max(|e_in|, floor)`` of follower feature rows ``x`` (``relative`` or
    ``relative-leader``: ``e_in``, the follower's own slot error, is their first 3 columns, scaled by ``POS_SCALE``),
    normalised to mean 1: the squared error of a state near its slot counts more, in proportion to how small its
    error is, down to ``floor`` [m] (0 < floor <= 1).

    Why: the NMPC's actions near the slot vary by less than the unweighted student's residual there (at |e| < 1 cm
    the labels' std is 0.0007 in thrust and 0.005 in torque, the residual 0.0009 and 0.007 on the 280k samples of the
    shipped run), so an unweighted fit leaves a steady-state bias that sets the final error; 90 % of the samples
    are within 5 cm, but the fit is dominated by the transients' larger actions."""
    check_slot_error_floor(floor)
    x = np.asarray(x)
    if x.ndim != 2 or x.shape[1] < 3:
        raise ValueError(f"slot_error_weights: follower feature rows (N, F >= 3), got shape {x.shape}")
    e = np.linalg.norm(x[:, 0:3].astype(np.float64), axis=1) * POS_SCALE
    w = 1.0 / np.maximum(e, floor)
    return w / w.mean()


def imitation_loss(actor: Callable[[np.ndarray], np.ndarray], x: np.ndarray, y: np.ndarray) -> float:
    """Mean squared error between the clipped actions ``actor(x)`` and the labels ``y`` (what the runtime policy
    sends, so the hover policy's loss is ``mean(y ** 2)``)."""
    return float(np.mean((np.clip(actor(np.asarray(x)), -1.0, 1.0) - np.asarray(y)) ** 2))


def make_student(features: FollowerFeatures | LeaderFeatures, net_arch: Sequence[int] = (128, 128),
                 activation: str = "tanh",
                 seed: int = 0) -> Any:
    """An SB3 ``PPO`` model (the defaults of ``TrainConfig`` but ``net_arch`` / ``activation``) whose actor is the
    student: observation space ``features.space``, action box [-1, 1]^4. Its env is a placeholder with those spaces
    (a model must have one); training or fine-tuning binds a real one (``PPO.load(..., env=...)``)."""
    import gymnasium
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    from baselines.ppo.train import TrainConfig, _policy_kwargs

    cfg = TrainConfig(net_arch=list(net_arch), activation=activation, seed=seed)

    class Spaces(gymnasium.Env):
        observation_space = features.space
        action_space = gymnasium.spaces.Box(-1.0, 1.0, (4,), np.float32)

        def reset(self, *, seed=None, options=None):
            return np.zeros(features.size, np.float32), {}

        def step(self, action):
            return np.zeros(features.size, np.float32), 0.0, True, False, {}

    return PPO("MlpPolicy", DummyVecEnv([Spaces]), n_steps=cfg.n_steps, batch_size=cfg.batch_size,
               policy_kwargs=_policy_kwargs(cfg), seed=seed, device="cpu")


def numpy_actor(model: Any) -> NumpyActor:
    """The student's deterministic actor in numpy (what the saved policy runs)."""
    return NumpyActor(model.policy)


def save_student(model: Any, path: str | Path, scenario: str, leader: str, features: str, activation: str,
                 training: dict, agent: str = "follower") -> Path:
    """Save the student as a policy file of ``baselines.ppo.policy`` (metadata ``imitation``: how it was trained;
    ``agent``: ``"follower"`` or ``"leader"``, the policy of ``baselines.imitation.team``)."""
    from baselines.ppo.train import TrainConfig

    net_arch = [m.out_features for m in model.policy.mlp_extractor.policy_net if hasattr(m, "out_features")]
    meta = {"format": META_FORMAT, "agent": agent, "features": features, "scenario": scenario, "leader": leader,
            "timesteps": 0, "normalize_obs": False, "clip_obs": 10.0, "imitation": training}
    if agent == "follower":  # the settings a PPO fine-tune of it starts from (TrainConfig trains followers)
        meta["train_config"] = asdict(TrainConfig(scenario=scenario, net_arch=net_arch, features=features,
                                                  activation=activation))
    return save_policy(model, path, meta)
