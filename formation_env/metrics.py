"""The world's per-agent metrics, declared once: ``METRICS`` (name, unit, scope, meaning).

``FormationWorld.metrics`` is (B, len(METRICS), M + 1): row r holds ``METRICS[r]`` of every agent of each formation
(column 0 the leader, column i ``follower_i``). Everything else is derived from this declaration: the row indices the
compiled kernels write (``ROW``, ``COST`` ... ``SLOT_ERROR``), the infos of ``parallel_env`` (``INFO_KEYS``: one
value per agent) and of ``vector_env`` (``vector_info_keys``: ``name`` (E, M) for the followers and
``leader_<name>`` (E,) for the leader), the privileged info keys (``PRIVILEGED_INFOS``) and the docs' tables.

Scopes (``Metric.scope``):

* ``"agent"``: each agent's own quantity, the leader's included;
* ``"formation"``: per follower; the leader's column holds the formation's value, the RMS over the followers in
  the team;
* ``"follower"``: per follower only; the leader's column is 0 (``vector_env`` has no ``leader_<name>`` for it).
"""

from __future__ import annotations

from dataclasses import dataclass

SCOPES = ("agent", "formation", "follower")


@dataclass(frozen=True)
class Metric:
    """One row of the world's ``metrics``.

    Attributes:
        name: the row's name, and its info key (``leader_<name>`` in ``vector_env`` for the leader's column).
        unit: its unit ("1": dimensionless).
        scope: ``"agent"``, ``"formation"`` or ``"follower"`` (module docstring).
        meaning: what it is (the docs' info and metric tables print it).
        info: it is an info of the envs (False: the stage cost, whose negative is the reward).
        privileged: computed from the true, noise-free state (``PRIVILEGED_INFOS``): for evaluation only, never a
            policy's input.
    """

    name: str
    unit: str
    scope: str
    meaning: str
    info: bool = True
    privileged: bool = True

    def __post_init__(self) -> None:
        if self.scope not in SCOPES:
            raise ValueError(f"Metric {self.name!r}: scope must be one of {SCOPES}, got {self.scope!r}")

    @property
    def leader_info(self) -> bool:
        """``vector_env`` has ``leader_<name>`` (an info whose leader's column means something)."""
        return self.info and self.scope != "follower"


METRICS = (
    Metric("cost", "1", "agent", "the stage cost of eqs. 12 / 17 at the state reached (the reward is its negative; "
           "`CostWeights.crash_penalty` when the step ends in a non-finite or out-of-bounds state)",
           info=False, privileged=False),
    Metric("formation_error", "m", "formation",
           "‖chi_hat_{F_i L} - chi_{F_i L}‖ [m], the error of eq. 9b **in the follower's body frame** (the "
           "leader's: the followers' RMS). A follower yawed by psi that sits on its slot rotated by psi about the "
           "leader reads 0"),
    Metric("velocity_error", "m/s", "agent",
           "‖e_v‖ [m/s] of eq. 9 (follower: body frame, against the leader's reference velocity)"),
    Metric("attitude_error", "1", "agent", "e_R = 1/2 tr(I - R)"),
    Metric("speed", "m/s", "agent", "‖v‖ [m/s]"),
    Metric("speed_violation", "m/s", "agent", "max(0, ‖v‖ - v_max) [m/s] (eq. 3)"),
    Metric("message_age", "steps", "follower",
           "age of the agent's held broadcast [steps] (0 = fresh; the leader: 0)", privileged=False),
    Metric("slot_error", "m", "formation",
           "the inertial distance to the slot, ‖x_L - chi_hat_{F_i L} - x_F‖ [m] (R_hat = I, section 5); that yawed "
           "follower reads ‖R(psi) chi_hat - chi_hat‖ (the leader's: the followers' RMS)"),
)
"""The rows of ``FormationWorld.metrics``, in order."""

METRIC_NAMES = tuple(m.name for m in METRICS)
N_METRICS = len(METRICS)
ROW = {m.name: i for i, m in enumerate(METRICS)}
"""Row of each metric in ``metrics``."""
(COST, FORMATION_ERROR, VELOCITY_ERROR, ATTITUDE_ERROR, SPEED, SPEED_VIOLATION, MESSAGE_AGE, SLOT_ERROR) = (
    ROW[name] for name in ("cost", "formation_error", "velocity_error", "attitude_error", "speed", "speed_violation",
                           "message_age", "slot_error"))
"""The rows the compiled kernels write (numba reads them as compile-time constants)."""

INFO_METRICS = tuple(m for m in METRICS if m.info)
"""The metrics that are infos, in row order."""
INFO_METRIC_NAMES = tuple(m.name for m in INFO_METRICS)
INFO_METRIC_ROWS = tuple(ROW[name] for name in INFO_METRIC_NAMES)
OTHER_INFO_KEYS = ("connected", "action_clipped", "termination_reason")
"""The infos of ``parallel_env`` that are not metrics (what the agent observes or did, and why the episode ended)."""
INFO_KEYS = INFO_METRIC_NAMES + OTHER_INFO_KEYS
"""The per-agent info keys of ``parallel_env``, in order."""
PRIVILEGED_INFOS = tuple(m.name for m in INFO_METRICS if m.privileged)
"""Info keys computed from the true, noise-free states (and, for followers, the leader's reference velocity, which
only the leader observes): for evaluation and logging only, never as a policy's input."""


def _agent_info_function():
    """``agent_info``, generated from the declaration as one dict display (a dict built with ``zip`` made
    ``parallel_env.step`` 25% slower at paper-5; the display costs what the hand-written one did)."""
    items = [f"{name!r}: column[{ROW[name]}]" for name in INFO_METRIC_NAMES]
    items += [f"{key!r}: {key}" for key in OTHER_INFO_KEYS]
    source = (f"def agent_info(column, {', '.join(OTHER_INFO_KEYS)}):\n"
              f"    return {{{', '.join(items)}}}\n")
    namespace: dict = {}
    exec(compile(source, "<formation_env.metrics.agent_info>", "exec"), namespace)
    function = namespace["agent_info"]
    function.__doc__ = ("One agent's info dict of ``parallel_env`` (keys ``INFO_KEYS``, in order) from its ``column`` "
                        "of ``metrics`` (every row, a sequence) and the other infos (``OTHER_INFO_KEYS``).")
    return function


agent_info = _agent_info_function()


def vector_metric_infos(metrics):
    """The metric infos of ``vector_env`` as views of ``metrics`` (E, len(METRICS), M + 1): ``name`` (E, M) of the
    followers, ``leader_<name>`` (E,) of the leader where its column means something (``Metric.leader_info``)."""
    infos = {m.name: metrics[:, ROW[m.name], 1:] for m in INFO_METRICS}
    infos.update({f"leader_{m.name}": metrics[:, ROW[m.name], 0] for m in INFO_METRICS if m.leader_info})
    return infos
