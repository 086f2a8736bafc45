"""``formation_env.vector_env``: E formations in one object, arrays in and out (no per-agent dicts).

## Description
``FormationVectorEnv`` is the batched world (``formation_env.world``) with B = E formations of one scenario. Each
formation is the task of ``formation_env.parallel_env``; the vector env only changes the packaging: every quantity
is an array with the formation on axis 0 and, for followers, follower i - 1 on axis 1.

## Spaces
* observations ``{"leader": float32 (E, n_L), "followers": float32 (E, M, n_F)}`` (the layouts of
  ``env.observation_layout``: ``layouts["leader"]``, ``layouts["followers"]``);
* actions ``{"leader": (E, 4), "followers": (E, M, 4)}``, normalised in [-1, 1] like the parallel env's (finite
  values outside the box are clipped and flagged in ``infos["action_clipped"]``).

## Step
``obs, rewards, terminated, truncated, infos = venv.step(actions)``: rewards ``{"leader": (E,), "followers":
(E, M)}`` float64; ``terminated``, ``truncated`` bool (E,) (the team of a formation ends together); ``infos`` a dict
of arrays: per follower (E, M) ``formation_error``, ``slot_error``, ``velocity_error``, ``attitude_error``,
``speed``, ``speed_violation``, ``message_age``, ``connected`` (bool), ``action_clipped`` (bool); per formation
(E,) ``leader_formation_error`` (RMS over the followers), ``leader_slot_error``, ``leader_velocity_error``,
``leader_attitude_error``, ``leader_speed``, ``leader_speed_violation``, ``leader_action_clipped`` and
``termination_reason`` (int codes, ``formation_env.TERMINATION_REASONS``). The privileged quantities
(``formation_env.PRIVILEGED_INFOS``: errors, speed) are for evaluation, not inputs. ``active`` (E, M) bool says which
followers are in the team: with the option ``failure_follower`` a follower fails at ``failure_time`` (``failed``
(E, M) is True in that step); from then on its reward is 0, its action is ignored and its observation and infos
are not meaningful, until its formation resets.

## Autoreset: Gymnasium's ``SAME_STEP`` mode (default) or ``NEXT_STEP`` (``autoreset_mode="next_step"``)
``SAME_STEP``: a formation whose episode ends in a step is reset inside that same step: the returned ``obs`` and
``infos`` rows of that formation are the first of its next episode, while ``rewards``, ``terminated`` and
``truncated`` belong to the step that ended it. Then (only in steps where some formation ended) ``infos`` also holds

* ``final_obs``: ``{"leader": (E, n_L), "followers": (E, M, n_F)}``, the observations the step reached, in the rows
  of the formations that ended (the other rows are zero);
* ``final_info``: the infos dict (same keys) of the step, in the same rows;
* ``_final_obs``, ``_final_info``: bool (E,), which formations ended (Gymnasium's mask convention).

``NEXT_STEP`` (as Gymnasium's ``SyncVectorEnv`` default): the step that ends an episode returns that step's own
``obs`` and ``infos`` rows (no ``final_obs``); the formation stays at its final state (``true_states``,
``render``) until the next ``step``, which resets it and returns its first observation and reset infos, with reward
0 and ``terminated`` / ``truncated`` False; the actions given to it in that step are ignored (they must still be
finite, and their ``action_clipped`` reads False). Gymnasium's observation wrappers (``NormalizeObservation``,
``TransformObservation``, ``DtypeObservation``, ``FlattenObservation``) need this mode. Both modes fly the same
episodes (same starts, transitions and draws from each formation's generator, bit for bit): only the delivery
differs (``tests/test_vector_modes.py``).

``metadata["autoreset_mode"]`` says which (``gymnasium.vector.AutoresetMode``). An autoreset does not re-seed: each
formation continues its own generator, like ``parallel_env.reset()`` without a seed.

## Rendering
``render_mode="rgb_array"``: ``render()`` returns a ``Sequence`` of E frames, uint8 (H, W, 3), formation e's the one
of ``parallel_env.render`` (``formation_env.rendering.draw_formation``), each drawn when first read (reading item 0
draws one formation), from the states at the call; the follower view returns E * M items (slot e * M + j shows
formation e), so ``gymnasium.wrappers.vector.RecordVideo(view, ..., record_first_only=True)`` records formation 0.

## Buffers (``copy``)
With ``copy=True`` (default) every ``reset`` and ``step`` returns new arrays. With ``copy=False`` they return the
env's own buffers, the same objects every step, overwritten in place by the next ``step`` or ``reset`` (Gymnasium's
``SyncVectorEnv(copy=False)`` convention): no allocation and no new views per step. ``final_obs`` and
``final_info`` are copies either way, and both modes fly bit for bit alike.

## Seeding and identity with ``parallel_env``
``reset(seed=S)`` (or ``vector_env(..., seed=S)`` and a first ``reset()``) seeds formation e with ``S + e``; a list
of E seeds seeds each. Formation e then flies bit for bit like ``parallel_env(...)`` after ``reset(seed=S + e)``,
its automatic resets like ``reset()`` (``tests/test_vector.py``).

## Bad input
Actions that are not a dict with exactly ``leader`` and ``followers``, have a wrong shape, a non-numeric dtype or
NaN/inf raise ``ValueError`` naming the key, formation and agent; the world is left unchanged bit for bit.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from formation_env import actions as act
from formation_env.config import EnvConfig
from formation_env.metrics import vector_metric_infos
from formation_env.observations import ObservationLayout
from formation_env.rendering import BatchRenderer, FormationFrames
from formation_env.scenarios import Scenario, make_scenario
from formation_env.validation import check_int, check_seed, check_steps
from formation_env.world import FormationWorld

LeaderPolicy = Callable[[np.ndarray], np.ndarray]
MAX_NUM_ENVS = 2**31 - 1
"""Largest number of formations (the arrays are indexed in int64; a bound against typos such as 1e12)."""
AUTORESET_MODES = {"same_step": AutoresetMode.SAME_STEP, "next_step": AutoresetMode.NEXT_STEP}
"""The autoreset modes offered (by name; the ``AutoresetMode`` members and their values are accepted too)."""
VECTOR_RENDER_MODES = ("rgb_array",)
RENDER_FPS = 20  # frames per second of a recording (as parallel_env's metadata)


class FormationVectorEnv:
    """E formations of one scenario stepped together (see the module docstring).

    Args:
        scenario: built-in name or ``Scenario``.
        num_envs: E >= 1, the number of formations.
        max_cycles: episode length (default ``scenario.max_cycles``).
        seed: seed of the first ``reset()`` when it is given none (formation e gets ``seed + e``).
        parallel: step the formations on numba's threads when E >= 32 (default); False: on the calling thread.
        copy: True (default): ``reset`` and ``step`` return new arrays every call, which keep their values. False:
            they return the env's own buffers (observations, rewards, flags, infos), overwritten in place by the
            next ``step`` or ``reset`` (as Gymnasium's ``SyncVectorEnv(copy=False)``): no allocation per step, for a
            training loop that consumes each step's arrays before the next (``final_obs`` / ``final_info`` are
            copies either way). Copy what you keep.
        autoreset_mode: ``"same_step"`` (default) or ``"next_step"`` (or the ``gymnasium.vector.AutoresetMode``
            member), see the module docstring.
        render_mode: None (default) or ``"rgb_array"`` (``render()``, module docstring).
        **options: the fields of ``EnvConfig`` (unknown names are rejected).
    """

    metadata = {"name": "formation_vector_v0", "autoreset_mode": AutoresetMode.SAME_STEP,
                "render_modes": list(VECTOR_RENDER_MODES), "render_fps": RENDER_FPS}

    def __init__(self, scenario: str | Scenario = "paper-2", num_envs: int = 1, max_cycles: int | None = None,
                 seed: int | None = None, parallel: bool = True, copy: bool = True,
                 autoreset_mode: str | AutoresetMode = AutoresetMode.SAME_STEP, render_mode: str | None = None,
                 **options: Any) -> None:
        num_envs = check_int("num_envs", num_envs, minimum=1, maximum=MAX_NUM_ENVS)
        seed = check_seed("seed", seed)
        self.config = EnvConfig.from_options(options)
        self.scenario = make_scenario(scenario)
        self.max_cycles = check_steps("max_cycles", self.scenario.max_cycles if max_cycles is None else max_cycles)
        self.num_envs = num_envs
        self.n_followers = m = self.scenario.n_followers
        self.copy = bool(copy)
        self.world = FormationWorld(self.scenario, self.num_envs, self.config, self.max_cycles, parallel=parallel,
                                    reuse_outputs=not self.copy)
        self.layouts = {"leader": self.world.builder.leader, "followers": self.world.builder.follower}
        self.single_observation_space = spaces.Dict({
            "leader": self.world.builder.leader.space(),
            "followers": batch_space(self.world.builder.follower.space(), m),
        })
        box = spaces.Box(-1.0, 1.0, (act.ACTION_DIM,), np.float32)
        self.single_action_space = spaces.Dict({"leader": box, "followers": batch_space(box, m)})
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._seed = seed
        self._started = False
        self._all_active: np.ndarray | None = None  # the constant team infos without failures
        self._action_rows = np.empty((self.num_envs, m + 1, act.ACTION_DIM))
        self._clipped = np.zeros((self.num_envs, m + 1), dtype=np.bool_)  # copy=False: the one flags buffer
        self._views: tuple[dict, dict, dict] | None = None  # copy=False: obs, rewards, infos views, built once
        self.closed = False
        self.final_true_states: np.ndarray | None = None
        """The true states (E, M + 1, 13) of the formations that ended in the last step with an end, in their rows
        (other rows zero), taken before their autoreset: for evaluation (privileged, like ``true_states``)."""
        self._init_modes(autoreset_mode, render_mode)

    def _init_modes(self, autoreset_mode: str | AutoresetMode, render_mode: str | None) -> None:
        """The autoreset and render modes (module docstring); the instance's own ``metadata`` records them."""
        self.autoreset_mode = _autoreset_mode(autoreset_mode)
        if render_mode is not None and render_mode not in VECTOR_RENDER_MODES:
            raise ValueError(f"render_mode must be one of {list(VECTOR_RENDER_MODES)} or None, got {render_mode!r}")
        self.render_mode = render_mode
        self.metadata = {**type(self).metadata, "autoreset_mode": self.autoreset_mode}
        self._pending = np.empty(0, dtype=np.int64)  # NEXT_STEP: the formations to reset in the next step
        self._renderer: BatchRenderer | None = None

    # ------------------------------------------------------------------ helpers

    def observation_layout(self, group: str) -> ObservationLayout:
        """The named layout of the ``"leader"`` or ``"followers"`` observations (last axis)."""
        if group not in self.layouts:
            raise ValueError(f"unknown group {group!r}; groups: {list(self.layouts)}")
        return self.layouts[group]

    def true_states(self) -> np.ndarray:
        """True states (E, M + 1, 13) (for evaluation; not part of any observation)."""
        return self.world.states.copy()

    @property
    def elapsed_steps(self) -> np.ndarray:
        """Control steps since each formation's last reset (E,)."""
        return self.world.k.copy()

    # ------------------------------------------------------------------ reset / step

    def reset(self, *, seed: int | Sequence[int] | None = None, options: dict[str, Any] | None = None):
        """Reset every formation; returns ``obs, infos`` (module docstring). ``seed``: an int S (formation e gets
        S + e), a sequence of E ints, or None (the constructor's seed at the first reset, else each formation
        continues its own generator)."""
        self._check_open("reset()")
        if options is not None and not isinstance(options, Mapping):
            raise TypeError(f"reset options must be a dict or None, got {type(options).__name__} {options!r}")
        if options:  # a warning, as parallel_env's (which takes initial_states, this env none)
            gymnasium.logger.warn(f"vector_env.reset: ignoring unknown option(s) {sorted(options, key=str)}")
        seeds = self._seeds(seed)
        world = self.world
        for e, s in enumerate(seeds):
            if s is not None or world.rngs[e] is None:
                world.seed(e, s)
        world.reset_formations(np.arange(self.num_envs))
        self._started = True
        self._pending = np.empty(0, dtype=np.int64)
        clipped = np.zeros((self.num_envs, self.n_followers + 1), dtype=bool) if self.copy else self._clipped
        clipped[...] = False
        obs, _, infos = self._outputs(clipped)
        return obs, infos

    def _seeds(self, seed: int | Sequence[int] | None) -> list[int | None]:
        if seed is None:
            seed = self._seed if not self._started else None
            if seed is None:
                return [None] * self.num_envs
        if not isinstance(seed, Sequence | np.ndarray) or isinstance(seed, str | bytes):
            first = check_seed("reset seed", seed)  # an int (or a numpy integer), the one rule of both envs
            check_seed(f"reset seed + {self.num_envs - 1} (the last formation's)", first + self.num_envs - 1)
            return [first + e for e in range(self.num_envs)]
        if len(seed) != self.num_envs:
            raise ValueError(f"reset seed: a sequence of seeds must have one per formation ({self.num_envs}), got "
                             f"{len(seed)}: {seed!r}")
        return [check_seed(f"reset seed[{e}]", s, allow_none=False) for e, s in enumerate(seed)]

    def step(self, actions: dict[str, np.ndarray]):
        """One control step of every formation (module docstring)."""
        self._check_open("step()")
        if not self._started:
            raise RuntimeError("step() called before reset(); call reset() first")
        clipped = self._validated_actions(actions)
        if self.autoreset_mode is AutoresetMode.NEXT_STEP:
            return self._step_next(clipped)
        world = self.world
        n_ended = world.step(self._action_rows)  # the rewards and flags too, in the compiled step
        obs, rewards, infos = self._outputs(clipped)
        terminated, truncated = world.terminated, world.truncated
        if n_ended:
            done = terminated | truncated
            ended = np.flatnonzero(done)
            final_obs = {key: _rows_of(value, ended) for key, value in obs.items()}
            final_info = {key: _rows_of(value, ended) for key, value in infos.items()}
            self.final_true_states = _rows_of(world.states, ended)  # before the autoreset (evaluation only)
            world.reset_formations(ended, fresh_outputs=False)  # writes the new episodes' rows into obs, infos
            clipped[ended] = False
            if world.plant.failure_follower:  # active / failed are copies: take the new episodes' rows
                infos.update(self._team_infos())
            infos.update(final_obs=final_obs, final_info=final_info, _final_obs=done, _final_info=done.copy())
        return obs, rewards, terminated, truncated, infos

    def _step_next(self, clipped: np.ndarray):
        """``step`` in the ``NEXT_STEP`` mode. The formations that ended in the previous step are reset here, with
        the draws a ``SAME_STEP`` autoreset would have made there: each one's generator is saved, the formation is
        reset so that the batched step has a valid state to step (that step of it is discarded), then its generator
        is restored and it is reset again, with reward 0 and no end flags (so the same episodes in both modes)."""
        world, pending = self.world, self._pending
        if pending.size:
            saved = [world.rngs[b].bit_generator.state for b in pending.tolist()]
            world.reset_formations(pending)  # a state to step from (new output arrays: the last step's keep theirs)
        world.step(self._action_rows)
        if pending.size:
            for b, state in zip(pending.tolist(), saved):
                world.rngs[b].bit_generator.state = state
            world.reset_formations(pending, fresh_outputs=False)  # the autoreset itself: writes their rows
            world.reward[pending] = 0.0
            world.terminated[pending] = world.truncated[pending] = False
            clipped[pending] = False
        obs, rewards, infos = self._outputs(clipped)
        self._pending = np.flatnonzero(world.terminated | world.truncated)
        return obs, rewards, world.terminated, world.truncated, infos

    def render(self) -> FormationFrames | None:
        """The E frames of the formations now (module docstring), or None (with a warning) without a render mode."""
        return self._frames(1)

    def _frames(self, repeat: int) -> FormationFrames | None:
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; make the env with render_mode='rgb_array'")
            return None
        if not self._started:
            raise RuntimeError("render() called before reset(); call reset() first")
        if self._renderer is None:
            sc = self.scenario
            self._renderer = BatchRenderer(self.num_envs, sc.sensing_radius, sc.chi_hat_FL_array, sc.delta, RENDER_FPS)
        return self._renderer.frames(self.world.states, self.world.k, repeat)

    def _observations(self) -> dict[str, np.ndarray]:
        return {"leader": self.world.leader_obs, "followers": self.world.follower_obs}

    def _outputs(self, clipped: np.ndarray) -> tuple[dict, dict, dict]:
        """Observations, rewards and infos of the last step: views into the world's outputs (new arrays every step,
        or with ``copy=False`` the same buffers, whose views are built once)."""
        if self.copy:
            reward = self.world.reward
            return self._observations(), {"leader": reward[:, 0], "followers": reward[:, 1:]}, self._infos(clipped)
        if self._views is None:
            reward = self.world.reward
            self._views = (self._observations(), {"leader": reward[:, 0], "followers": reward[:, 1:]},
                           self._infos(clipped))
        obs, rewards, infos = self._views
        infos = dict(infos)
        if self.world.plant.failure_follower:
            infos.update(self._team_infos())
        return dict(obs), dict(rewards), infos

    def _infos(self, clipped: np.ndarray) -> dict[str, np.ndarray]:
        """Views into the world's outputs of this step (an autoreset writes the new episodes' rows into them, after
        ``final_info`` was copied)."""
        return {
            **vector_metric_infos(self.world.metrics),  # formation_env.metrics: name (E, M), leader_<name> (E,)
            "connected": self.world.visible, "action_clipped": clipped[:, 1:], "leader_action_clipped": clipped[:, 0],
            "termination_reason": self.world.reason,
            **self._team_infos(),
        }

    def _team_infos(self) -> dict[str, np.ndarray]:
        """``active`` / ``failed`` (E, M): copies with the option ``failure_follower``, else constant read-only ones."""
        if self.world.plant.failure_follower:
            return {"active": self.world.active[:, 1:].copy(), "failed": self.world.failed_now[:, 1:].copy()}
        if self._all_active is None:
            self._all_active = np.ones((self.num_envs, self.n_followers), dtype=bool)
            self._none_failed = np.zeros((self.num_envs, self.n_followers), dtype=bool)
            self._all_active.flags.writeable = self._none_failed.flags.writeable = False
        return {"active": self._all_active, "failed": self._none_failed}

    def _validated_actions(self, actions: dict[str, np.ndarray]) -> np.ndarray:
        """Packs the actions, clipped into the box, into ``self._action_rows`` (E, M + 1, 4) float64; returns the
        clipped flags (E, M + 1) (a new array, or with ``copy=False`` the one buffer); raises ValueError (then
        nothing was written)."""
        e, m = self.num_envs, self.n_followers
        if not isinstance(actions, dict) or len(actions) != 2 or "leader" not in actions or "followers" not in actions:
            keys = sorted(actions) if isinstance(actions, dict) else type(actions).__name__
            raise ValueError(f"actions must be a dict with exactly the keys 'leader' and 'followers', got {keys}")
        leader = _action_array(actions["leader"], "leader", (e, act.ACTION_DIM))
        followers = _action_array(actions["followers"], "followers", (e, m, act.ACTION_DIM))
        clipped = self._clipped if not self.copy else np.empty((e, m + 1), dtype=np.bool_)
        bad = act.pack_actions(leader, followers, self._action_rows, clipped)
        if bad >= 0:
            formation, agent = divmod(bad, m + 1)
            who = "leader" if agent == 0 else f"follower_{agent}"
            row = leader[formation] if agent == 0 else followers[formation, agent - 1]
            raise ValueError(f"actions of formation {formation}, {who}, are not finite: {row.astype(np.float64)!r}")
        return clipped

    def follower_view(self, leader: str | LeaderPolicy = "hover") -> FollowerVectorEnv:
        """This env as a ``gymnasium.vector.VectorEnv`` over the E * M followers (``FollowerVectorEnv``)."""
        return FollowerVectorEnv(self, leader)

    def _check_open(self, what: str) -> None:
        if self.closed:
            raise RuntimeError(f"{what} called after close(); make a new vector_env")

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self.closed = True

    def __repr__(self) -> str:
        return f"FormationVectorEnv({self.scenario.name!r}, num_envs={self.num_envs})"


