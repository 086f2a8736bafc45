"""The controller registry: one name -> one factory, read by ``formation-env evaluate`` (``--controllers`` and
``--leaders``), the robustness suite (``baselines.suite``) and the training layer's fixed policies
(``baselines.training.fixed.make_fixed_policies``, the leaders of the SB3 and RLlib trainings).

A controller is one ``register(...)`` call. Its factory has the signature

    ``make(env, path: str | None, leader: Callable[[env], Policy]) -> dict[agent_name, Policy]``

and returns a policy for every agent of ``env.possible_agents``. ``leader(env)`` returns the leader policy the
user asked for (``--leaders``): a follower-only controller (PD, NMPC and PPO followers) puts it in its dict; a
controller that learned the leader too returns its own leader policy and is registered with ``own_leader=True``
(tables then label the leader by that controller).

A controller that can also fly the leader without a path (``nmpc``, ``pd``, ``hover``) is registered with a
``family``: ``family(env, **kwargs) -> {agent: policy}`` for every agent, leader included. Those are the valid
``--leaders`` and the fixed policies of training, and their ``make`` is derived from the family.

Built-in entries:

* ``nmpc``: the paper's NMPC (``baselines.nmpc``, needs the ``nmpc`` extra: CasADi);
* ``pd``: the PD baseline (``baselines.pd``);
* ``hover``: always the hover action (cheap, for tests and as a do-nothing reference);
* ``ppo``: the shipped nominal PPO follower policy; ``ppo:PATH`` a saved policy zip or a training run folder;
* ``rllib:PATH``: an RLlib checkpoint or run folder of ``formation-env rllib train`` (``baselines.rllib``, the
  ``rllib`` extra), flying its learned leader or the fixed leader it was trained with;
* ``distilled``, ``distilled:PATH``: the NMPC follower distilled by DAgger (``baselines.imitation``);
  ``distilled-team``, ``distilled-team:PATH``: the NMPC leader distilled too, with its followers (own leader);
* ``ppo-robust``: the shipped robust PPO follower policy (``baselines/ppo/shipped/paper2_follower_ppo_robust.zip``,
  trained by ``formation-env train --recipe robust``).

Built-in entries are registered at the end of this module, each with a factory that imports its package only when
called (``formation-env --help`` and the env-only install stay light); a controller whose code lives in another
package (e.g. ``baselines/rllib``) is added the same way: one ``register(...)`` line here whose factory imports it.
The controllers' own code never imports the registry (a follower controller takes its leader as ``leader(env)``,
never by name): names are resolved here and by the training layer above it (``baselines.training.fixed``), so no
import runs in a circle.

Example, a new follower controller in one entry (usable by ``formation-env evaluate`` and the suite at once)::

    from baselines.controllers import register

    @register("zero", description="followers send the hover action")
    def make_zero(env, path, leader):
        return {"leader": leader(env), **{a: lambda obs: np.zeros(4, np.float32) for a in env.possible_agents[1:]}}
"""

from __future__ import annotations

import importlib.util
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

Policy = Callable[[np.ndarray], np.ndarray]
LeaderFactory = Callable[[Any], Policy]
ControllerFactory = Callable[..., dict[str, Policy]]
FamilyFactory = Callable[..., dict[str, Policy]]

PATH_MODES = ("none", "optional", "required")
ROBUST_PPO_FILE = Path(__file__).resolve().parent / "ppo" / "shipped" / "paper2_follower_ppo_robust.zip"
ROBUST_PPO_COMMAND = "formation-env train --recipe robust"


