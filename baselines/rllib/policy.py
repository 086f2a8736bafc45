"""RLlib checkpoints as plain per-agent policies: ``make_rllib_policies(env, path, leader)``.

Each module of a checkpoint (``learner_group/learner/rl_module/{leader,follower}``) is loaded with
``RLModule.from_checkpoint``, and its actor (encoder MLP and policy head) is copied into numpy: ``policy(obs)``
computes the agent's features (``baselines.training.features``) from its own observation and returns the
deterministic action (the mean of RLlib's Gaussian), clipped to [-1, 1], as ``baselines.rollout.run_episode``
expects. A checkpoint that learned the leader flies its own leader and says so (``LEARNED_LEADER`` /
``policies["leader"].learned``); otherwise the leader is ``leader(env)``, the one the user asked for.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from baselines.rllib.checkpoints import MODULE_DIR, CheckpointError, read_marker, resolve_checkpoint
from baselines.rllib.config import FOLLOWER_MODULE, LEADER_MODULE
from baselines.training.features import FollowerFeatures, LeaderFeatures

logger = logging.getLogger(__name__)
SHIPPED_DIR = Path(__file__).resolve().parent / "shipped"
LEARNED_LEADER = "learned"

_ACTIVATIONS: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "Tanh": np.tanh,
    "ReLU": lambda x: np.maximum(x, 0.0),
    "SiLU": lambda x: x / (1.0 + np.exp(-x)),
}


class NumpyModuleActor:
    """The deterministic actor of an RLlib ``DefaultPPOTorchRLModule`` (actor encoder, then the pi head) in numpy:
    ``actor(features (n, F)) -> action means (n, A)``."""

    def __init__(self, module: Any) -> None:
        import torch

        layers: list[tuple[str, Any]] = []
        for part in (module.encoder.actor_encoder, module.pi):
            for leaf in (m for m in part.modules() if not list(m.children())):
                name = type(leaf).__name__
                if isinstance(leaf, torch.nn.Linear):
                    bias = leaf.bias.detach().cpu().numpy() if leaf.bias is not None else 0.0
                    layers.append(("linear", (leaf.weight.detach().cpu().numpy().astype(np.float64).T,
                                              np.asarray(bias, dtype=np.float64))))
                elif name in _ACTIVATIONS:
                    layers.append(("act", _ACTIVATIONS[name]))
                elif name not in ("Identity", "Dropout"):
                    raise TypeError(f"NumpyModuleActor: unsupported layer {name}")
        self.layers = layers
        self.action_dim = int(module.action_space.shape[0])

    def __call__(self, x: np.ndarray) -> np.ndarray:
        h = np.asarray(x, dtype=np.float64)
        for kind, p in self.layers:
            h = h @ p[0] + p[1] if kind == "linear" else p(h)
        return h[..., : self.action_dim]  # the Gaussian's means (the log stds follow)


class RLlibAgentPolicy:
    """``policy(obs) -> action`` of one agent from a module's actor (``last_stats["solve_time"]`` [s]).

    Attributes:
        learned: True (an RLlib-trained policy); ``module`` the module ID it came from.
    """

    learned = True

    def __init__(self, actor: NumpyModuleActor, features: Callable[[np.ndarray], np.ndarray], module: str) -> None:
        self.actor, self.features, self.module = actor, features, module
        self.last_stats: dict = {}

    def reset(self) -> None:
        pass

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        start = time.perf_counter()
        action = np.clip(self.actor(self.features(obs)), -1.0, 1.0).astype(np.float32)
        self.last_stats = {"solve_time": time.perf_counter() - start}
        return action


def resolve_rllib_path(path: str | Path | None) -> Path:
    """``None`` / ``"shipped"`` -> the shipped checkpoint; a run folder -> its newest complete checkpoint."""
    if path is None or str(path) == "shipped":
        path = SHIPPED_DIR
    return resolve_checkpoint(path)


def load_actors(path: str | Path | None) -> tuple[dict[str, NumpyModuleActor], dict]:
    """``({module: actor}, marker)`` of a checkpoint (``CheckpointError`` naming what is wrong)."""
    from ray.rllib.core.rl_module.rl_module import RLModule

    ckpt = resolve_rllib_path(path)
    marker = read_marker(ckpt)
    actors = {}
    for module in marker["modules"]:
        try:
            rl_module = RLModule.from_checkpoint(str((ckpt / MODULE_DIR / module).resolve()))
        except Exception as exc:  # a truncated or foreign pickle raises anything
            raise CheckpointError(f"could not load module {module!r} from {ckpt}: {type(exc).__name__}: {exc}"
                                  ) from exc
        actors[module] = NumpyModuleActor(rl_module)
    return actors, marker


def make_rllib_policies(env: Any, path: str | Path | None = None,
                        leader: Callable[[Any], Any] | None = None) -> dict[str, Any]:
    """Policies for every agent of ``env`` from an RLlib checkpoint (module docstring).

    Args:
        env: a ``formation_env.parallel_env`` of the scenario the checkpoint was trained on.
        path: a checkpoint folder, a run folder (its newest complete checkpoint), or None / "shipped".
        leader: ``leader(env)`` -> the user's leader policy (or a dict holding ``"leader"``), used when the
            checkpoint did not learn the leader.
    """
    actors, marker = load_actors(path)
    base = getattr(env, "unwrapped", env)
    followers = list(base.possible_agents[1:])
    config = marker.get("config", {})
    if config.get("scenario") not in (None, getattr(base.scenario, "name", None)):
        raise ValueError(f"RLlib checkpoint {path} was trained on scenario {config.get('scenario')!r}, the env is "
                         f"{base.scenario.name!r}")
    follower_features = FollowerFeatures(base.observation_layout(followers[0]), "relative")
    _check_size(actors[FOLLOWER_MODULE], follower_features.size, "follower", path)
    policies: dict[str, Any] = {f: RLlibAgentPolicy(actors[FOLLOWER_MODULE], follower_features, FOLLOWER_MODULE)
                                for f in followers}
    if LEADER_MODULE in actors:
        leader_features = LeaderFeatures(base.observation_layout("leader"))
        _check_size(actors[LEADER_MODULE], leader_features.size, "leader", path)
        policies["leader"] = RLlibAgentPolicy(actors[LEADER_MODULE], leader_features, LEADER_MODULE)
        logger.info("RLlib checkpoint %s learned the leader: flying its leader, not the one requested", path)
    else:
        if leader is None:
            raise ValueError(f"RLlib checkpoint {path} trained followers only (leader {marker.get('leader')!r}): "
                             "pass leader=")
        chosen = leader(env)
        policies["leader"] = chosen["leader"] if isinstance(chosen, dict) else chosen
    return policies


def trained_leader(path: str | Path | None) -> str:
    """The leader a checkpoint was trained with: ``"learned"`` (it holds a leader module), ``"pd"`` or ``"nmpc"``
    (read from its marker; no module is loaded)."""
    marker = read_marker(resolve_rllib_path(path))
    return LEARNED_LEADER if LEADER_MODULE in marker.get("modules", []) else str(marker.get("leader"))


def _check_size(actor: NumpyModuleActor, size: int, role: str, path: Any) -> None:
    first = next(p for kind, p in actor.layers if kind == "linear")[0]
    if first.shape[0] != size:
        raise ValueError(f"RLlib checkpoint {path}: the {role} module expects {first.shape[0]} inputs, the env's "
                         f"{role} features have {size} (another scenario or env options?)")