class FollowerVectorEnv(gymnasium.vector.VectorEnv):
    """The followers of a ``FormationVectorEnv`` as a ``gymnasium.vector.VectorEnv`` for single-policy libraries.

    Slot ``e * M + j`` is ``follower_{j+1}`` of formation e (one shared policy, parameter sharing); the leader of
    every formation flies a fixed batched policy, ``leader(obs (E, n_L)) -> actions (E, 4)`` (``"hover"``: zeros).
    Observations (E * M, n_F) float32, rewards (E * M,), terminated / truncated (E * M,) (a formation's followers
    end together), infos a dict of (E * M,) arrays (per-formation values repeated per follower). Autoreset: the
    vector env's mode (``metadata["autoreset_mode"]``); in ``SAME_STEP`` ``infos["final_obs"]`` is an (E * M, n_F)
    array (rows valid where ``infos["_final_obs"]``). ``render()`` (the vector env's ``render_mode``): E * M frames,
    slot e * M + j showing formation e (module docstring).
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": list(VECTOR_RENDER_MODES),
                "render_fps": RENDER_FPS}

    def __init__(self, venv: FormationVectorEnv, leader: str | LeaderPolicy = "hover") -> None:
        if leader == "hover":
            leader = _hover_leader
        elif not callable(leader):
            raise ValueError(f"leader must be 'hover' or a callable obs (E, n_L) -> actions (E, 4), got {leader!r}")
        self.venv = venv
        self.leader = leader
        self.metadata = {**type(self).metadata, "autoreset_mode": venv.autoreset_mode}
        self.render_mode = venv.render_mode
        self.n_followers = venv.n_followers
        self.num_envs = venv.num_envs * venv.n_followers
        self.single_observation_space = venv.layouts["followers"].space()
        self.single_action_space = spaces.Box(-1.0, 1.0, (act.ACTION_DIM,), np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._leader_obs: np.ndarray | None = None

    def reset(self, *, seed: int | Sequence[int] | None = None, options: dict[str, Any] | None = None):
        obs, infos = self.venv.reset(seed=seed, options=options)
        self._leader_obs = obs["leader"]
        return self._flat_obs(obs), self._flat_infos(infos)

    def step(self, actions: np.ndarray):
        if self._leader_obs is None:
            raise RuntimeError("step() called before reset(); call reset() first")
        a = actions if isinstance(actions, np.ndarray) else np.asarray(actions)
        if a.shape != (self.num_envs, act.ACTION_DIM):
            raise ValueError(f"actions must have shape {(self.num_envs, act.ACTION_DIM)}, got {a.shape}")
        leader_actions = np.asarray(self.leader(self._leader_obs))
        obs, rewards, terminated, truncated, infos = self.venv.step(
            {"leader": leader_actions, "followers": a.reshape(self.venv.num_envs, self.n_followers, -1)})
        self._leader_obs = obs["leader"]
        m = self.n_followers
        flat_infos = self._flat_infos({k: v for k, v in infos.items() if k not in ("final_obs", "final_info")})
        if "final_obs" in infos:
            flat_infos["final_obs"] = self._flat_obs(infos["final_obs"])
            flat_infos["final_info"] = self._flat_infos(infos["final_info"])
        return (self._flat_obs(obs), rewards["followers"].reshape(-1), np.repeat(terminated, m),
                np.repeat(truncated, m), flat_infos)

    def _flat_obs(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        return obs["followers"].reshape(self.num_envs, -1)

    def _flat_infos(self, infos: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        m = self.n_followers
        return {k: v.reshape(-1) if v.ndim == 2 else np.repeat(v, m) for k, v in infos.items()}

    def render(self) -> FormationFrames | None:
        """E * M frames (slot e * M + j: formation e), each formation drawn when one of its slots is first read."""
        return self.venv._frames(self.n_followers)

    def close_extras(self, **kwargs: Any) -> None:
        self.venv.close()


def _action_array(value: Any, key: str, shape: tuple[int, ...]) -> np.ndarray:
    """``actions[key]`` as a C-contiguous float32 or float64 array of ``shape``; raises ValueError naming the key."""
    a = value if isinstance(value, np.ndarray) else np.asarray(value)
    if a.dtype.kind not in "fiu":
        raise ValueError(f"actions[{key!r}] must be real numbers, got dtype {a.dtype}")
    if a.shape != shape:
        raise ValueError(f"actions[{key!r}] must have shape {shape}, got {a.shape}")
    if a.dtype != np.float32 and a.dtype != np.float64:
        a = a.astype(np.float64)
    return a if a.flags.c_contiguous else np.ascontiguousarray(a)


def _autoreset_mode(value: str | AutoresetMode) -> AutoresetMode:
    """The ``AutoresetMode`` of ``"same_step"`` / ``"next_step"``, a member or its value; raises ValueError."""
    by_name = {**AUTORESET_MODES, **{m.value: m for m in AUTORESET_MODES.values()}}
    mode = value if isinstance(value, AutoresetMode) else by_name.get(value) if isinstance(value, str) else None
    if mode not in AUTORESET_MODES.values():
        raise ValueError(f"autoreset_mode must be one of {list(AUTORESET_MODES)} (or the AutoresetMode members), "
                         f"got {value!r}")
    return mode


def _rows_of(array: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Zeros shaped like ``array`` holding its ``rows`` (the final observations / infos of the ended formations)."""
    out = np.zeros_like(array)
    out[rows] = array[rows]
    return out


def _hover_leader(obs: np.ndarray) -> np.ndarray:
    return np.zeros((obs.shape[0], act.ACTION_DIM), dtype=np.float32)
