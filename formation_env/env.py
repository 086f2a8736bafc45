"""The PettingZoo ``ParallelEnv``: glue between dynamics, sensing, communication, observations and rewards.

## Description
M + 1 quadrotors (eq. 1) fly a leader-follower formation (Dias et al., "Decentralized Formation Control for Multiple
Quadrotors under Unidirectional Communication Constraints"). Only the leader knows the reference velocity v_hat_L
(eq. 19); it broadcasts w_L = [xi_L, v_hat_L] one way (eq. 8). Every agent senses range and body-frame bearing to
its neighbours inside the radius r (eqs. 5-6). Followers must hold their offsets chi_hat_{F_i L} (eq. 7).

## Agents
``leader``, ``follower_1`` ... ``follower_M``. The team ends together: ``agents`` equals ``possible_agents``
until the episode ends, then is empty. One exception, the option ``failure_follower``: at ``failure_time`` that
follower's motors stop; in that step it is terminated (its ``termination_reason`` is "failed") and it leaves
``agents``, while the team goes on without it (out of the leader's sensing, cost and the termination checks).

## Action space
``Box(-1, 1, (4,), float32)`` per agent: normalised [thrust, tau_x, tau_y, tau_z], mapped into U of eq. 4
(``formation_env.actions``); 0 = hover. Finite values outside the box are clipped (``info["action_clipped"]``);
NaN/inf, a wrong shape or a non-numeric dtype raise ``ValueError`` naming the agent, and leave the env unchanged.

## Observation space
Flat float32 ``Box`` per agent with a named layout (``env.observation_layout(agent)``, see
``formation_env.observations``). All followers share one space.

## Rewards
The negative of each agent's own stage cost (eqs. 12, 17) at the state reached, plus penalties for leaving the
leader's radius and for exceeding v_max (``formation_env.rewards``). A step that ends in a non-finite or
out-of-bounds state costs every agent ``CostWeights.crash_penalty`` (1000) instead.

## Episode end
Terminated (all agents) when a quad tilts past ``scenario.max_tilt_deg``, two quads come closer than
``scenario.collision_distance``, the state is not finite or leaves ``termination.STATE_BOUNDS``, or (option) a
follower is disconnected; truncated at ``max_cycles`` steps. ``info["termination_reason"]`` says which, as an int
code (0 = not terminated; ``formation_env.TERMINATION_REASONS[code]`` is its name), so that every info value is a
number.

## Infos
``formation_error`` is ||e_{F_i L}|| of eq. 9b, in the follower's *body* frame (the leader's: the followers' RMS):
a follower yawed by psi on the slot rotated by psi about the leader reads 0. ``slot_error`` is the inertial
distance to the slot ||x_L - chi_hat_{F_i L} - x_F|| (R_hat = I, section 5), which that follower does not meet.
The keys in ``PRIVILEGED_INFOS`` are computed from the true, noise-free state: for evaluation only, never as a
policy's input. The others (``connected``, ``action_clipped``, ``message_age``, ``termination_reason``) hold
what the agent observes or did.

## Arguments
``parallel_env(scenario="paper-2", max_cycles=None, render_mode=None, **options)``: ``scenario`` is a built-in
name or a ``Scenario``; ``max_cycles`` defaults to ``scenario.max_cycles`` (800 steps = 40 s); ``options`` are the
fields of ``EnvConfig`` (unknown names are rejected). ``reset(seed=..., options={"initial_states": (M+1, 13)})``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from formation_env import actions as act
from formation_env import dynamics
from formation_env.config import EnvConfig
from formation_env.metrics import PRIVILEGED_INFOS, agent_info  # noqa: F401 (PRIVILEGED_INFOS: re-exported)
from formation_env.observations import ObservationLayout
from formation_env.scenarios import Scenario, make_scenario
from formation_env.termination import FAILED_CODE, STATE_BOUNDS, TERMINATION_CODES, start_problem
from formation_env.validation import check_seed, check_steps
from formation_env.world import FormationWorld

LEADER = "leader"
RESET_OPTIONS = ("initial_states",)
STATE_FIELDS = (("x", slice(0, 3)), ("v", slice(3, 6)), ("q", slice(6, 10)), ("omega", slice(10, 13)))


class FormationParallelEnv(ParallelEnv):
    """Decentralised leader-follower quadrotor formation (see the module docstring for the full description)."""

    metadata = {"name": "formation_v0", "render_modes": ["human", "rgb_array"], "render_fps": 20,
                "is_parallelizable": True}

    def __init__(
        self,
        scenario: str | Scenario = "paper-2",
        max_cycles: int | None = None,
        render_mode: str | None = None,
        **options: Any,
    ) -> None:
        self.config = EnvConfig.from_options(options)
        self.scenario = make_scenario(scenario)
        self.max_cycles = check_steps("max_cycles", self.scenario.max_cycles if max_cycles is None else max_cycles)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.render_mode = render_mode
        sc = self.scenario
        self.n_followers = sc.n_followers
        self.possible_agents = [LEADER] + [f"follower_{i}" for i in range(1, self.n_followers + 1)]
        self.agents: list[str] = []
        # the whole simulation, B = 1; its output buffers are reused (each step copies them into the dicts)
        self._world = FormationWorld(sc, 1, self.config, self.max_cycles, reuse_outputs=True)
        self._params = self._world.params
        self._obs = self._world.builder
        self._action_spaces = {a: spaces.Box(-1.0, 1.0, (act.ACTION_DIM,), np.float32) for a in self.possible_agents}
        leader_space, follower_space = self._obs.leader.space(), self._obs.follower.space()
        self._observation_spaces = {a: follower_space for a in self.possible_agents[1:]}
        self._observation_spaces[LEADER] = leader_space
        n_state = (self.n_followers + 1) * dynamics.STATE_DIM + 4
        self.state_space = spaces.Box(-np.inf, np.inf, (n_state,), np.float32)
        self._has_reset = False
        self._renderer = None

    # ------------------------------------------------------------------ spaces and helpers

    def observation_space(self, agent: str) -> spaces.Box:
        return self._observation_spaces[self._check_agent(agent)]

    def action_space(self, agent: str) -> spaces.Box:
        return self._action_spaces[self._check_agent(agent)]

    def observation_layout(self, agent: str) -> ObservationLayout:
        """The named layout (``.slices``, ``.get(obs, name)``) of ``agent``'s observation."""
        return self._obs.leader if self._check_agent(agent) == LEADER else self._obs.follower

    def agent_index(self, agent: str) -> int:
        """0 for the leader, i for ``follower_i``."""
        return self.possible_agents.index(self._check_agent(agent))

    def agent_params(self, agent: str) -> dynamics.QuadrotorParams:
        """The ``QuadrotorParams`` of ``agent``."""
        return self._params[self.agent_index(agent)]

    def action_to_input(self, agent: str, action: np.ndarray) -> np.ndarray:
        """Physical input [T, tau_x, tau_y, tau_z] that ``agent``'s normalised action commands (eq. 4)."""
        return act.action_to_input(np.clip(action, -1.0, 1.0), self.agent_params(agent))

    def input_to_action(self, agent: str, u: np.ndarray) -> np.ndarray:
        """Normalised float32 action of ``agent`` for the physical input ``u`` (projected into the box)."""
        return act.input_to_action(u, self.agent_params(agent))

    @property
    def time(self) -> float:
        """Simulated time since reset [s]."""
        return self._k * self.scenario.delta

    @property
    def _rng(self) -> np.random.Generator | None:
        return self._world.rngs[0]

    @property
    def _states(self) -> np.ndarray:
        return self._world.states[0]

    @property
    def _k(self) -> int:
        return int(self._world.k[0])

    @_k.setter
    def _k(self, k: int) -> None:  # tests jump ahead without flying
        self._world.k[0] = k

    def _check_agent(self, agent: str) -> str:
        if agent not in self._action_spaces:
            raise ValueError(f"unknown agent {agent!r}; agents: {self.possible_agents}")
        return agent

    # ------------------------------------------------------------------ reset / step

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None):
        # validate everything first: a rejected reset leaves the env (and its generator) as it was
        if options is not None and not isinstance(options, Mapping):
            raise TypeError(f"reset options must be a dict such as {{'initial_states': array}} or None, got "
                            f"{type(options).__name__} {options!r}")
        seed = check_seed("reset seed", seed)
        options = dict(options or {})
        unknown = sorted(set(options) - set(RESET_OPTIONS), key=str)
        if unknown:  # a warning, not an error: PettingZoo's own api tests pass arbitrary reset options
            gymnasium.logger.warn(f"reset: ignoring unknown option(s) {unknown}; valid: {list(RESET_OPTIONS)}")
        given = options.get("initial_states")
        states = self._validated_initial_states(given) if given is not None else None
        if seed is not None or self._rng is None:
            self._world.seed(0, seed)
        if states is None:
            states = self._world.sample_start(self._rng)
        self._world.reset_formations([0], states[None])
        self._has_reset = True
        self.agents = self.possible_agents[:]
        if self._renderer is not None:
            self._renderer.reset()
        observations, _, infos = self._outputs(np.zeros(len(self.possible_agents), dtype=bool))
        if self.render_mode == "human":
            self._render_human()
        return observations, infos

    def step(self, actions: dict[str, np.ndarray]):
        if not self.agents:
            if self._rng is None:
                raise RuntimeError("step() called before reset(); call env.reset() first")
            raise RuntimeError("step() called after the episode ended (agents is empty); call env.reset()")
        live = self.agents
        action_rows, clipped = self._validated_actions(actions)
        if len(live) < len(self.possible_agents):  # a failed follower: its row is ignored (its motors are off)
            index = [self.possible_agents.index(a) for a in live]
            full = np.zeros((len(self.possible_agents), act.ACTION_DIM))
            full_clipped = np.zeros(len(self.possible_agents), dtype=bool)
            full[index], full_clipped[index] = action_rows, clipped
            action_rows, clipped = full, full_clipped
        self._world.step(action_rows[None])  # eqs. 4, 2, 8, 5-6, 12/17, in the world's compiled step
        observations, rewards, infos = self._outputs(clipped, live)
        terminated, truncated = bool(self._world.terminated[0]), bool(self._world.truncated[0])  # the world's
        terminations = dict.fromkeys(live, terminated)
        truncations = dict.fromkeys(live, truncated)
        if self._world.plant.failure_follower and self._world.failed_now[0].any():
            self._leave_team(live, rewards, terminations, truncations, infos)
        if terminated or truncated:
            self.agents = []
        if self.render_mode == "human":
            self._render_human()
        return observations, rewards, terminations, truncations, infos

    def _leave_team(self, live: list[str], rewards: dict, terminations: dict, truncations: dict, infos: dict) -> None:
        """The followers that failed in this step (option ``failure_follower``) are terminated and leave ``agents``."""
        failed = [a for a in live if self._world.failed_now[0, self.possible_agents.index(a)]]
        for agent in failed:
            terminations[agent], truncations[agent] = True, False
            infos[agent]["termination_reason"] = TERMINATION_CODES[FAILED_CODE]
            rewards[agent] = 0.0  # its motors stopped: no stage cost (as in vector_env)
        self.agents = [a for a in live if a not in failed]

    def _outputs(self, clipped: np.ndarray, live: list[str] | None = None):
        """Observations, rewards and infos of the world's last step or reset, as PettingZoo dicts (of the agents
        ``live``, default all)."""
        w = self._world
        leader_obs, follower_obs = w.leader_obs[0].copy(), w.follower_obs[0].copy()
        reason = TERMINATION_CODES[w.reason[0]]  # an int that prints as its name
        agents = self.possible_agents
        observations = {LEADER: leader_obs, **dict(zip(agents[1:], follower_obs))}
        rewards = dict(zip(agents, w.reward[0].tolist()))  # the world's (the last step's; unused after a reset)
        visible = w.visible[0]
        connected = [bool((visible | ~w.active[0, 1:]).all()), *visible.tolist()]  # the leader: the whole team
        # the metric infos (formation_env.metrics), then the others (metrics.INFO_KEYS)
        infos = {a: agent_info(column, c, cl, reason)
                 for a, column, c, cl in zip(agents, w.metrics[0].T.tolist(), connected, clipped.tolist())}
        if live is not None and len(live) < len(agents):
            observations, rewards, infos = ({a: d[a] for a in live} for d in (observations, rewards, infos))
        return observations, rewards, infos

    def _validated_actions(self, actions: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        if not isinstance(actions, dict):
            raise TypeError(f"actions must be a dict agent -> action, got {type(actions).__name__}")
        if len(actions) != len(self.agents) or any(a not in actions for a in self.agents):
            missing = [a for a in self.agents if a not in actions]
            unknown = [a for a in actions if a not in self.agents]
            raise ValueError(f"actions must cover exactly the live agents {self.agents}; "
                             f"missing {missing}, unknown {unknown}")
        rows = np.empty((len(self.agents), act.ACTION_DIM))
        for i, agent in enumerate(self.agents):
            a = actions[agent]
            if not isinstance(a, np.ndarray):
                a = np.asarray(a)
            if a.shape != (act.ACTION_DIM,):
                raise ValueError(f"action of {agent!r} must have shape (4,), got {a.shape}")
            if a.dtype.kind not in "fiu":
                raise ValueError(f"action of {agent!r} must be real numbers, got dtype {a.dtype}")
            rows[i] = a
        clipped = np.empty(len(rows), dtype=np.bool_)
        bad = act.clip_actions(rows, clipped)
        if bad >= 0:
            agent = self.agents[bad]
            raise ValueError(f"action of {agent!r} is not finite: {actions[agent]!r}")
        return rows, clipped

    def check_action(self, agent: str, action: Any) -> None:
        """Raise ``ValueError`` (naming ``agent``) unless ``action`` is a valid action: shape (4,), real, finite.

        ``step`` checks every action this way (in one compiled pass); the AEC view checks each action as it is given.
        """
        self._check_agent(agent)
        a = action if isinstance(action, np.ndarray) else np.asarray(action)
        if a.shape != (act.ACTION_DIM,):
            raise ValueError(f"action of {agent!r} must have shape (4,), got {a.shape}")
        if a.dtype.kind not in "fiu":
            raise ValueError(f"action of {agent!r} must be real numbers, got dtype {a.dtype}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action of {agent!r} is not finite: {action!r}")

    def _validated_initial_states(self, initial_states: Any) -> np.ndarray:
        try:
            states = np.array(initial_states, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"reset option initial_states must be an array of numbers, got {initial_states!r}"
                             ) from exc
        shape = (self.n_followers + 1, dynamics.STATE_DIM)
        if states.shape != shape:
            raise ValueError(f"reset option initial_states must have shape {shape}, got {states.shape}")
        if not np.isfinite(states).all():
            i, j = np.argwhere(~np.isfinite(states))[0]
            raise ValueError(f"reset option initial_states contains non-finite values: {self._field(i, j)} = "
                             f"{float(states[i, j])!r}")
        beyond = np.abs(states) > STATE_BOUNDS
        beyond[:, dynamics.QUAT] = False  # checked as a unit quaternion below
        if beyond.any():
            i, j = np.argwhere(beyond)[0]
            raise ValueError(f"reset option initial_states: {self._field(i, j)} = {float(states[i, j])!r} is "
                             f"outside the physical bound +-{STATE_BOUNDS[j]:g} (termination.STATE_BOUNDS)")
        norms = np.linalg.norm(states[:, dynamics.QUAT], axis=1)
        if np.any(np.abs(norms - 1.0) > 1e-6):
            agent = self.possible_agents[int(np.argmax(np.abs(norms - 1.0)))]
            raise ValueError(f"reset option initial_states: quaternion of {agent!r} is not unit (norm {norms})")
        states[:, dynamics.QUAT] /= norms[:, None]
        problem = start_problem(states, self.possible_agents, self._world._cos_max_tilt,
                                self.scenario.collision_distance, self.config.ground)
        if problem is not None:
            raise ValueError(f"reset option initial_states: {problem}")
        return states

    # ------------------------------------------------------------------ global state, rendering

    def _field(self, row: int, column: int) -> str:
        """``"omega[1] of 'follower_2'"`` for entry (row, column) of the (M + 1, 13) states."""
        name, sl = next((n, s) for n, s in STATE_FIELDS if s.start <= column < s.stop)
        return f"{name}[{column - sl.start}] of {self.possible_agents[row]!r}"

    def _require_reset(self, what: str) -> None:
        if not self._has_reset:  # as Gymnasium's OrderEnforcing wrapper would: no zeros before the first reset
            raise RuntimeError(f"{what} called before reset(); call env.reset() first")

    def state(self) -> np.ndarray:
        """Global state for centralised critics: all states (M+1)x13, v_hat_L now (3), time [s] (1); float32."""
        self._require_reset("state()")
        return np.concatenate([self._states.ravel(), self._world.v_hat_at(0), [self.time]]).astype(np.float32)

    def positions(self) -> np.ndarray:
        """True positions (M + 1, 3) [m] (privileged: for plotting and evaluation; not part of any observation)."""
        self._require_reset("positions()")
        return self._states[:, 0:3].copy()

    def true_states(self) -> np.ndarray:
        """True states (M + 1, 13), row 0 the leader, columns x, v, q (xyzw), omega (privileged: for plotting and
        evaluation; not part of any observation)."""
        self._require_reset("true_states()")
        return self._states.copy()

    def _render_human(self) -> None:
        """Render in ``human`` mode inside reset/step: a failing render warns, it never breaks the step."""
        try:
            self.render()
        except Exception as exc:  # noqa: BLE001 - the step's results matter more than a frame
            gymnasium.logger.warn(f"render failed ({type(exc).__name__}: {exc}); the step's results are kept")

    def render(self, mode: str | None = None) -> np.ndarray | None:
        """Draw the formation in the ``render_mode`` given at construction. ``mode`` is accepted and ignored (old
        Gym / RLlib wrappers pass one)."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' or 'human'")
            return None
        self._require_reset("render()")
        from formation_env.rendering import FormationRenderer, draw_formation

        if self._renderer is None:
            self._renderer = FormationRenderer(self.render_mode, self.scenario.sensing_radius, self.n_followers,
                                               fps=self.metadata["render_fps"])
        return draw_formation(self._renderer, self._states, self.scenario.chi_hat_FL_array,
                              self.scenario.sensing_radius, self.time)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