@dataclass(frozen=True)
class Controller:
    """One registry entry.

    Attributes:
        name: the name on the command line (``name`` or ``name:PATH``).
        make: ``make(env, path, leader, **kwargs) -> {agent: policy}`` for every agent of ``env.possible_agents``.
        description: one line for ``--help`` and error messages.
        path: ``"none"`` (``name`` only), ``"optional"`` (``name`` or ``name:PATH``), ``"required"``
            (``name:PATH`` only).
        family: ``family(env, **kwargs) -> {agent: policy}`` for every agent *including the leader*, if this
            controller can lead (then it is a valid ``--leaders`` name and a fixed policy of training).
        batchable: every policy ``make`` (and ``family``) returns is stateless and has ``batch(obs (E, n)) ->
            actions (E, 4)``, the same action per row as its single call: one object may fly that agent in many
            formations at once (the leader of ``baselines.training.leaders.batched_leader``; the batched evaluation of
            ``baselines.cells``, one ``vector_env`` per cell).
        own_leader: ``make`` returns its own leader policy and ignores ``leader`` (a controller that learned the
            leader too); tables label the leader by this controller.
        missing: ``missing() -> str | None``: why this controller cannot be built on this machine (an optional
            dependency or a shipped file absent), None when it can. Checked before a run starts.
        training: ``training(path) -> dict | None``: the saved training settings of a learned controller
            (``TrainConfig`` as a dict), from which ``baselines.seeds`` derives the env seeds its training used; None
            for a controller that was not trained.
    """

    name: str
    make: ControllerFactory
    description: str = ""
    path: str = "none"
    family: FamilyFactory | None = None
    batchable: bool = False
    own_leader: bool = False
    missing: Callable[[], str | None] | None = field(default=None, compare=False)
    training: Callable[[str | None], Mapping[str, Any] | None] | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name or ":" in self.name or "," in self.name \
                or self.name != self.name.strip():
            raise ValueError(f"controller name must be a non-empty string without ':', ',' or outer spaces, "
                             f"got {self.name!r}")
        if self.path not in PATH_MODES:
            raise ValueError(f"controller {self.name!r}: path must be one of {PATH_MODES}, got {self.path!r}")
        if not callable(self.make):
            raise TypeError(f"controller {self.name!r}: make must be callable, got {self.make!r}")

    @property
    def can_lead(self) -> bool:
        """Whether this controller is a valid ``--leaders`` name / fixed policy (it has a ``family``)."""
        return self.family is not None

    @property
    def usage(self) -> str:
        """How to name it: ``pd``, ``ppo[:PATH]`` or ``rllib:PATH``."""
        return {"none": self.name, "optional": f"{self.name}, {self.name}:PATH", "required": f"{self.name}:PATH"
                }[self.path]

    def training_config(self, path: str | None) -> Mapping[str, Any] | None:
        """The saved training settings behind ``path`` (``training``), None for a controller not trained."""
        return None if self.training is None else self.training(path)

    def problem(self) -> str | None:
        """``missing()`` (None when the controller can be built here)."""
        return None if self.missing is None else self.missing()

    def label(self, path: str | None) -> str:
        """Table label: the name, or ``name:<last two parts of path>`` (e.g. ``ppo:my_run/best_policy.zip``)."""
        if path in (None, "shipped"):
            return self.name
        return self.name + ":" + "/".join(Path(path).parts[-2:])


_REGISTRY: dict[str, Controller] = {}


def register(name: str, make: ControllerFactory | None = None, *, description: str = "", path: str = "none",
             family: FamilyFactory | None = None, batchable: bool = False, own_leader: bool = False,
             missing: Callable[[], str | None] | None = None, replace: bool = False,
             training: Callable[[str | None], Mapping[str, Any] | None] | None = None) -> Any:
    """Register a controller (see ``Controller`` for the fields); returns the ``Controller``.

    With ``family`` and no ``make``, ``make`` flies the family's followers with the requested leader. With neither,
    returns a decorator: ``@register("name", ...)`` over the ``make`` function (the function is returned unchanged).
    A name registered already raises ``ValueError`` unless ``replace=True``.
    """
    def add(factory: ControllerFactory) -> Controller:
        entry = Controller(name, factory, description, path, family, batchable, own_leader, missing, training)
        if name in _REGISTRY and not replace:
            raise ValueError(f"controller {name!r} is registered already (pass replace=True to replace it)")
        _REGISTRY[name] = entry
        return entry

    if make is None and family is not None:
        return add(followers_of(family))
    if make is None:
        def decorator(factory: ControllerFactory) -> ControllerFactory:
            add(factory)
            return factory

        return decorator
    return add(make)


def unregister(name: str) -> Controller:
    """Remove ``name`` from the registry (for tests and plugins); returns its entry."""
    return _REGISTRY.pop(get(name).name)


def names() -> list[str]:
    """The registered names, in registration order."""
    return list(_REGISTRY)


def leader_names() -> list[str]:
    """The names that can lead (``--leaders``, the fixed policies of training)."""
    return [n for n, c in _REGISTRY.items() if c.can_lead]


def valid_names() -> str:
    """``"nmpc, pd, hover, ppo, ppo:PATH, ppo-robust"``: how every registered controller is named."""
    return ", ".join(c.usage for c in _REGISTRY.values())


