"""Behaviour cloning into an SB3 ``ActorCriticPolicy``: the student, its loss and its fit.

The student is the actor of an SB3 ``PPO`` model with the follower features of ``baselines.ppo.features`` as input
(``relative``: 27 features of one follower's own observation) and the normalised action as output, saved in the
self-contained policy format of ``baselines.ppo.policy`` (``save_policy``). So a distilled policy loads wherever a
PPO policy does (``ppo:PATH``, the ``distilled`` controllers, ``formation-env train --init-from``) and runs as the
same numpy actor (``NumpyActor``, a few microseconds a step).

The fit (``fit_policy``) minimises the mean squared error between the actor's mean action and the expert's label
over minibatches (Adam), optionally with the critic regressed on (scaled) returns: the behaviour-cloning warm start
of ``formation-env train --bc-samples`` (``baselines.ppo.train.behaviour_clone``) is this function too.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from baselines.ppo.features import FollowerFeatures
from baselines.ppo.policy import NumpyActor, save_policy

META_FORMAT = 1
LABEL_SCALE_FLOOR = 1e-3
"""Smallest per-action scale of ``fit_policy(standardize=True)`` (a label of near-constant value is not blown up)."""


def fit_policy(policy: Any, x: np.ndarray, y: np.ndarray, returns: np.ndarray | None = None, epochs: int = 30,
               batch_size: int = 512, learning_rate: float = 1e-3, seed: int = 0, value_weight: float = 0.1,
               log: Callable[[str], None] | None = print, tag: str = "bc",
               standardize: bool = False) -> dict[str, float]:
    """Fit ``policy``'s actor mean to the labels ``y`` (N, 4) on features ``x`` (N, F) (and its critic to
    ``returns`` (N,) if given, scaled by their std, weight ``value_weight``); returns the last epoch's action MSE.

    Minibatches of ``batch_size`` in an order drawn from a torch generator seeded with ``seed``; Adam with
    ``learning_rate``. ``standardize``: fit the standardised labels ``(y - mu) / s`` (per action, over the data)
    and fold ``mu``, ``s`` into the action head afterwards, so the policy is unchanged in form; the expert's actions
    are small near hover (the NMPC's thrust varies by ~0.01), below what Adam resolves on the raw scale. Raises
    ``ValueError`` on mismatched or empty inputs.
    """
    import torch

    x = np.asarray(x, dtype=np.float32)
    y = np.asarray(y, dtype=np.float32)
    if x.ndim != 2 or y.ndim != 2 or len(x) != len(y) or len(x) == 0:
        raise ValueError(f"fit_policy: features (N, F) and labels (N, A) with N > 0, got {x.shape} and {y.shape}")
    if returns is not None and np.shape(returns) != (len(x),):
        raise ValueError(f"fit_policy: returns must have shape ({len(x)},), got {np.shape(returns)}")
    if isinstance(epochs, bool) or not isinstance(epochs, int) or epochs < 1:
        raise ValueError(f"fit_policy: epochs must be an integer >= 1, got {epochs!r}")
    head = policy.action_net
    if standardize:
        mu = y.mean(axis=0).astype(np.float64)
        scale = np.maximum(y.std(axis=0).astype(np.float64), LABEL_SCALE_FLOOR)
        y = ((y - mu) / scale).astype(np.float32)
        _affine_head(head, 1.0 / scale, -mu / scale)  # the head now predicts the standardised labels
    xt = torch.as_tensor(x, dtype=torch.float32)
    yt = torch.as_tensor(y, dtype=torch.float32)
    gt = None if returns is None else torch.as_tensor(returns, dtype=torch.float32)
    g_scale = None if gt is None else float(gt.std() + 1e-6)
    opt = torch.optim.Adam(policy.parameters(), lr=learning_rate)
    gen = torch.Generator().manual_seed(seed)
    n = len(xt)
    total = 0.0
    for epoch in range(epochs):
        perm = torch.randperm(n, generator=gen)
        total = 0.0
        for i in range(0, n, batch_size):
            idx = perm[i : i + batch_size]
            feats = policy.extract_features(xt[idx], policy.pi_features_extractor)
            mean = policy.action_net(policy.mlp_extractor.forward_actor(feats))
            loss_pi = torch.mean((mean - yt[idx]) ** 2)
            loss = loss_pi
            if gt is not None:
                value = policy.value_net(policy.mlp_extractor.forward_critic(feats)).squeeze(-1)
                loss_v = torch.mean(((value - gt[idx]) / g_scale) ** 2)
                loss = loss_pi + value_weight * loss_v
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss_pi.detach()) * len(idx)
        if log is not None and (epoch == epochs - 1 or epoch % 10 == 0):
            log(f"[{tag}] epoch {epoch + 1}/{epochs}: action MSE {total / n:.2e}"
                + (" (standardised)" if standardize else ""))
    if standardize:
        _affine_head(head, scale, mu)  # back to actions: s * out + mu
        total *= float(np.mean(scale ** 2))  # approximately, for the log; imitation_loss gives the exact figure
    return {"samples": n, "action_mse": total / n}


def _affine_head(head: Any, gain: np.ndarray, offset: np.ndarray) -> None:
    """Replace the linear head ``W h + b`` by ``gain * (W h + b) + offset`` (per output), in place."""
    import torch

    with torch.no_grad():
        g = torch.as_tensor(gain, dtype=head.weight.dtype)
        head.weight.mul_(g[:, None])
        head.bias.mul_(g).add_(torch.as_tensor(offset, dtype=head.bias.dtype))


def imitation_loss(actor: Callable[[np.ndarray], np.ndarray], x: np.ndarray, y: np.ndarray) -> float:
    """Mean squared error between the clipped actions ``actor(x)`` and the labels ``y`` (what the runtime policy
    sends, so the hover policy's loss is ``mean(y ** 2)``)."""
    return float(np.mean((np.clip(actor(np.asarray(x)), -1.0, 1.0) - np.asarray(y)) ** 2))


def make_student(features: FollowerFeatures, net_arch: Sequence[int] = (128, 128), activation: str = "tanh",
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
                 training: dict) -> Path:
    """Save the student as a policy file of ``baselines.ppo.policy`` (metadata ``imitation``: how it was trained)."""
    from baselines.ppo.train import TrainConfig

    net_arch = [m.out_features for m in model.policy.mlp_extractor.policy_net if hasattr(m, "out_features")]
    meta = {"format": META_FORMAT, "features": features, "scenario": scenario, "leader": leader, "timesteps": 0,
            "normalize_obs": False, "clip_obs": 10.0, "imitation": training,
            "train_config": asdict(TrainConfig(scenario=scenario, net_arch=net_arch, features=features,
                                                activation=activation))}
    return save_policy(model, path, meta)
