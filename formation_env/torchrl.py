"""``formation_env.torchrl``: the batched world as a native TorchRL ``EnvBase`` (``FormationTorchRLEnv``).

>>> from formation_env.torchrl import FormationTorchRLEnv
>>> env = FormationTorchRLEnv("paper-2", num_envs=256)
>>> data = env.rollout(100, break_when_any_done=False)  # (256, 100) steps, autoresets included

This module imports torch and torchrl (``pip install 'formation-env[torchrl]'``); ``import formation_env`` does not
load it.

## Description
One ``FormationTorchRLEnv`` is ``formation_env.vector_env(scenario, num_envs, ...)`` (E formations in one batched
world) with batch size ``(E,)``. Its tensors come from the world's arrays of each step by ``torch.from_numpy``
(zero-copy, one conversion per array, no loop over formations or agents); ``device`` moves them.

## Keys (as ``torchrl.envs.PettingZooWrapper(formation_env.parallel_env(scenario), return_state=True)`` forms them)
Two groups, ``leader`` (1 agent) and ``follower`` (the M followers, stacked): per group, with shapes after the batch
dimension E,

* ``(group, "observation")`` float32 (n, D) (the layouts of ``formation_env.observations``), ``(group, "action")``
  float32 (n, 4) in [-1, 1], ``(group, "reward")`` float32 (n, 1);
* ``(group, "done" | "terminated" | "truncated")`` bool (n, 1), and the same three at the root, (1,) (the team of a
  formation ends together);
* ``(group, "info", name)`` float32 (n,), the infos selected by ``infos`` (``INFO_KEYS``, the parallel env's infos
  per agent, plus ``active`` bool: in the team; default ``DEFAULT_INFOS``, ``"all"`` for every one);
* ``"state"`` float32 (S,): the global state of ``parallel_env.state()`` for centralised critics (all true states
  (M + 1) x 13, v_hat_L now, time [s]); ``state=False`` leaves it out.

Code written against that wrapper runs unchanged: same keys, shapes (with the batch dimension E in front) and dtypes
(``tests/test_torchrl_native.py`` compares the specs).

## Autoreset (TorchRL's ``"_reset"`` contract)
A step never resets: the step at which a formation's episode ends returns its terminal observation, state and done
flags. ``env.rollout(..., break_when_any_done=False)``, TorchRL's collectors and ``step_and_maybe_reset`` then call
``reset`` with a ``"_reset"`` mask of the formations that ended, and only those restart (drawing from their own
generators, in the same order as ``vector_env``'s own ``SAME_STEP`` autoreset, so the episodes are the same bit for
bit). A ``reset()`` without a mask restarts every formation.

## Seeding
``set_seed(S)`` (or ``seed=S``) gives formation e a fresh generator seeded ``S + e`` (as ``vector_env(..., seed=S)``);
the next reset draws from it. Without a seed, each formation is seeded from fresh entropy at its first reset.

## Options
``scenario``, ``max_cycles``, ``parallel`` and the ``EnvConfig`` fields (the suite's conditions: ``disturbances``,
``comm``, ``sensing_noise``, ``reference_path``, ...) are those of ``formation_env.vector_env``; unknown names are
rejected with a ValueError.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from formation_env import actions as act
from formation_env.metrics import INFO_KEYS as _PARALLEL_INFO_KEYS
from formation_env.metrics import INFO_METRIC_NAMES, ROW
from formation_env.scenarios import Scenario
from formation_env.vector import FormationVectorEnv

GROUPS = ("leader", "follower")
INFO_KEYS = (*_PARALLEL_INFO_KEYS, "active")
"""The infos a ``FormationTorchRLEnv`` can return per agent: the parallel env's (in its order), then ``active``."""
DEFAULT_INFOS = ("formation_error", "slot_error", "termination_reason")
"""The infos returned by default: the formation and slot errors (the task's figures of merit) and why it ended."""
_METRIC_INFOS = INFO_METRIC_NAMES


