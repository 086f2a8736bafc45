"""Saved PPO follower policies: one self-contained zip, loaded as ``policy(obs) -> action`` for every follower.

A saved policy is the SB3 ``PPO.save`` zip with one more member, ``formation_ppo.json``: the feature set, the
observation-normalisation statistics (when training used ``VecNormalize``), the scenario and training settings.
SB3 ignores the extra member, so the file still loads with ``PPO.load``.

At run time the actor is evaluated in numpy (the SB3 MLP's weights copied out): deterministic mean action, clipped
to the box. That costs a few microseconds per call, where ``model.predict`` costs a few hundred.
"""

from __future__ import annotations

import io
import json
import time
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from baselines.files import write_atomic
from baselines.training.features import FollowerFeatures

META_NAME = "formation_ppo.json"
SHIPPED_DIR = Path(__file__).resolve().parent / "shipped"
SHIPPED_POLICY = SHIPPED_DIR / "paper2_follower_ppo.zip"


def save_policy(model: Any, path: str | Path, meta: dict, obs_rms: Any = None) -> Path:
    """``model.save(path)`` plus the metadata member (and ``obs_rms`` mean/var/clip if given), atomically.

    The whole zip, metadata included, is built in memory and written with ``baselines.files.write_atomic``: an
    interruption at any moment leaves either the previous file or the complete new one, never a truncated one.
    """
    path = Path(path)
    if path.suffix != ".zip":
        path = path.with_suffix(".zip")
    path.parent.mkdir(parents=True, exist_ok=True)
    buffer = io.BytesIO()
    model.save(buffer)
    meta = dict(meta)
    if obs_rms is not None:
        meta["obs_norm"] = {"mean": obs_rms.mean.tolist(), "var": obs_rms.var.tolist(),
                            "count": float(obs_rms.count), "clip": float(meta.get("clip_obs", 10.0)),
                            "epsilon": 1e-8}
    with zipfile.ZipFile(buffer, "a") as zf:
        zf.writestr(META_NAME, json.dumps(meta, indent=1))
    write_atomic(path, buffer.getvalue())
    return path


def policy_file_problem(path: str | Path) -> str | None:
    """Why ``path`` is not a complete saved policy (None if it is): not a zip, a bad CRC, members missing."""
    try:
        with zipfile.ZipFile(path) as zf:
            bad = zf.testzip()
            if bad is not None:
                return f"member {bad} is corrupt"
            names = set(zf.namelist())
            missing = {"data", "policy.pth", META_NAME} - names
            if missing:
                return f"members {sorted(missing)} missing"
            json.loads(zf.read(META_NAME))
    except (OSError, zipfile.BadZipFile, ValueError, EOFError) as exc:
        return f"{type(exc).__name__}: {exc}"
    return None


def policy_load_problem(path: str | Path) -> str | None:
    """Why ``path`` is not a usable saved policy (None if it is): ``policy_file_problem``, then a trial
    ``PPO.load``, which catches what a zip check cannot (a valid zip whose ``policy.pth`` or ``data`` is corrupt)."""
    problem = policy_file_problem(path)
    if problem is not None:
        return problem
    from stable_baselines3 import PPO

    try:
        PPO.load(path, device="cpu")
    except Exception as exc:  # noqa: BLE001 - whatever stops it loading (UnpicklingError, RuntimeError ...) makes it unusable
        return f"does not load ({type(exc).__name__}: {exc})"
    return None


def read_meta(path: str | Path) -> dict:
    """The ``formation_ppo.json`` member of a saved policy (``{}`` for a plain SB3 zip)."""
    with zipfile.ZipFile(path) as zf:
        if META_NAME not in zf.namelist():
            return {}
        return json.loads(zf.read(META_NAME))


def resolve_path(path: str | Path | None) -> Path:
    """``None`` or ``"shipped"`` -> the shipped policy; a run folder -> its ``policy.zip``; else the file."""
    if path is None or str(path) == "shipped":
        return SHIPPED_POLICY
    p = Path(path)
    if p.is_dir():
        for name in ("policy.zip", "best_policy.zip"):
            if (p / name).exists():
                return p / name
        raise FileNotFoundError(f"no policy.zip or best_policy.zip in {p}")
    if not p.exists() and p.with_suffix(".zip").exists():
        return p.with_suffix(".zip")
    if not p.exists():
        raise FileNotFoundError(f"no PPO policy at {p}")
    return p


