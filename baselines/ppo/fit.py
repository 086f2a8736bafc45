"""Behaviour cloning of an SB3 ``ActorCriticPolicy``: ``fit_policy`` fits its actor's mean action to labels (and
optionally its critic to returns).

Two users: the warm start of ``formation-env train --bc-samples`` (``baselines.ppo.train.behaviour_clone``, labels
from the PD followers) and the students of ``baselines.imitation`` (labels from the NMPC expert).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

LABEL_SCALE_FLOOR = 1e-3
"""Smallest per-action scale of ``fit_policy(standardize=True)`` (a label of near-constant value is not blown up)."""


def fit_policy(policy: Any, x: np.ndarray, y: np.ndarray, returns: np.ndarray | None = None, epochs: int = 30,
               batch_size: int = 512, learning_rate: float = 1e-3, seed: int = 0, value_weight: float = 0.1,
               log: Callable[[str], None] | None = print, tag: str = "bc",
               standardize: bool = False, sample_weight: np.ndarray | None = None,
               lr_final_fraction: float = 1.0) -> dict[str, float]:
    """Fit ``policy``'s actor mean to the labels ``y`` (N, 4) on features ``x`` (N, F) (and its critic to
    ``returns`` (N,) if given, scaled by their std, weight ``value_weight``); returns the last epoch's action MSE.

    Minibatches of ``batch_size`` in an order drawn from a torch generator seeded with ``seed``; Adam with
    ``learning_rate``. ``standardize``: fit the standardised labels ``(y - mu) / s`` (per action, over the data)
    and fold ``mu``, ``s`` into the action head afterwards, so the policy is unchanged in form; the expert's actions
    are small near hover (the NMPC's thrust varies by ~0.01), below what Adam resolves on the raw scale.
    ``sample_weight`` (N,), finite and >= 0: a weighted squared error (normalised to mean 1; e.g.
    ``baselines.imitation.bc.slot_error_weights``). ``lr_final_fraction`` in (0, 1]: the learning rate decays on a
    cosine from ``learning_rate`` to this fraction of it over the fit's minibatch steps (1: constant, as before).
    Raises ``ValueError`` on mismatched, empty or non-finite inputs.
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
    if not (isinstance(lr_final_fraction, (int, float)) and 0.0 < lr_final_fraction <= 1.0):
        raise ValueError(f"fit_policy: lr_final_fraction must be in (0, 1], got {lr_final_fraction!r}")
    wt = None if sample_weight is None else _normalised_weights(sample_weight, len(x))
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
    n = len(xt)
    sched = None if lr_final_fraction == 1.0 else _cosine_decay(opt, epochs * -(-n // batch_size), lr_final_fraction)
    gen = torch.Generator().manual_seed(seed)
    total = 0.0
    for epoch in range(epochs):
        perm = torch.randperm(n, generator=gen)
        total = 0.0
        for i in range(0, n, batch_size):
            idx = perm[i : i + batch_size]
            feats = policy.extract_features(xt[idx], policy.pi_features_extractor)
            mean = policy.action_net(policy.mlp_extractor.forward_actor(feats))
            squared = (mean - yt[idx]) ** 2
            loss_pi = torch.mean(squared) if wt is None else torch.mean(wt[idx, None] * squared)
            loss = loss_pi
            if gt is not None:
                value = policy.value_net(policy.mlp_extractor.forward_critic(feats)).squeeze(-1)
                loss_v = torch.mean(((value - gt[idx]) / g_scale) ** 2)
                loss = loss_pi + value_weight * loss_v
            opt.zero_grad()
            loss.backward()
            opt.step()
            if sched is not None:
                sched.step()
            total += float(loss_pi.detach()) * len(idx)
        if log is not None and (epoch == epochs - 1 or epoch % 10 == 0):
            log(f"[{tag}] epoch {epoch + 1}/{epochs}: action MSE {total / n:.2e}"
                + (" (standardised)" if standardize else ""))
    if standardize:
        _affine_head(head, scale, mu)  # back to actions: s * out + mu
        total *= float(np.mean(scale ** 2))  # approximately, for the log; imitation_loss gives the exact figure
    return {"samples": n, "action_mse": total / n}


def _normalised_weights(sample_weight: np.ndarray, n: int) -> Any:
    """``sample_weight`` as a float32 tensor of mean 1; ``ValueError`` unless it is (n,), finite, >= 0, not all 0."""
    import torch

    w = np.asarray(sample_weight, dtype=np.float64)
    if w.shape != (n,) or not np.all(np.isfinite(w)) or (w < 0).any() or w.sum() <= 0:
        raise ValueError(f"fit_policy: sample_weight must be ({n},) finite, >= 0 and not all 0, got shape {w.shape}"
                         + ("" if w.shape != (n,) else f", min {w.min()!r}, sum {w.sum()!r}"))
    return torch.as_tensor(w / w.mean(), dtype=torch.float32)


def _cosine_decay(opt: Any, steps: int, final_fraction: float) -> Any:
    """A scheduler taking Adam's learning rate from its value to ``final_fraction`` of it on a cosine over ``steps``."""
    import math

    import torch

    def factor(k: int) -> float:
        return final_fraction + (1.0 - final_fraction) * 0.5 * (1.0 + math.cos(math.pi * min(k / steps, 1.0)))

    return torch.optim.lr_scheduler.LambdaLR(opt, factor)


def _affine_head(head: Any, gain: np.ndarray, offset: np.ndarray) -> None:
    """Replace the linear head ``W h + b`` by ``gain * (W h + b) + offset`` (per output), in place."""
    import torch

    with torch.no_grad():
        g = torch.as_tensor(gain, dtype=head.weight.dtype)
        head.weight.mul_(g[:, None])
        head.bias.mul_(g).add_(torch.as_tensor(offset, dtype=head.bias.dtype))