class FormationTorchRLEnv(EnvBase):
    """E formations of one scenario as a batched TorchRL env (see the module docstring).

    Args:
        scenario: built-in name or ``Scenario``.
        num_envs: E >= 1, the number of formations (the batch size).
        device: where the tensors are returned (the world runs on the CPU).
        infos: names from ``INFO_KEYS``, ``"all"``, or ``()`` for none (default ``DEFAULT_INFOS``).
        state: include the global ``"state"`` (default True).
        seed: seed of the first reset (formation e gets ``seed + e``), as ``set_seed(seed)``.
        **options: ``max_cycles``, ``parallel`` and the ``EnvConfig`` fields, as for ``formation_env.vector_env``.
    """

    batch_locked = True

    def __init__(self, scenario: str | Scenario = "paper-2", num_envs: int = 1, device: str | torch.device = "cpu",
                 infos: Sequence[str] | str = DEFAULT_INFOS, state: bool = True, seed: int | None = None,
                 **options: Any) -> None:
        if "copy" in options:  # the tensors handed out are views of the world's new arrays of every step
            raise ValueError("copy is not an option of FormationTorchRLEnv (its tensors never alias a later step's)")
        self.venv = FormationVectorEnv(scenario, num_envs, **options)
        super().__init__(device=device, batch_size=torch.Size([self.venv.num_envs]))
        self.world = self.venv.world
        self.num_envs, self.n_followers = self.venv.num_envs, self.venv.n_followers
        self.infos = _selected_infos(infos)
        self.with_state = bool(state)
        self._v_hat = self.venv.layouts["leader"].slices["v_hat_L"]  # v_hat_L now: the state's reference velocity
        self._delta = float(self.venv.scenario.delta)
        self._rows = np.zeros((self.num_envs, self.n_followers + 1, act.ACTION_DIM))
        self._sizes = (torch.Size([self.num_envs, 1]), torch.Size([self.num_envs, self.n_followers]))
        self._make_specs()
        if seed is not None:
            self.set_seed(seed)

    # ------------------------------------------------------------------ specs

    def _make_specs(self) -> None:
        e, m, dev = self.num_envs, self.n_followers, self.device
        sizes = {"leader": 1, "follower": m}
        layouts = {"leader": self.venv.layouts["leader"], "follower": self.venv.layouts["followers"]}
        observation, action, reward = {}, {}, {}
        done = {key: _flag_spec((e, 1), dev) for key in ("done", "terminated", "truncated")}
        for group, n in sizes.items():
            space = layouts[group].space()
            low = torch.as_tensor(space.low).expand(e, n, -1)
            high = torch.as_tensor(space.high).expand(e, n, -1)
            obs = {"observation": Bounded(low=low, high=high, shape=low.shape, dtype=torch.float32, device=dev)}
            if self.infos:
                obs["info"] = Composite({name: _flag_spec((e, n), dev) if name == "active" else
                                         Unbounded((e, n), dtype=torch.float32, device=dev) for name in self.infos},
                                        shape=(e, n), device=dev)
            observation[group] = Composite(obs, shape=(e, n), device=dev)
            action[group] = Composite(
                {"action": Bounded(-1.0, 1.0, (e, n, act.ACTION_DIM), dtype=torch.float32, device=dev)},
                shape=(e, n), device=dev)
            reward[group] = Composite({"reward": Unbounded((e, n, 1), dtype=torch.float32, device=dev)},
                                      shape=(e, n), device=dev)
            done[group] = Composite({key: _flag_spec((e, n, 1), dev) for key in ("done", "terminated", "truncated")},
                                    shape=(e, n), device=dev)
        if self.with_state:
            n_state = (m + 1) * self.world.states.shape[2] + 3 + 1
            observation["state"] = Unbounded((e, n_state), dtype=torch.float32, device=dev)
        self.observation_spec = Composite(observation, shape=(e,), device=dev)
        self.action_spec = Composite(action, shape=(e,), device=dev)
        self.reward_spec = Composite(reward, shape=(e,), device=dev)
        self.done_spec = Composite(done, shape=(e,), device=dev)

    @property
    def group_map(self) -> dict[str, list[str]]:
        """The agents of each group (``leader``: ``["leader"]``, ``follower``: ``["follower_1", ...]``)."""
        return {"leader": ["leader"], "follower": [f"follower_{i}" for i in range(1, self.n_followers + 1)]}

    # ------------------------------------------------------------------ seeding, reset, step

    def _set_seed(self, seed: int | None) -> None:
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0):
            raise ValueError(f"seed must be a non-negative integer or None, got {seed!r}")
        for e in range(self.num_envs):  # once per seeding, as vector_env.reset(seed=...)
            self.world.seed(e, None if seed is None else int(seed) + e)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        if kwargs:
            raise ValueError(f"reset: unknown argument(s) {sorted(kwargs)}")
        mask = _reset_mask(tensordict, self.num_envs)
        if mask is None or mask.all():
            self.venv.reset()  # every formation (its generator seeded before, or from entropy at the first reset)
        else:
            self.world.reset_formations(np.flatnonzero(mask))  # new output arrays: the tensors handed out keep theirs
        return self._outputs(None)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        partial = tensordict.get("_step", None)
        if partial is not None and not bool(partial.all()):
            raise ValueError("FormationTorchRLEnv steps every formation together: a partial '_step' is not supported")
        e = self.num_envs
        leader = _numpy_actions(tensordict.get(("leader", "action")), "leader").reshape(e, act.ACTION_DIM)
        followers = _numpy_actions(tensordict.get(("follower", "action")), "follower")
        clipped = np.empty((e, self.n_followers + 1), dtype=np.bool_)
        bad = act.pack_actions(leader, followers, self._rows, clipped)
        if bad >= 0:
            formation, agent = divmod(bad, self.n_followers + 1)
            who = "leader" if agent == 0 else f"follower_{agent}"
            row = leader[formation] if agent == 0 else followers[formation, agent - 1]
            raise ValueError(f"actions of formation {formation}, {who}, are not finite: {row!r}")
        self.world.step(self._rows)  # no autoreset here: TorchRL resets the formations that ended ("_reset")
        return self._outputs(clipped)

    def _step_proc_data(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        """EnvBase reshapes the rewards and completes missing done keys here; ``_outputs`` already gives every
        reward and done key in its spec's shape, so this is skipped (it cost more than the world's step at E = 1),
        unless ``run_type_checks`` asks for EnvBase's checks."""
        if self.run_type_checks:
            return super()._step_proc_data(next_tensordict)
        return next_tensordict

    def _outputs(self, clipped: np.ndarray | None) -> TensorDictBase:
        """The TensorDict of the world's last step (``clipped``: its clipped flags (E, M + 1)) or reset (None).

        Every entry is ``torch.from_numpy`` of a numpy view (one tensor per key, no torch op on it: on this machine
        a torch op costs several times a numpy one); the world allocates new output arrays every step and reset, so
        the tensors handed out keep their values."""
        w, e, m = self.world, self.num_envs, self.n_followers
        from_numpy, unsafe, cpu = torch.from_numpy, TensorDict._new_unsafe, _CPU  # as torchrl's gym / brax wrappers
        # the flags (3, E, M + 2, 1): [done, terminated, truncated] x [root, leader, followers], distinct memory per key
        flags = np.zeros((3, e, m + 2, 1), dtype=np.bool_)
        leader: dict[str, Any] = {"observation": from_numpy(w.leader_obs[:, None])}
        follower: dict[str, Any] = {"observation": from_numpy(w.follower_obs)}
        if clipped is not None:
            np.logical_or(w.terminated, w.truncated, out=flags[0, :, 0, 0])
            flags[1, :, 0, 0], flags[2, :, 0, 0] = w.terminated, w.truncated
            flags[:, :, 1:] = flags[:, :, :1]
            reward = w.reward.astype(np.float32)[:, :, None]  # (E, M + 1, 1)
            leader["reward"], follower["reward"] = from_numpy(reward[:, :1]), from_numpy(reward[:, 1:])
        root: dict[str, Any] = {}
        for i, key in enumerate(("done", "terminated", "truncated")):
            root[key] = from_numpy(flags[i, :, 0])
            leader[key], follower[key] = from_numpy(flags[i, :, 1:2]), from_numpy(flags[i, :, 2:])
        if self.infos:
            leader_info, follower_info = self._info_arrays(clipped)
            leader["info"] = unsafe({k: from_numpy(v) for k, v in leader_info.items()}, batch_size=self._sizes[0],
                                    device=cpu)
            follower["info"] = unsafe({k: from_numpy(v) for k, v in follower_info.items()}, batch_size=self._sizes[1],
                                      device=cpu)
        root["leader"] = unsafe(leader, batch_size=self._sizes[0], device=cpu)
        root["follower"] = unsafe(follower, batch_size=self._sizes[1], device=cpu)
        if self.with_state:
            root["state"] = from_numpy(self._state())
        out = unsafe(root, batch_size=self.batch_size, device=cpu)
        return out if self.device == _CPU else out.to(self.device)

    def _info_arrays(self, clipped: np.ndarray | None) -> tuple[dict, dict]:
        """The selected infos of every agent, (E, 1) leader and (E, M) followers, views of one float32 array."""
        w, e, m = self.world, self.num_envs, self.n_followers
        names = [n for n in self.infos if n != "active"]
        values = np.empty((len(names), e, m + 1), dtype=np.float32)
        for j, name in enumerate(names):  # one array copy per key (not per agent or formation)
            if name in _METRIC_INFOS:
                values[j] = w.metrics[:, ROW[name]]
            elif name == "connected":  # the leader: the whole team (as parallel_env)
                values[j, :, 0] = (w.visible | ~w.active[:, 1:]).all(axis=1)
                values[j, :, 1:] = w.visible
            elif name == "action_clipped":
                values[j] = False if clipped is None else clipped
            else:  # termination_reason
                values[j] = w.reason[:, None]
        leader = {name: values[j, :, :1] for j, name in enumerate(names)}
        follower = {name: values[j, :, 1:] for j, name in enumerate(names)}
        if "active" in self.infos:
            active = w.active.copy()
            leader["active"], follower["active"] = active[:, :1], active[:, 1:]
        return leader, follower

    def _state(self) -> np.ndarray:
        """``parallel_env.state()`` of every formation (E, S) float32: true states, v_hat_L now (the leader observes
        it, in float32 as the state holds it), time k * delta [s]."""
        w = self.world
        n = w.states.shape[1] * w.states.shape[2]
        state = np.empty((self.num_envs, n + 4), dtype=np.float32)
        state[:, :n] = w.states.reshape(self.num_envs, n)
        state[:, n : n + 3] = w.leader_obs[:, self._v_hat]
        state[:, n + 3] = w.k * self._delta
        return state

    def close(self, *, raise_if_closed: bool = True) -> None:
        self.venv.close()
        super().close(raise_if_closed=raise_if_closed)

    def __repr__(self) -> str:
        return (f"FormationTorchRLEnv({self.venv.scenario.name!r}, num_envs={self.num_envs}, "
                f"device={self.device}, infos={self.infos})")


_CPU = torch.device("cpu")


def _flag_spec(shape: tuple[int, ...], device: torch.device) -> Categorical:
    return Categorical(n=2, shape=torch.Size(shape), dtype=torch.bool, device=device)


def _selected_infos(infos: Sequence[str] | str | None) -> tuple[str, ...]:
    if infos is None:
        return ()
    if isinstance(infos, str):
        if infos != "all":
            raise ValueError(f"infos must be 'all' or a sequence of names from {INFO_KEYS}, got {infos!r}")
        return INFO_KEYS
    names = tuple(infos)
    unknown = [n for n in names if n not in INFO_KEYS]
    if unknown:
        raise ValueError(f"unknown info name(s) {unknown}; known: {list(INFO_KEYS)}")
    if len(set(names)) != len(names):
        raise ValueError(f"infos names repeat: {list(names)}")
    return names


def _reset_mask(tensordict: TensorDictBase | None, num_envs: int) -> np.ndarray | None:
    """The formations a ``"_reset"`` entry asks to reset (E,) (the root's, else any of a group's), or None."""
    if tensordict is None:
        return None
    keys = [key for key in ("_reset", ("leader", "_reset"), ("follower", "_reset")) if key in tensordict.keys(True)]
    if not keys:
        return None
    mask = np.zeros(num_envs, dtype=np.bool_)
    for key in keys[:1] if keys[0] == "_reset" else keys:
        mask |= tensordict.get(key).reshape(num_envs, -1).any(dim=1).cpu().numpy()
    return mask


def _numpy_actions(action: torch.Tensor, group: str) -> np.ndarray:
    """A group's actions as a C-contiguous float32/float64 numpy array (a view of a CPU tensor where possible)."""
    if not isinstance(action, torch.Tensor):
        raise TypeError(f"({group!r}, 'action') must be a tensor, got {type(action).__name__}")
    if action.dtype not in (torch.float32, torch.float64):
        if action.dtype.is_complex or action.dtype == torch.bool:
            raise ValueError(f"({group!r}, 'action') must be real numbers, got dtype {action.dtype}")
        action = action.to(torch.float64)
    a = action.detach().cpu().numpy()
    return a if a.flags.c_contiguous else np.ascontiguousarray(a)