class NumpyActor:
    """The deterministic actor of an SB3 ``ActorCriticPolicy`` with an MLP extractor, in numpy."""

    _ACTIVATIONS = {
        "Tanh": np.tanh,
        "ReLU": lambda x: np.maximum(x, 0.0),
        "LeakyReLU": lambda x: np.where(x > 0, x, 0.01 * x),
        "ELU": lambda x: np.where(x > 0, x, np.expm1(np.minimum(x, 0.0))),
    }

    def __init__(self, policy: Any) -> None:
        import torch

        layers: list[tuple[str, Any]] = []
        for module in policy.mlp_extractor.policy_net:
            name = type(module).__name__
            if isinstance(module, torch.nn.Linear):
                layers.append(("linear", (module.weight.detach().cpu().numpy().astype(np.float64).T,
                                          module.bias.detach().cpu().numpy().astype(np.float64))))
            elif name in self._ACTIVATIONS:
                layers.append(("act", self._ACTIVATIONS[name]))
            else:
                raise TypeError(f"NumpyActor: unsupported layer {name}")
        head = policy.action_net
        layers.append(("linear", (head.weight.detach().cpu().numpy().astype(np.float64).T,
                                  head.bias.detach().cpu().numpy().astype(np.float64))))
        self.layers = layers

    def __call__(self, x: np.ndarray) -> np.ndarray:
        h = np.asarray(x, dtype=np.float64)
        for kind, p in self.layers:
            h = h @ p[0] + p[1] if kind == "linear" else p(h)
        return h


class PPOFollowerPolicy:
    """``policy(obs) -> action`` for one follower from a shared PPO actor (``policy.last_stats["solve_time"]``)."""

    def __init__(self, actor: NumpyActor, features: FollowerFeatures, obs_norm: dict | None = None) -> None:
        self.actor = actor
        self.features = features
        self.last_stats: dict = {}
        self._norm = None
        if obs_norm:
            mean = np.asarray(obs_norm["mean"], dtype=np.float64)
            std = np.sqrt(np.asarray(obs_norm["var"], dtype=np.float64) + obs_norm.get("epsilon", 1e-8))
            self._norm = (mean, std, float(obs_norm.get("clip", 10.0)))

    def reset(self) -> None:
        pass

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        start = time.perf_counter()
        x = self.features(obs).astype(np.float64)
        if self._norm is not None:
            mean, std, clip = self._norm
            x = np.clip((x - mean) / std, -clip, clip)
        action = np.clip(self.actor(x), -1.0, 1.0).astype(np.float32)
        self.last_stats = {"solve_time": time.perf_counter() - start}
        return action

    def batch(self, obs: np.ndarray) -> np.ndarray:
        """Actions (n, 4) for follower observations (n, D): one actor call for all rows, the same action per row
        as ``__call__`` (the policy is stateless; ``tests/test_batched_eval.py`` checks the rows bit for bit)."""
        obs = np.asarray(obs)
        if obs.ndim != 2:
            raise ValueError(f"PPOFollowerPolicy.batch: observations must have shape (n, D), got {obs.shape}")
        x = self.features(obs).astype(np.float64)
        if self._norm is not None:
            mean, std, clip = self._norm
            x = np.clip((x - mean) / std, -clip, clip)
        return np.clip(self.actor(x), -1.0, 1.0).astype(np.float32)


def load_policy(path: str | Path | None = None) -> tuple[Any, dict]:
    """``(PPO model, meta)`` of a saved policy (``None`` = the shipped one)."""
    from stable_baselines3 import PPO

    p = resolve_path(path)
    return PPO.load(p, device="cpu"), read_meta(p)


def make_ppo_policies(env: Any, path: str | Path | None = None, leader: Any = None) -> dict[str, Any]:
    """Policies for every agent of ``env``: the saved PPO policy for every follower, and ``leader(env)``.

    Args:
        env: a ``formation_env.parallel_env`` (its follower layout must match the one the policy was trained on).
        path: saved policy (``None`` / ``"shipped"`` = the shipped paper-2 follower policy).
        leader: ``env -> leader policy`` (or ``env -> {"leader": policy, ...}``); None: the PD leader
            (``baselines.pd``). A leader by name (``"nmpc"``, ``"hover"`` ...) is the registry's:
            ``baselines.controllers.make_policies("ppo", env, path, leader="nmpc")``.
    """
    if isinstance(leader, str):
        raise TypeError(f"make_ppo_policies: leader must be a factory env -> policy, got the name {leader!r}; for a "
                        f"leader by name use baselines.controllers.make_policies('ppo', env, path, leader={leader!r})")
    model, meta = load_policy(path)
    if meta.get("agent", "follower") != "follower":
        raise ValueError(f"{resolve_path(path)} is a {meta['agent']} policy, not a follower policy (a distilled "
                         "leader flies in a team: distilled-team:RUN)")
    base = getattr(env, "unwrapped", env)
    followers = base.possible_agents[1:]
    features = FollowerFeatures(base.observation_layout(followers[0]), meta.get("features", "relative"))
    expected = model.observation_space.shape
    if expected != (features.size,):
        raise ValueError(f"policy {resolve_path(path)} expects observations of shape {expected}, the env's "
                         f"features have shape {(features.size,)} (trained with other env options?)")
    actor = NumpyActor(model.policy)
    policies: dict[str, Any] = {f: PPOFollowerPolicy(actor, features, meta.get("obs_norm")) for f in followers}
    if leader is None:
        from baselines.pd import make_pd_policies

        policies["leader"] = make_pd_policies(env)["leader"]
    else:
        chosen = leader(env)
        policies["leader"] = chosen["leader"] if isinstance(chosen, dict) else chosen
    return policies