def get(name: str) -> Controller:
    """The entry of ``name``; ``ValueError`` listing the valid names if there is none."""
    try:
        return _REGISTRY[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown controller {name!r}; valid: {valid_names()}") from None


def get_leader(name: str) -> Controller:
    """The entry of ``name`` if it can lead; ``ValueError`` listing the valid leaders otherwise."""
    entry = _REGISTRY.get(name) if isinstance(name, str) else None
    if entry is None or not entry.can_lead:
        raise ValueError(f"unknown leader {name!r}; valid: {', '.join(leader_names())}")
    return entry


def followers_of(family: FamilyFactory) -> ControllerFactory:
    """The ``make`` of a follower controller from its ``family``: its followers and ``leader(env)``."""
    def make(env: Any, path: str | None, leader: LeaderFactory, **kwargs: Any) -> dict[str, Policy]:
        policies = {a: p for a, p in family(env, **kwargs).items() if a != "leader"}
        policies["leader"] = leader(env)
        return policies

    make.__doc__ = f"Followers of {getattr(family, '__name__', 'the family')}, the requested leader."
    return make


def family_policies(name: str, env: Any, **kwargs: Any) -> dict[str, Policy]:
    """Every agent's policy (leader included) of a controller that can lead; ``ValueError`` otherwise."""
    return get_leader(name).family(env, **kwargs)


def leader_factory(name: str, **kwargs: Any) -> LeaderFactory:
    """``env -> leader policy`` of the leading controller ``name`` (``kwargs`` go to its family)."""
    entry = get_leader(name)
    return lambda env: entry.family(env, **kwargs)["leader"]


def make_policies(name: str, env: Any, path: str | None = None, leader: str | LeaderFactory = "pd",
                  kwargs: Mapping[str, dict] | None = None) -> dict[str, Policy]:
    """Policies for every agent of ``env``: controller ``name`` (with ``path``) for the followers, ``leader`` (a
    leading controller's name or ``env -> policy``) for the leader, unless the controller brings its own.

    ``kwargs`` maps controller names to keyword arguments of their factories (e.g. ``{"nmpc": {"solver":
    "ipopt"}}``), wherever that controller flies. A controller that leads itself (``name == leader``) is built once.
    """
    entry = get(name)
    if path is not None and entry.path == "none":
        raise ValueError(f"controller {name!r} takes no path (got {name}:{path})")
    if path is None and entry.path == "required":
        raise ValueError(f"controller {name!r} needs a path: {name}:PATH")
    kwargs = kwargs or {}
    own = dict(kwargs.get(name, {}))
    if isinstance(leader, str):
        if leader == name and entry.family is not None and path is None and not entry.own_leader:
            policies = entry.family(env, **own)
            return _checked(entry, env, policies)
        leader = leader_factory(leader, **kwargs.get(leader, {}))
    return _checked(entry, env, entry.make(env, path, leader, **own))


def _checked(entry: Controller, env: Any, policies: Mapping[str, Policy]) -> dict[str, Policy]:
    base = getattr(env, "unwrapped", env)
    missing = [a for a in base.possible_agents if a not in policies]
    if missing:
        raise ValueError(f"controller {entry.name!r} returned no policy for {missing}")
    return dict(policies)


# ---------------------------------------------------------------- built-in controllers


class HoverPolicy:
    """Always the hover action (0). Cheap and deterministic; the leader then stays where it starts."""

    last_stats: dict = {}

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return np.zeros(4, dtype=np.float32)

    def batch(self, obs: np.ndarray) -> np.ndarray:
        """Hover actions (E, 4) for leader observations (E, n)."""
        return np.zeros((np.shape(obs)[0], 4), dtype=np.float32)

    def reset(self) -> None:
        pass


def _nmpc_missing() -> str | None:
    try:
        from baselines.nmpc import make_policies  # noqa: F401
    except ImportError as exc:
        return (f"the NMPC baseline (baselines.nmpc.make_policies) does not import here: {exc}. Install the 'nmpc' "
                "extra (pip install 'formation-env[nmpc]')")
    return None


def _nmpc_family(env: Any, **kwargs: Any) -> dict[str, Policy]:
    problem = _nmpc_missing()
    if problem is not None:
        raise RuntimeError(f"controller/leader 'nmpc' needs {problem} or drop 'nmpc'.")
    from baselines.nmpc import make_policies

    return make_policies(env, **kwargs)


def _pd_family(env: Any, **kwargs: Any) -> dict[str, Policy]:
    from baselines.pd import make_pd_policies

    return make_pd_policies(env, **kwargs)


def _hover_family(env: Any) -> dict[str, Policy]:
    return {a: HoverPolicy() for a in getattr(env, "unwrapped", env).possible_agents}


def _ppo_missing() -> str | None:
    if importlib.util.find_spec("stable_baselines3") is None:
        return "stable-baselines3 is not installed (pip install 'formation-env[train]')"
    return None


def _ppo_from(env: Any, path: str | Path | None, leader: LeaderFactory) -> dict[str, Policy]:
    problem = _ppo_missing()
    if problem is not None:
        raise RuntimeError(f"the PPO controllers need {problem}")
    from baselines.ppo.policy import make_ppo_policies

    return make_ppo_policies(env, path, leader=leader)


def _make_ppo(env: Any, path: str | None, leader: LeaderFactory) -> dict[str, Policy]:
    return _ppo_from(env, path, leader)


def _rllib_missing() -> str | None:
    if importlib.util.find_spec("ray") is None or importlib.util.find_spec("ray.rllib") is None:
        return "Ray RLlib is not installed (pip install 'formation-env[rllib]')"
    return None


def _make_rllib(env: Any, path: str | None, leader: LeaderFactory) -> dict[str, Policy]:
    """``baselines.rllib.policy.make_rllib_policies``: the checkpoint's learned leader, else the fixed leader it was
    trained with (registered ``own_leader``: its rows are labelled by the checkpoint)."""
    problem = _rllib_missing()
    if problem is not None:
        raise RuntimeError(f"the rllib controller needs {problem}")
    from baselines.rllib.policy import make_rllib_policies, trained_leader

    trained = trained_leader(path)
    return make_rllib_policies(env, path, leader if trained == "learned" else leader_factory(trained))


def _ppo_training(path: str | Path | None) -> Mapping[str, Any] | None:
    """The ``train_config`` saved in a PPO policy zip (``baselines.ppo.policy.read_meta``)."""
    from baselines.ppo.policy import read_meta, resolve_path

    return read_meta(resolve_path(path)).get("train_config")


def _robust_missing() -> str | None:
    if not ROBUST_PPO_FILE.exists():
        return (f"the shipped robust PPO policy {ROBUST_PPO_FILE} is missing; train it with "
                f"`{ROBUST_PPO_COMMAND}`")
    return _ppo_missing()


def _make_ppo_robust(env: Any, path: str | None, leader: LeaderFactory) -> dict[str, Policy]:
    if not ROBUST_PPO_FILE.exists():
        raise FileNotFoundError(_robust_missing())
    return _ppo_from(env, ROBUST_PPO_FILE, leader)


register("nmpc", family=_nmpc_family, missing=_nmpc_missing,
         description="the paper's NMPC (leader and followers; the 'nmpc' extra)")
register("pd", family=_pd_family, batchable=True, description="the PD baseline (leader and followers)")
register("hover", family=_hover_family, batchable=True, description="always the hover action")
register("ppo", _make_ppo, path="optional", missing=_ppo_missing, batchable=True, training=_ppo_training,
         description="PPO followers: the shipped nominal policy, or ppo:PATH (a policy zip or a run folder)")
register("ppo-robust", _make_ppo_robust, missing=_robust_missing, batchable=True,
         training=lambda path: _ppo_training(ROBUST_PPO_FILE),
         description=f"the shipped robust PPO follower policy ({ROBUST_PPO_FILE.name}, `{ROBUST_PPO_COMMAND}`)")
register("rllib", _make_rllib, path="required", own_leader=True, missing=_rllib_missing,
         description="RLlib PPO team: rllib:DIR, a checkpoint or run folder of `formation-env rllib train` (its "
         "learned leader, or the fixed leader it was trained with)")


# ---------------------------------------------------------------- the offset-free NMPC (beyond the paper)

OF_LAG_MODEL = 0.05
"""[s] the actuator time constant of ``nmpc-of-lag``'s prediction model (that of the suite's ``motor-lag`` plant)."""


def _offset_free_family(env: Any, **kwargs: Any) -> dict[str, Policy]:
    problem = _nmpc_missing()
    if problem is not None:
        raise RuntimeError(f"controller/leader 'nmpc-of' needs {problem} or drop 'nmpc-of'.")
    from baselines.nmpc.offset_free import make_offset_free_policies

    return make_offset_free_policies(env, **kwargs)


def _offset_free_lag_family(env: Any, **kwargs: Any) -> dict[str, Policy]:
    return _offset_free_family(env, **{"motor_lag_model": OF_LAG_MODEL, **kwargs})


register("nmpc-of", family=_offset_free_family, missing=_nmpc_missing,
         description="offset-free NMPC, beyond the paper: the paper's NMPC predicting with an EKF disturbance "
         "estimate (leader and followers; the 'nmpc' extra)")
register("nmpc-of-lag", family=_offset_free_lag_family, missing=_nmpc_missing,
         description=f"nmpc-of with a first-order actuator lag of {OF_LAG_MODEL * 1e3:.0f} ms in its prediction model")

# ---------------------------------------------------------------- distilled (baselines/imitation)

DISTILLED_FILE = Path(__file__).resolve().parent / "imitation" / "shipped" / "paper2_follower_distilled.zip"
DISTILLED_COMMAND = ("formation-env imitate --expert nmpc --algorithm dagger --agent follower "
                     "(the command on the imitation page of the docs, docs/imitation.md)")


def _distilled_missing() -> str | None:
    if not DISTILLED_FILE.exists():
        return f"the shipped distilled follower policy {DISTILLED_FILE} is missing; train it with `{DISTILLED_COMMAND}`"
    return _ppo_missing()


def _make_distilled(env: Any, path: str | None, leader: LeaderFactory) -> dict[str, Policy]:
    """The NMPC distilled into an SB3 follower policy (``baselines.imitation``): the shipped file, or a policy zip
    / run folder of ``formation-env imitate`` (the same file format as the PPO policies)."""
    if path is None and not DISTILLED_FILE.exists():
        raise FileNotFoundError(_distilled_missing())
    return _ppo_from(env, DISTILLED_FILE if path is None else path, leader)


register("distilled", _make_distilled, path="optional", missing=_ppo_missing, batchable=True,
         description="the NMPC distilled into a follower policy (DAgger, baselines.imitation): the shipped policy, or "
         "distilled:PATH (a policy zip or a run folder of `formation-env imitate`)")



def _make_distilled_team(env: Any, path: str | None, leader: LeaderFactory) -> dict[str, Policy]:
    """The distilled team (``baselines.imitation.team``): the NMPC leader distilled by DAgger and its followers
    (registered ``own_leader``: ``--leaders`` does not apply)."""
    problem = _ppo_missing()
    if problem is not None:
        raise RuntimeError(f"the distilled team needs {problem}")
    from baselines.imitation.team import LEADER_POLICY, load_leader, read_team

    folder, team = read_team(path)
    leader = load_leader(env, folder / LEADER_POLICY)
    if team.get("follower_policy"):
        policies = _ppo_from(env, folder / team["follower_policy"], lambda _env: leader)
    else:
        name, _, spec_path = team["followers"].partition(":")
        policies = make_policies(name, env, spec_path or None, leader=lambda _env: leader)
    policies["leader"] = leader
    return policies


POLICY_FILE_CONTROLLERS = ("distilled", "ppo", "ppo-robust")
"""Follower controllers that are one policy file (``policy_file``)."""


def policy_file(spec: str) -> Path | None:
    """The policy file behind a follower controller spec (``distilled``, ``ppo:PATH`` ...), None for a controller
    that is not one file (``nmpc``, ``pd``)."""
    name, _, path = spec.partition(":")
    if name not in POLICY_FILE_CONTROLLERS:
        return None
    from baselines.ppo.policy import resolve_path

    if path:
        return resolve_path(path)
    return {"distilled": DISTILLED_FILE, "ppo": resolve_path(None), "ppo-robust": ROBUST_PPO_FILE}[name]


register("distilled-team", _make_distilled_team, path="optional", missing=_ppo_missing, own_leader=True,
         description="the NMPC leader and followers distilled (DAgger, baselines.imitation.team): the shipped team, or "
         "distilled-team:PATH (a run folder of `formation-env imitate --agent team`)")

# ---------------------------------------------------------------- benchmarl:DIR (baselines/benchmarl)


def _benchmarl_missing() -> str | None:
    if importlib.util.find_spec("benchmarl") is None or importlib.util.find_spec("torchrl") is None:
        return "BenchMARL is not installed (pip install 'formation-env[benchmarl]', see .ci/benchmarl)"
    return None


def _make_benchmarl(env: Any, path: str | None, leader: LeaderFactory) -> dict[str, Policy]:
    """``baselines.benchmarl.policy.make_benchmarl_policies``: the run's learned leader and followers."""
    problem = _benchmarl_missing()
    if problem is not None:
        raise RuntimeError(f"the benchmarl controller needs {problem}")
    from baselines.benchmarl.policy import make_benchmarl_policies

    return make_benchmarl_policies(env, path)


register("benchmarl", _make_benchmarl, path="required", own_leader=True, missing=_benchmarl_missing,
         description="a BenchMARL team (MAPPO, IPPO, ...): benchmarl:DIR, an experiment folder of "
         "`python -m baselines.benchmarl.run` (its learned leader and followers)")
