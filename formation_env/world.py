"""The batched world: B formations of M + 1 quadrotors stepped together in compiled code.

One ``FormationWorld`` holds the states ``(B, M + 1, 13)`` of B independent formations of one scenario, each with its
own step counter, broadcast channel (eq. 8: loss, delay, message age) and seeded generator. One ``step`` maps every
formation's normalised actions to inputs (eq. 4), integrates eq. 2, broadcasts w_L (eq. 8), senses (eqs. 5-6),
fills the observations, evaluates the stage costs (eqs. 9, 12, 17) and the termination checks, all in one compiled
pass over the formations (``numba`` ``prange``: parallel when B is large enough to pay for the threads).

With the robustness conditions of ``formation_env.disturbances`` on (model mismatch, wind, lag, faults, a failed
follower), the step integrates the true plant instead, in its own compiled build; ``formation_env.paths`` gives each
formation its own reference table.

Nothing here is a second copy of the physics: the per-formation work calls the same kernels as the rest of the
package (``dynamics._step_batch``, ``actions._action_to_input_rows``, ``sensing.relative_geometry`` /
``_measure_rows``, ``communication.transmit_row``, ``observations._fill_observations``, ``rewards.stage_costs``,
``termination._check``). ``FormationParallelEnv`` is the world with B = 1; ``formation_env.vector_env`` is the world
with B = ``num_envs``. Random draws (start states, message loss, sensing noise) come from each formation's own
generator in the same order as a single env, so formation b flies bit for bit like a ``parallel_env`` seeded alike.

Threads: the parallel kernels run on numba's ``workqueue`` threading layer (``THREADING_LAYER``, set before the first
parallel call unless the user chose a layer with ``NUMBA_THREADING_LAYER`` or ``numba.config.THREADING_LAYER``).
numba's default, OpenMP (``omp``), binds its loop to whichever libgomp the process holds in its global scope, and
``import torch`` puts torch's own ``torch/lib/libgomp.so.1`` there (``LD_DEBUG=bindings`` shows numba's ``omppool``
bound to it): the step then ran in torch's OpenMP pool, which read its wait policy at ``import torch``, before this
module could set ``OMP_WAIT_POLICY=PASSIVE``, and spin-waited. On the shared 2-core machine, loaded, that made
``vector_env("paper-2", 64)`` 14x slower with torch imported first (10.8k against 157k agent-steps/s, alternated
runs; ``OMP_WAIT_POLICY=PASSIVE`` in the shell restored it). ``workqueue`` is numba's own pthread pool, no OpenMP:
its idle threads block, and no import order hands it to another runtime; without torch it was as fast as ``omp``
with passive waiting. Its limits (no nested parallelism, no concurrent launches from two threads) do not bind here:
the kernels hold the GIL and call no parallel code. ``formation-env bench env`` prints the step with and without
torch imported (``baselines/bench_vector.py``). What this cannot fix: torch's own pool, when torch runs ops between
the steps, spins after each (its wait policy is read at ``import torch``); there ``OMP_WAIT_POLICY=PASSIVE`` in the
environment before Python starts (or ``torch.set_num_threads(1)``) is the user's lever (docs/vector-env.md, "Threads").

The world's arrays are declared once, ``WORLD_ARRAYS`` (name, shape, dtype, role, meaning): the arena the kernels
read (``ARENA_FIELDS``), the output arrays and the kernels' arguments are built from it, and every array is checked
against it. Both kernels take the arena and its layout, then one tuple per declaration: ``state`` (``KERNEL_FIELDS``),
``outputs`` (``OUTPUT_FIELDS``), ``task`` (the constants of ``TASK_FIELDS``), and read each entry at its declared
index (``outputs[_REASON]``, a compile-time constant), never at a hand-kept position in a long argument list.

Per-agent metrics of the last step, ``metrics`` (B, len(METRICS), M + 1): the rows that ``formation_env.metrics``
declares (``METRICS``: name, unit, scope, meaning), in its order; the kernels write them at its row constants.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass

import numba
import numpy as np
from gymnasium.utils import seeding

from formation_env import actions as act
from formation_env import dynamics
from formation_env.communication import MESSAGE_DIM, draw_deliveries, transmit_row
from formation_env.config import EnvConfig
from formation_env.disturbances import _plant_inputs, _rest_on_ground
from formation_env.metrics import (
    ATTITUDE_ERROR,
    COST,
    FORMATION_ERROR,
    MESSAGE_AGE,
    METRIC_NAMES,  # noqa: F401 (formation_env.world.METRIC_NAMES, which the docs name)
    N_METRICS,
    SLOT_ERROR,
    SPEED,
    SPEED_VIOLATION,
    VELOCITY_ERROR,
)
from formation_env.observations import ObservationBuilder, _fill_observations
from formation_env.paths import PATHS
from formation_env.rewards import CostWeights, input_scale, slot_errors, stage_costs
from formation_env.scenarios import DisplacedStart, ReferenceTable, Scenario
from formation_env.sensing import _measure_rows, draw_noise, relative_geometry
from formation_env.termination import DISCONNECTED_CODE, STATE_BOUNDS, TERMINATION_REASONS, UNDEFINED_COST, _check

UNDEFINED_COST_CODES = np.array([TERMINATION_REASONS.index(r) for r in UNDEFINED_COST], dtype=np.int64)
PARALLEL_MIN_FORMATIONS = 32  # below this, the serial kernel is faster than waking numba's threads


@dataclass(frozen=True)
class WorldArray:
    """One array of ``FormationWorld``, declared in ``WORLD_ARRAYS``.

    Attributes:
        name: the world's attribute.
        shape: its axes, ints or symbols: ``B`` formations, ``M`` followers, ``A`` = M + 1 agents (column 0 the
            leader), ``BA`` = B (M + 1) agent rows, ``H`` = d + 1 slots of the broadcast's delay line, ``D_L`` /
            ``D_F`` the leader's / a follower's observation size.
        dtype: its numpy dtype.
        role: ``"arena"``: a float64 array the kernels read, held in the arena (``ARENA_FIELDS``); ``"kernel"``:
            an integer or boolean per-formation state the kernels read and write, passed to them as one tuple
            (``KERNEL_FIELDS``); ``"state"``: per-formation state kept beside them (the host's draws); ``"output"``:
            written by every step and reset (new arrays each time unless ``reuse_outputs``), passed as one tuple
            (``OUTPUT_FIELDS``).
        meaning: what it holds.
    """

    name: str
    shape: tuple
    dtype: type
    role: str
    meaning: str


_F64, _I64, _BOOL = np.float64, np.int64, np.bool_
WORLD_ARRAYS = (
    WorldArray("_limit_rows", ("BA", act.LIMIT_DIM), _F64, "arena",
               "each agent's packed input limits [hover_thrust, thrust_max, a_l / 4, tau_z_max] (eq. 4)"),
    WorldArray("_param_rows", ("BA", dynamics.PARAM_DIM), _F64, "arena",
               "each agent's packed airframe [mass, Jxx, Jyy, Jzz, gravity] (drawn per episode with `airframe`)"),
    WorldArray("history", ("B", "H", MESSAGE_DIM), _F64, "arena", "the broadcast's delay line of w_L (eq. 8)"),
    WorldArray("_applied", ("B", "A", act.ACTION_DIM), _F64, "arena", "the lagged input of the true plant"),
    WorldArray("_gain_rows", ("BA", act.ACTION_DIM), _F64, "arena", "the true plant's input gains of this step"),
    WorldArray("_force_rows", ("BA", 3), _F64, "arena", "the wind force on each agent [N]"),
    WorldArray("_true_u", ("BA", act.ACTION_DIM), _F64, "arena", "the input the true plant applies (scratch)"),
    WorldArray("states", ("B", "A", dynamics.STATE_DIM), _F64, "arena", "true states [x, v, q, omega] (eq. 2)"),
    WorldArray("_chi_hat_FL", ("M", 3), _F64, "arena", "the followers' desired offsets chi_hat_{F_i L} (eq. 7) [m]"),
    WorldArray("received", ("B", "M", MESSAGE_DIM), _F64, "arena", "each follower's held broadcast w_L (eq. 8)"),
    WorldArray("age", ("B", "M"), _F64, "arena", "the age of each follower's held broadcast [steps]"),
    WorldArray("_u", ("B", "A", act.ACTION_DIM), _F64, "arena", "the commanded inputs U of eq. 4 of the last step"),
    WorldArray("u_hover", ("A", act.ACTION_DIM), _F64, "arena", "each agent's hover input"),
    WorldArray("_u_scale", ("A", act.ACTION_DIM), _F64, "arena", "each agent's input scale of the stage cost"),
    WorldArray("_v_max", ("A",), _F64, "arena", "each agent's speed limit v_max of eq. 3 [m/s]"),
    WorldArray("_weights", (len(CostWeights().packed()),), _F64, "arena", "the packed cost weights"),
    WorldArray("_bounds", (dynamics.STATE_DIM,), _F64, "arena", "`termination.STATE_BOUNDS`"),
    WorldArray("k", ("B",), _I64, "kernel", "control steps since each formation's reset"),
    WorldArray("head", ("B",), _I64, "kernel", "the delay line's write slot"),
    WorldArray("active", ("B", "A"), _BOOL, "kernel", "the agent is in the team (False: failed)"),
    WorldArray("failed_now", ("B", "A"), _BOOL, "state", "the agent failed in the last step"),
    WorldArray("_gains", ("B", "A", act.ACTION_DIM), _F64, "state", "the episode's input gains (`airframe`)"),
    WorldArray("_gusts", ("B", "A", 3), _F64, "state", "each agent's wind gust [N]"),
    WorldArray("leader_obs", ("B", "D_L"), np.float32, "output", "the leader's observation"),
    WorldArray("follower_obs", ("B", "M", "D_F"), np.float32, "output", "the followers' observations"),
    WorldArray("metrics", ("B", N_METRICS, "A"), _F64, "output", "per-agent metrics (`formation_env.metrics`)"),
    WorldArray("visible", ("B", "M"), _BOOL, "output", "follower i is within the leader's radius (eq. 5)"),
    WorldArray("reason", ("B",), _I64, "output", "termination code of the last step (0: none)"),
    WorldArray("reward", ("B", "A"), _F64, "output", "minus the stage cost; 0 for a follower out of the team"),
    WorldArray("terminated", ("B",), _BOOL, "output", "`reason != 0`"),
    WorldArray("truncated", ("B",), _BOOL, "output", "the time limit, unless terminated"),
)
"""The world's arrays (name, shape, dtype, role, meaning): the arena, its layout and the output arrays are built from
it, and every declared array is checked against it when the world is made."""
ARENA_FIELDS = tuple(a.name for a in WORLD_ARRAYS if a.role == "arena")
"""The world's float64 arrays that the kernels read, held as views of one buffer (``FormationWorld._arena``) and
passed to the kernels as that buffer and its layout: numba unboxes each array argument of a call (about 0.1 us
each), which at a few formations was a third of the compiled call."""
OUTPUT_ARRAYS = tuple(a for a in WORLD_ARRAYS if a.role == "output")
OUTPUT_FIELDS = tuple(a.name for a in OUTPUT_ARRAYS)
"""The output arrays, in the order of the kernels' ``outputs`` tuple."""
KERNEL_FIELDS = tuple(a.name for a in WORLD_ARRAYS if a.role == "kernel")
"""The integer / boolean state the kernels read and write, in the order of their ``state`` tuple."""
TASK_FIELDS = (
    ("cos_max_tilt", "cos of the scenario's largest tilt (the flip check)"),
    ("collision_distance", "the collision check's distance [m]"),
    ("radius", "the sensing radius r of eq. 5 [m]"),
    ("undefined_codes", "the termination codes whose stage cost is the crash penalty (int64 array)"),
    ("crash_penalty", "the cost of a step that ends non-finite or out of bounds"),
    ("include_position", "the observations hold the own position"),
    ("message_start", "where the broadcast w_L starts in a follower's observation"),
    ("terminate_on_disconnect", "a lost follower (outside r) ends the episode"),
    ("ground", "the ground is a floor (agents rest on it)"),
    ("horizon", "N, the reference preview's length (eq. 19) [steps]"),
    ("dt", "the control period delta [s]"),
    ("substeps", "RK4 substeps of eq. 2 per control period"),
    ("delay", "the broadcast's delay d [steps] (eq. 8)"),
    ("lag_alpha", "the true plant's input lag factor per control period"),
    ("max_cycles", "the episode's length [steps]"),
)
"""The kernels' constants of one world (name, meaning), in the order of their ``task`` tuple
(``FormationWorld._task``, built once per world by ``_task_tuple``)."""
_ARENA_INDEX = {name: i for i, name in enumerate(ARENA_FIELDS)}
(_LIMIT, _PARAM, _HISTORY, _APPLIED, _GAIN, _FORCE, _TRUE_U, _STATES, _CHI_HAT, _RECEIVED, _AGE, _U, _U_HOVER,
 _U_SCALE, _V_MAX, _WEIGHTS, _BOUNDS) = (
    _ARENA_INDEX[name] for name in ("_limit_rows", "_param_rows", "history", "_applied", "_gain_rows", "_force_rows",
                                    "_true_u", "states", "_chi_hat_FL", "received", "age", "_u", "u_hover",
                                    "_u_scale", "_v_max", "_weights", "_bounds"))
_OUTPUT_INDEX = {name: i for i, name in enumerate(OUTPUT_FIELDS)}
_LEADER_OBS, _FOLLOWER_OBS, _METRICS, _VISIBLE, _REASON, _REWARD, _TERMINATED, _TRUNCATED = (
    _OUTPUT_INDEX[name] for name in ("leader_obs", "follower_obs", "metrics", "visible", "reason", "reward",
                                     "terminated", "truncated"))
_KERNEL_INDEX = {name: i for i, name in enumerate(KERNEL_FIELDS)}
_K, _HEAD, _ACTIVE = (_KERNEL_INDEX[name] for name in ("k", "head", "active"))
_TASK_INDEX = {name: i for i, (name, _) in enumerate(TASK_FIELDS)}
(_COS_MAX_TILT, _COLLISION_DISTANCE, _RADIUS, _UNDEFINED_CODES, _CRASH_PENALTY, _INCLUDE_POSITION, _MESSAGE_START,
 _TERMINATE_ON_DISCONNECT, _GROUND, _HORIZON, _DT, _SUBSTEPS, _DELAY, _LAG_ALPHA, _MAX_CYCLES) = (
    _TASK_INDEX[name] for name in ("cos_max_tilt", "collision_distance", "radius", "undefined_codes", "crash_penalty",
                                   "include_position", "message_start", "terminate_on_disconnect", "ground",
                                   "horizon", "dt", "substeps", "delay", "lag_alpha", "max_cycles"))
"""Each declared array's and constant's index in its tuple (the arena's layout, ``outputs``, ``state``, ``task``):
numba reads them as compile-time constants, so ``outputs[_REASON]`` is a typed, free lookup. A name missing from
its declaration fails here, at import."""


class FormationWorld:
    """B formations of one scenario (see the module docstring).

    Args:
        scenario: the task (``Scenario``).
        n_formations: B >= 1.
        config: the env options (``EnvConfig``).
        max_cycles: episode length in control steps (sizes the reference table).
        parallel: run the compiled step on numba's threads (``prange`` over formations) when B >= 32 (default);
            False keeps it on the calling thread.
        reuse_outputs: False (default): every step and reset writes new output arrays (arrays handed out before
            keep their values); True: the output arrays are allocated once and overwritten in place (no
            allocation per step; ``vector_env(..., copy=False)``).

    Attributes:
        states: true states (B, M + 1, 13), row 0 of each formation the leader.
        k: control steps since each formation's reset (B,).
        rngs: each formation's generator (``None`` until it is seeded).
        leader_obs, follower_obs: float32 observations (B, D_L), (B, M, D_F) of the last step or reset.
        metrics: (B, len(METRICS), M + 1) per-agent quantities of the last step (``formation_env.metrics``).
        visible: (B, M) bool, follower i within the leader's radius.
        reason: (B,) termination code of the last step (``formation_env.termination``; 0 = none).
        reward: (B, M + 1) float64 reward of the last step: minus the stage cost, 0 for a follower out of the team.
        terminated: (B,) bool, ``reason != 0``; truncated: (B,) bool, ``k >= max_cycles`` and not terminated.
    """

    def __init__(self, scenario: Scenario, n_formations: int, config: EnvConfig, max_cycles: int,
                 parallel: bool = True, reuse_outputs: bool = False) -> None:
        if int(n_formations) != n_formations or n_formations < 1:
            raise ValueError(f"n_formations must be an integer >= 1, got {n_formations!r}")
        b, m = int(n_formations), scenario.n_followers
        self.parallel = bool(parallel)
        self.reuse_outputs = bool(reuse_outputs)
        self.scenario, self.config, self.n_formations, self.n_followers = scenario, config, b, m
        self.max_cycles = int(max_cycles)
        params = scenario.all_params()
        self.params = params
        self._packed_params = dynamics.pack_params(params)
        self._limit_rows = np.tile(act.pack_limits(params), (b, 1))  # per agent row, tiled over the formations
        self._param_rows = np.tile(self._packed_params, (b, 1))
        self.u_hover = np.array([[p.hover_thrust, 0.0, 0.0, 0.0] for p in params])
        self._u_scale = np.stack([input_scale(p) for p in params])
        self._v_max = np.array([p.v_max for p in params])
        self._weights = config.cost_weights.packed()
        self._chi_hat_FL = np.ascontiguousarray(scenario.chi_hat_FL_array)
        self._cos_max_tilt = float(np.cos(np.deg2rad(scenario.max_tilt_deg)))
        self._crash_penalty = float(config.cost_weights.crash_penalty)
        self._reference = ReferenceTable(scenario, self.max_cycles + scenario.horizon + 1)  # chunked
        self._path = PATHS.get(config.reference_path)  # None: the scenario's v_hat (eq. 19)
        self._table_start = 0
        if self._path is None:
            self._cover_reference(0, scenario.horizon)
        else:  # one full table per formation, drawn at each reset (formation_env.paths)
            self._table = np.zeros((b, self._reference.n_steps, 3))
            self._reference_args = (self._table, self._table_start)  # the kernels' ``reference``
        self._start_sampler = config.start_sampler or scenario.initial_conditions
        self._init_plant(config, b, m)
        self.builder = ObservationBuilder(m, scenario.horizon, config.include_position, self._chi_hat_FL,
                                          config.broadcast_position, self.known_bounds())
        self._noise = config.sensing_noise
        self._comm = config.comm
        delay = self._comm.delay_steps
        self.states = np.zeros((b, m + 1, dynamics.STATE_DIM))
        self.states[:, :, 9] = 1.0
        self.k = np.zeros(b, dtype=np.int64)
        self.rngs: list[np.random.Generator | None] = [None] * b
        self.history = np.zeros((b, delay + 1, MESSAGE_DIM))
        self.head = np.zeros(b, dtype=np.int64)
        self.received = np.zeros((b, m, MESSAGE_DIM))
        self.age = np.zeros((b, m))
        self._u = np.zeros((b, m + 1, act.ACTION_DIM))
        # noise-free measurement noise (range, bearing; the leader's, then the followers')
        self._zero_noise = (np.zeros((b, 2, m)), np.zeros((b, 2, m, 3)))
        self._no_loss = np.ones((b, 0), dtype=np.bool_)
        self._all_rows = np.arange(b)
        self._bounds = STATE_BOUNDS
        self._pack_arena()
        # the output arrays' (name, shape, dtype), fixed for this world: every step allocates them anew
        self._output_layout = tuple((a.name, self.shape_of(a), a.dtype) for a in OUTPUT_ARRAYS)
        self._allocate_outputs()
        self._task = self._task_tuple()
        self._state = tuple(getattr(self, name) for name in KERNEL_FIELDS)  # the kernels' ``state`` (never rebound)

    def _pack_arena(self) -> None:
        """Move the arrays of ``ARENA_FIELDS`` into one float64 buffer (the attributes become views of it, so every
        in-place write reaches the kernels); ``_layout`` holds each one's offset and shape (up to 3 axes)."""
        self._check_arrays("arena", "kernel", "state")
        arrays = [np.asarray(getattr(self, name), dtype=np.float64) for name in ARENA_FIELDS]
        self._arena = np.empty(sum(a.size for a in arrays))
        self._layout = np.zeros((len(arrays), 4), dtype=np.int64)
        offset = 0
        for i, (name, a) in enumerate(zip(ARENA_FIELDS, arrays)):
            view = self._arena[offset : offset + a.size].reshape(a.shape)
            view[...] = a
            self._layout[i, 0] = offset
            self._layout[i, 1 : 1 + a.ndim] = a.shape
            setattr(self, name, view)
            offset += a.size

    def _init_plant(self, config: EnvConfig, b: int, m: int) -> None:
        """The true plant's state (``formation_env.disturbances``): gains, lag, wind, faults, who is in the team."""
        plant = config.disturbances
        plant.check_followers(m)
        self.plant = plant
        self._plant_on = plant.enabled
        self._ground = bool(config.ground)
        self.active = np.ones((b, m + 1), dtype=np.bool_)  # in the team (False: failed)
        self.failed_now = np.zeros((b, m + 1), dtype=np.bool_)  # failed in the last step
        self._gains = np.ones((b, m + 1, act.ACTION_DIM))  # per episode: [g_T, g_tau, g_tau, g_tau]
        self._gain_rows = np.ones((b * (m + 1), act.ACTION_DIM))  # the gains with the faults of this step
        self._applied = np.zeros((b, m + 1, act.ACTION_DIM))  # the lagged input
        self._true_u = np.zeros((b * (m + 1), act.ACTION_DIM))
        self._gusts = np.zeros((b, m + 1, 3))
        self._force_rows = np.tile(np.asarray(plant.wind_force, dtype=np.float64), (b * (m + 1), 1))
        delta = self.scenario.delta
        self._lag_alpha, self._gust_decay = plant.lag_alpha(delta), plant.gust_decay(delta)
        self._k_loss = plant.first_step(plant.thrust_loss_time, delta)
        self._k_fail = plant.first_step(plant.failure_time, delta)

    def known_bounds(self) -> tuple[tuple[str, float, float], ...]:
        """The observation ranges known from the task: ranges d in [0, r] (eq. 6, read at most r), the message age
        in [0, max_cycles + delay] (it starts at d and grows by at most one per step), the offsets chi_hat and the
        reference velocity (within the extremes of their values)."""
        chi = float(np.abs(self._chi_hat_FL).max())
        bounds = (("d_", 0.0, float(self.scenario.sensing_radius)),
                  ("message_age", 0.0, float(self.max_cycles + self.config.comm.delay_steps)),
                  ("chi_hat", -chi, chi))
        if self._path is not None:
            v_hi = self._path.speed_bound(float(self._v_max[0]))
            return (*bounds, ("v_hat", -v_hi, v_hi), ("w_v_hat_L", -v_hi, v_hi))
        if self._chunked_reference():  # the extremes of v_hat are not known up front
            return bounds
        v_lo, v_hi = float(self._table.min()), float(self._table.max())
        return (*bounds, ("v_hat", v_lo, v_hi), ("w_v_hat_L", v_lo, v_hi))

    # ------------------------------------------------------------------ the reference velocity (eq. 19)

    def v_hat_at(self, formation: int) -> np.ndarray:
        """v_hat_L of ``formation`` at its current step (3,)."""
        return self._table[formation if len(self._table) > 1 else 0, self.k[formation] - self._table_start]

    def _cover_reference(self, lo: int, hi: int) -> None:
        """Hold the v_hat rows of the control steps lo .. hi in the table the kernels read (``ReferenceTable``); the
        kernels read ``table[b]`` for formation b, or ``table[0]`` for all when it holds one (the scenario's)."""
        rows, self._table_start = self._reference.cover(lo, hi)
        self._table = rows[None]
        self._reference_args = (self._table, self._table_start)  # the kernels' ``reference``

    def _chunked_reference(self) -> bool:
        return self._path is None and self._table.shape[1] < self._reference.n_steps

    # ------------------------------------------------------------------ outputs

    def _allocate_outputs(self, alloc=np.zeros) -> None:
        """New output arrays (``alloc``: ``np.empty`` where the next kernel writes every entry)."""
        # OUTPUT_ARRAYS, shapes computed once (``shape_of``); the tuple is the kernels' ``outputs``
        self._outputs = outputs = tuple([alloc(shape, dtype=dtype) for _, shape, dtype in self._output_layout])
        self.__dict__.update(zip(OUTPUT_FIELDS, outputs))

    def shape_of(self, array: WorldArray) -> tuple[int, ...]:
        """The shape of a declared array (``WORLD_ARRAYS``) in this world."""
        b, m = self.n_formations, self.n_followers
        dims = {"B": b, "M": m, "A": m + 1, "BA": b * (m + 1), "H": self._comm.delay_steps + 1,
                "D_L": self.builder.leader.size, "D_F": self.builder.follower.size}
        return tuple(dims[axis] if isinstance(axis, str) else axis for axis in array.shape)

    def _check_arrays(self, *roles: str) -> None:
        """Every declared array of ``roles`` is the world's attribute of its declared shape and dtype."""
        for array in WORLD_ARRAYS:
            if array.role in roles:
                value = getattr(self, array.name)
                if value.shape != self.shape_of(array) or value.dtype != array.dtype:
                    raise AssertionError(f"FormationWorld.{array.name} is {value.dtype} {value.shape}, declared "
                                         f"{np.dtype(array.dtype)} {self.shape_of(array)} (WORLD_ARRAYS)")

    # ------------------------------------------------------------------ seeding and reset

    def seed(self, formation: int, seed: int | None) -> None:
        """A fresh generator for ``formation`` (Gymnasium's ``seeding.np_random``, as ``parallel_env.reset``)."""
        self.rngs[formation], _ = seeding.np_random(seed)

    def reset_formations(self, rows: Sequence[int] | np.ndarray, initial_states: np.ndarray | None = None,
                         fresh_outputs: bool = True) -> None:
        """Reset the formations ``rows``: start states drawn from each one's generator (or ``initial_states``
        (len(rows), M + 1, 13), already validated), k = 0, channel primed with the first broadcast, observed.

        With ``fresh_outputs`` the output arrays are new ones (arrays handed out before are left untouched), unless
        the world reuses its outputs; otherwise the rows are overwritten in place (the vector env's autoreset).
        ``reward``, ``terminated`` and ``truncated`` keep the values of the step (zeros after a fresh allocation).
        """
        rows = np.asarray(rows, dtype=np.int64)
        if initial_states is None:
            for b in rows.tolist():
                if self.rngs[b] is None:
                    self.seed(b, None)
            self.states[rows] = self._sample_starts([self.rngs[b] for b in rows.tolist()])
        else:
            self.states[rows] = initial_states
        self.k[rows] = 0
        self._reset_plant(rows)
        if self._path is None:
            self._cover_reference(0, self.scenario.horizon)  # the windows of a fresh episode
        messages = np.empty((len(rows), MESSAGE_DIM))  # w_L of eq. 8 at k = 0
        messages[:, : dynamics.STATE_DIM] = self.states[rows, 0]
        messages[:, dynamics.STATE_DIM :] = self._table[rows if len(self._table) > 1 else 0, 0 - self._table_start]
        self.history[rows] = messages[:, None]
        self.received[rows] = messages[:, None]
        self.head[rows] = 0
        self.age[rows] = self._comm.delay_steps
        self._u[rows] = self.u_hover
        if fresh_outputs and not self.reuse_outputs:
            self._allocate_outputs()
        noise = self._draw_noise(rows)
        parallel = self.parallel and len(rows) >= PARALLEL_MIN_FORMATIONS
        if parallel:
            _prepare_threads()
        kernel = _observe_parallel if parallel else _observe_serial
        kernel(_n_chunks(len(rows), parallel), rows, *self._kernel_inputs(noise))

    def _sample_starts(self, rngs: list) -> np.ndarray:
        """Start states from each generator (the default sampler batched; any other one formation by one)."""
        sampler = self._start_sampler
        if isinstance(sampler, DisplacedStart):
            return sampler.sample_many(self.scenario, rngs)
        return np.stack([self.sample_start(rng) for rng in rngs])

    def sample_start(self, rng: np.random.Generator) -> np.ndarray:
        """One start (M + 1, 13) from the scenario's sampler, or the ``random_start`` option's."""
        states = np.asarray(self._start_sampler(self.scenario, rng), dtype=np.float64)
        if states.shape != (self.n_followers + 1, dynamics.STATE_DIM):
            raise ValueError(f"Scenario {self.scenario.name!r}: the start sampler returned shape {states.shape}")
        return states

    def _reset_plant(self, rows: np.ndarray) -> None:
        """Per formation of ``rows``: all in the team, the lag at hover; draws (formation_env.disturbances,
        formation_env.paths) from its generator in this order: airframe, path, initial gust."""
        self.active[rows] = True
        self.failed_now[rows] = False
        self._applied[rows] = self.u_hover
        plant, m = self.plant, self.n_followers
        param_rows = self._param_rows.reshape(self.n_formations, m + 1, dynamics.PARAM_DIM)
        for b in rows.tolist():
            rng = self.rngs[b]
            if plant.airframe:
                param_rows[b], gains = plant.draw_airframe(self._packed_params, rng)
                self._gains[b] = gains[:, [0, 1, 1, 1]]
            if self._path is not None:
                self._table[b] = self._path.table(self._reference.n_steps, self.scenario.delta,
                                                  float(self._v_max[0]), rng)
            if plant.wind_gust_std > 0.0:
                self._gusts[b] = plant.draw_gusts(m + 1, rng)
        self._update_plant(rows)

    def _update_plant(self, rows: np.ndarray) -> None:
        """This step's faults (from k, formation_env.disturbances), who is in the team, and the wind force rows."""
        plant, m = self.plant, self.n_followers
        if not self._plant_on:
            return
        gains = self._gain_rows.reshape(self.n_formations, m + 1, act.ACTION_DIM)
        gains[rows] = self._gains[rows]
        k = self.k[rows]
        if plant.thrust_loss > 0.0:
            lost = rows[k >= self._k_loss]
            gains[lost, plant.thrust_loss_follower] *= 1.0 - plant.thrust_loss
        if plant.failure_follower > 0:
            f = plant.failure_follower
            failing = rows[self.active[rows, f] & (k >= self._k_fail)]
            self.failed_now[rows] = False
            self.failed_now[failing, f] = True
            self.active[failing, f] = False
            gains[rows] *= self.active[rows][:, :, None]
        if plant.wind:
            force = self._force_rows.reshape(self.n_formations, m + 1, 3)
            force[rows] = np.asarray(plant.wind_force) + self._gusts[rows]

    # ------------------------------------------------------------------ step

    def step(self, actions: np.ndarray) -> int:
        """Advance every formation one control step with validated, clipped actions (B, M + 1, 4) in [-1, 1];
        returns the number of formations whose episode ended in it (``terminated | truncated``)."""
        if actions.shape != self._u.shape:
            raise ValueError(f"actions must have shape {self._u.shape}, got {actions.shape}")
        rows = self._all_rows
        if self._chunked_reference():  # a chunked table (very long episodes)
            self._cover_reference(int(self.k.min()) + 1, int(self.k.max()) + 1 + self.scenario.horizon)
        got = self._draw_deliveries(rows)
        noise = self._draw_noise(rows)
        if self.plant.wind_gust_std > 0.0:
            for b in rows.tolist():
                self.plant.step_gusts(self._gusts[b], self._gust_decay, self.rngs[b])
        self._update_plant(rows)
        if not self.reuse_outputs:
            self._allocate_outputs(np.empty)  # the step writes every entry
        parallel = self.parallel and self.n_formations >= PARALLEL_MIN_FORMATIONS
        if parallel:
            _prepare_threads()
        kernel = _STEP_KERNELS[parallel, self._plant_on]
        return kernel(_n_chunks(self.n_formations, parallel), np.ascontiguousarray(actions, dtype=np.float64), got,
                      *self._kernel_inputs(noise))

    # ------------------------------------------------------------------ random draws (each formation's generator)

    def _draw_deliveries(self, rows: np.ndarray) -> np.ndarray:
        p = self._comm.loss_probability
        if p <= 0.0:
            return self._no_loss
        got = np.empty((self.n_formations, self.n_followers), dtype=np.bool_)
        for b in rows.tolist():
            got[b] = draw_deliveries(p, self.n_followers, self.rngs[b])
        return got

    def _draw_noise(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Sensing noise per formation: the leader's measurement (range, bearing), then the followers' (eq. 6)."""
        if not self._noise.enabled:
            return self._zero_noise
        m = self.n_followers
        range_noise = np.zeros((self.n_formations, 2, m))
        bearing_noise = np.zeros((self.n_formations, 2, m, 3))
        for b in rows.tolist():
            for side in (0, 1):
                range_noise[b, side], bearing_noise[b, side] = draw_noise(self._noise, m, self.rngs[b])
        return range_noise, bearing_noise

    def _task_tuple(self) -> tuple:
        """The kernels' constants, in the order of ``TASK_FIELDS`` (built once per world)."""
        sc = self.scenario
        values = {"cos_max_tilt": self._cos_max_tilt, "collision_distance": float(sc.collision_distance),
                  "radius": float(sc.sensing_radius), "undefined_codes": UNDEFINED_COST_CODES,
                  "crash_penalty": self._crash_penalty, "include_position": bool(self.config.include_position),
                  "message_start": int(self.builder.message_start),
                  "terminate_on_disconnect": bool(self.config.terminate_on_disconnect), "ground": self._ground,
                  "horizon": int(sc.horizon), "dt": float(sc.delta), "substeps": int(dynamics.RK4_SUBSTEPS),
                  "delay": int(self._comm.delay_steps), "lag_alpha": float(self._lag_alpha),
                  "max_cycles": self.max_cycles}
        names = [name for name, _ in TASK_FIELDS]
        if sorted(values) != sorted(names):
            raise AssertionError(f"FormationWorld._task_tuple: {sorted(values)} are not TASK_FIELDS {sorted(names)}")
        return tuple(values[name] for name in names)

    def _kernel_inputs(self, noise: tuple[np.ndarray, np.ndarray]) -> tuple:
        """What both kernels take after their own first arguments: the arena and its layout, the ``state`` tuple
        (``KERNEL_FIELDS``), the ``outputs`` tuple (``OUTPUT_FIELDS``), ``task`` (``TASK_FIELDS``), the reference
        (table, its first step) and this step's sensing noise (range, bearing). Every tuple is read from its
        declaration (``_state`` once per world, ``_outputs`` with each allocation), so a declared array is what the
        kernels see."""
        return self._arena, self._layout, self._state, self._outputs, self._task, self._reference_args, noise


# --------------------------------------------------------------------------------------------- compiled kernels


@numba.njit(cache=True)
def _finite_stand_in(states, bounds):  # pragma: no cover - compiled
    """``np.clip(np.nan_to_num(states, nan=0, posinf=0, neginf=0), -bounds, bounds)``: the finite state a formation
    that ended non-finite or out of bounds is observed at (its reward is the crash penalty)."""
    out = states.copy()
    for i in range(out.shape[0]):
        for j in range(out.shape[1]):
            x = out[i, j]
            if not np.isfinite(x):
                x = 0.0
            out[i, j] = min(max(x, -bounds[j]), bounds[j])
    return out


@numba.njit(cache=True)
def _observe_one(states, window, chi_hat_FL, cos_max_tilt, collision_distance, radius, bounds, undefined_codes,
                 crash_penalty, range_noise, bearing_noise, received, age, include_position, message_start,
                 terminate_on_disconnect, u, u_hover, u_scale, v_max, weights, leader_obs, follower_obs, metrics,
                 visible, active, ground, chi_LF, chi_FL, dist, d_L, beta_L, d_F, beta_F):  # pragma: no cover
    """Termination check, sensing (eqs. 5-6), observations and stage costs (eqs. 9, 12, 17) of one formation;
    returns its termination code. ``chi_LF`` ... ``beta_F`` are scratch arrays (M, 3) / (M,). A follower out of the
    team (``active`` False: failed) is not sensed by the leader and not part of the checks or the leader's cost."""
    code = _check(states, active, cos_max_tilt, collision_distance, bounds, ground)
    undefined = False
    for c in undefined_codes:
        undefined |= code == c
    if undefined:  # observe a finite stand-in (the episode ends here; the reward is the crash penalty)
        states = _finite_stand_in(states, bounds)
    m = states.shape[0] - 1
    relative_geometry(states, chi_LF, chi_FL, dist)
    for i in range(m):
        visible[i] = dist[i] <= radius and active[i + 1]  # eq. 5
    _measure_rows(chi_LF, dist, visible, range_noise[0], bearing_noise[0], d_L, beta_L)
    _measure_rows(chi_FL, dist, visible, range_noise[1], bearing_noise[1], d_F, beta_F)
    for i in range(m):  # a range sensor reads at most r (noise cannot push a reading past it)
        d_L[i] = min(d_L[i], radius)
        d_F[i] = min(d_F[i], radius)
    _fill_observations(states, window, chi_hat_FL, d_F, beta_F, d_L, beta_L, visible, received, age,
                       include_position, message_start, leader_obs, follower_obs)
    stage_costs(states, u, u_hover, u_scale, v_max, window[0], chi_hat_FL, chi_LF, chi_FL, visible, active, weights,
                metrics[COST], metrics[FORMATION_ERROR], metrics[VELOCITY_ERROR], metrics[ATTITUDE_ERROR],
                metrics[SPEED])
    if undefined:
        for i in range(m + 1):
            metrics[COST, i] = crash_penalty
    for i in range(m + 1):
        excess = metrics[SPEED, i] - v_max[i]
        metrics[SPEED_VIOLATION, i] = excess if (excess > 0.0 or excess != excess) else 0.0  # np.maximum(excess, 0)
    metrics[MESSAGE_AGE, 0] = 0.0
    for i in range(m):
        metrics[MESSAGE_AGE, i + 1] = age[i]
    slot_errors(states, chi_hat_FL, active, metrics[SLOT_ERROR])
    if code == 0 and terminate_on_disconnect:
        for i in range(m):
            if active[i + 1] and not visible[i]:  # a failed follower has left the team, it is not lost
                code = DISCONNECTED_CODE
                break
    return code


@numba.njit(cache=True)
def _episode_end(b, metrics, active, reason, k, max_cycles, reward, terminated, truncated):  # pragma: no cover
    """Formation b's rewards (minus the stage cost of eqs. 12 / 17; 0 for a follower out of the team), ``terminated`` (a
    termination code) and ``truncated`` (the time limit, unless terminated); returns 1 if its episode ended."""
    for i in range(reward.shape[1]):
        reward[b, i] = -metrics[b, COST, i] if active[b, i] else 0.0
    terminated[b] = reason[b] != 0
    truncated[b] = k[b] >= max_cycles and reason[b] == 0
    return 1 if terminated[b] or truncated[b] else 0


@numba.njit(cache=True, inline="always")
def _view1(arena, layout, i):  # pragma: no cover - compiled
    """Array ``i`` of ``ARENA_FIELDS`` (1 axis) as a view of the arena."""
    return arena[layout[i, 0] : layout[i, 0] + layout[i, 1]]


@numba.njit(cache=True, inline="always")
def _view2(arena, layout, i):  # pragma: no cover - compiled
    n = layout[i, 1] * layout[i, 2]
    return arena[layout[i, 0] : layout[i, 0] + n].reshape((layout[i, 1], layout[i, 2]))


@numba.njit(cache=True, inline="always")
def _view3(arena, layout, i):  # pragma: no cover - compiled
    n = layout[i, 1] * layout[i, 2] * layout[i, 3]
    return arena[layout[i, 0] : layout[i, 0] + n].reshape((layout[i, 1], layout[i, 2], layout[i, 3]))


@numba.njit(cache=True, inline="always")
def _observed_views(arena, layout):  # pragma: no cover - compiled
    """The arena's arrays that ``_observe_one`` reads: states, chi_hat_FL, bounds, received, age, u, u_hover,
    u_scale, v_max, weights (both kernels unpack them here)."""
    return (_view3(arena, layout, _STATES), _view2(arena, layout, _CHI_HAT), _view1(arena, layout, _BOUNDS),
            _view3(arena, layout, _RECEIVED), _view2(arena, layout, _AGE), _view3(arena, layout, _U),
            _view2(arena, layout, _U_HOVER), _view2(arena, layout, _U_SCALE), _view1(arena, layout, _V_MAX),
            _view1(arena, layout, _WEIGHTS))


@numba.njit(cache=True, inline="always")
def _reference_rows(table, b):  # pragma: no cover - compiled
    """The v_hat rows (eq. 19) formation b reads: ``table[b]`` with one table per formation (``reference_path``),
    else the scenario's shared ``table[0]``."""
    return table[b] if table.shape[0] > 1 else table[0]


@numba.njit(cache=True, inline="always")
def _scratch(m):  # pragma: no cover - compiled
    """``_observe_one``'s scratch arrays for M followers (one set per chunk of formations)."""
    return (np.empty((m, 3)), np.empty((m, 3)), np.empty(m), np.empty(m), np.empty((m, 3)), np.empty(m),
            np.empty((m, 3)))


@numba.njit(cache=True, inline="always")
def _observe_formation(b, views, state, outputs, task, reference, noise, scratch):  # pragma: no cover - compiled
    """``_observe_one`` of formation b, the one call both kernels make: ``views`` are ``_observed_views``, ``state``
    / ``outputs`` / ``task`` the tuples of ``KERNEL_FIELDS`` / ``OUTPUT_FIELDS`` / ``TASK_FIELDS``, ``reference``
    (table, its first step), ``noise`` (range, bearing), ``scratch`` ``_scratch(M)``; returns the termination code.
    (The caller writes ``reason[b]``: written here, inlined into the ``prange`` loop, the parallel build lost some
    of those writes.)"""
    states, chi_hat_FL, bounds, received, age, u, u_hover, u_scale, v_max, weights = views
    chi_LF, chi_FL, dist, d_L, beta_L, d_F, beta_F = scratch
    table, table_start = reference
    k = state[_K][b]
    rows_b = _reference_rows(table, b)
    window = rows_b[k - table_start : k - table_start + task[_HORIZON] + 1]
    return _observe_one(states[b], window, chi_hat_FL, task[_COS_MAX_TILT], task[_COLLISION_DISTANCE], task[_RADIUS],
                        bounds, task[_UNDEFINED_CODES], task[_CRASH_PENALTY], noise[0][b], noise[1][b], received[b],
                        age[b], task[_INCLUDE_POSITION], task[_MESSAGE_START], task[_TERMINATE_ON_DISCONNECT], u[b],
                        u_hover, u_scale, v_max, weights, outputs[_LEADER_OBS][b], outputs[_FOLLOWER_OBS][b],
                        outputs[_METRICS][b], outputs[_VISIBLE][b], state[_ACTIVE][b], task[_GROUND], chi_LF, chi_FL,
                        dist, d_L, beta_L, d_F, beta_F)


def _compile(kernel_source, parallel: bool):
    """``numba.njit(cache=True, parallel=parallel)`` of a kernel built by ``kernel_source(parallel)``. The flag is a
    closure variable of the kernel, so that the serial and the parallel build get distinct on-disk cache entries
    (numba keys its cache by code and closure, not by compile flags)."""
    return numba.njit(cache=True, parallel=parallel)(kernel_source(parallel))


def _observe_source(parallel: bool):
    def _observe_rows(n_chunks, rows, arena, layout, state, outputs, task, reference, noise):  # pragma: no cover
        """``_observe_one`` for the formations ``rows``, in ``n_chunks`` chunks (one scratch set per chunk); the
        other arguments are ``FormationWorld._kernel_inputs``."""
        reason = outputs[_REASON]
        m = outputs[_VISIBLE].shape[1]
        n = rows.shape[0]
        assert parallel in (True, False)  # the closure variable that tells the cache entries apart
        for c in numba.prange(n_chunks):
            views = _observed_views(arena, layout)
            scratch = _scratch(m)
            for ii in range(c * n // n_chunks, (c + 1) * n // n_chunks):
                b = rows[ii]
                reason[b] = _observe_formation(b, views, state, outputs, task, reference, noise, scratch)

    return _observe_rows


def _step_source(parallel: bool, plant: bool):
    def _step_rows(n_chunks, actions, got, arena, layout, state, outputs, task, reference,
                   noise):  # pragma: no cover - compiled
        """One control step of every formation, in ``n_chunks`` chunks of consecutive formations: eq. 4 and eq. 2 over
        the chunk's agent rows at once, then per formation the broadcast of eq. 8 (``got``: this step's deliveries)
        and ``_observe_one``. ``limit_rows`` / ``param_rows`` are the per-agent rows tiled over the formations
        (B (M + 1), 4 / 5). The build with ``plant`` integrates the true plant of ``formation_env.disturbances``
        (lag, gains, faults, wind force); ``plant`` is a closure constant, because a run-time branch to it made the
        nominal step 2x slower. Last per formation: its rewards, ``terminated`` and ``truncated``; returns how many
        formations ended. The arguments after ``got`` are ``FormationWorld._kernel_inputs``: the arena of
        ``ARENA_FIELDS`` and its layout, the tuples of ``KERNEL_FIELDS``, ``OUTPUT_FIELDS`` and ``TASK_FIELDS``."""
        k, head, active = state[_K], state[_HEAD], state[_ACTIVE]
        metrics, reason = outputs[_METRICS], outputs[_REASON]
        reward, terminated, truncated = outputs[_REWARD], outputs[_TERMINATED], outputs[_TRUNCATED]
        dt, substeps, lag_alpha, ground = task[_DT], task[_SUBSTEPS], task[_LAG_ALPHA], task[_GROUND]
        delay, max_cycles = task[_DELAY], task[_MAX_CYCLES]
        table, table_start = reference
        limit_rows, param_rows = _view2(arena, layout, _LIMIT), _view2(arena, layout, _PARAM)
        history, applied = _view3(arena, layout, _HISTORY), _view3(arena, layout, _APPLIED)
        gain_rows, force_rows = _view2(arena, layout, _GAIN), _view2(arena, layout, _FORCE)
        true_u = _view2(arena, layout, _TRUE_U)
        states, received = _view3(arena, layout, _STATES), _view3(arena, layout, _RECEIVED)
        age, u = _view2(arena, layout, _AGE), _view3(arena, layout, _U)
        n_formations, n_agents = states.shape[0], states.shape[1]
        m = n_agents - 1
        flat_states = states.reshape(n_formations * n_agents, dynamics.STATE_DIM)
        flat_actions = actions.reshape(n_formations * n_agents, act.ACTION_DIM)
        flat_u = u.reshape(n_formations * n_agents, act.ACTION_DIM)
        assert parallel in (True, False) and plant in (True, False)  # closure constants: distinct cache entries
        n_ended = 0
        for c in numba.prange(n_chunks):
            lo, hi = c * n_formations // n_chunks, (c + 1) * n_formations // n_chunks
            r0, r1 = lo * n_agents, hi * n_agents
            act._action_to_input_rows(flat_actions[r0:r1], limit_rows[r0:r1], flat_u[r0:r1])
            chunk_states = flat_states[r0:r1]
            # row by row, so in place is safe
            if plant:
                flat_applied = applied.reshape(n_formations * n_agents, act.ACTION_DIM)
                _plant_inputs(flat_u[r0:r1], flat_applied[r0:r1], gain_rows[r0:r1], lag_alpha, true_u[r0:r1])
                dynamics._step_batch_forced(chunk_states, true_u[r0:r1], param_rows[r0:r1], force_rows[r0:r1], dt,
                                            substeps, chunk_states)
                if ground:
                    _rest_on_ground(chunk_states, active.reshape(n_formations * n_agents)[r0:r1])
            else:
                dynamics._step_batch(chunk_states, flat_u[r0:r1], param_rows[r0:r1], dt, substeps, chunk_states)
            message = np.empty(MESSAGE_DIM)
            views = _observed_views(arena, layout)
            scratch = _scratch(m)
            for b in range(lo, hi):
                k[b] += 1
                for j in range(dynamics.STATE_DIM):
                    message[j] = states[b, 0, j]
                rows_b = _reference_rows(table, b)
                for j in range(3):
                    message[dynamics.STATE_DIM + j] = rows_b[k[b] - table_start, j]
                transmit_row(message, history[b], head[b : b + 1], received[b], age[b], got[b], delay)
                reason[b] = _observe_formation(b, views, state, outputs, task, reference, noise, scratch)
                n_ended += _episode_end(b, metrics, active, reason, k, max_cycles, reward, terminated, truncated)
        return n_ended

    return _step_rows


_observe_serial = _compile(_observe_source, False)
_observe_parallel = _compile(_observe_source, True)
_STEP_KERNELS = {(parallel, plant): _compile(lambda p, plant=plant: _step_source(p, plant), parallel)
                 for parallel in (False, True) for plant in (False, True)}
"""The step kernel per (parallel, true plant on) (numba compiles each on its first call)."""


_threads_prepared = False
THREADING_LAYER = "workqueue"
"""numba's threading layer for the parallel kernels (unless the user chose one: ``NUMBA_THREADING_LAYER`` or
``numba.config.THREADING_LAYER``), see ``_prepare_threads``."""


def _prepare_threads() -> None:
    """Before the first parallel kernel: numba's ``workqueue`` threading layer unless the user chose a layer (module
    docstring, "Threads"); with a user's OpenMP layer, ``OMP_WAIT_POLICY=PASSIVE`` unless set. Nothing if numba's
    threads already run (another numba user launched them: their layer stays). Changes no result."""
    global _threads_prepared
    if _threads_prepared:
        return
    _threads_prepared = True
    from numba.np.ufunc import parallel as numba_parallel

    if getattr(numba_parallel, "_is_initialized", False):
        return
    chosen = str(numba.config.THREADING_LAYER).lower()  # NUMBA_THREADING_LAYER sets it when numba is imported
    if chosen == "default":
        numba.config.THREADING_LAYER = THREADING_LAYER
    elif chosen not in ("workqueue", "tbb"):  # omp, or a safety level that may pick omp
        os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


def _n_chunks(n_formations: int, parallel: bool) -> int:
    """Chunks of formations per kernel call: one when serial, a few per thread when parallel."""
    return min(n_formations, 8 * numba.get_num_threads()) if parallel else 1
