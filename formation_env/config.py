"""Environment options: one frozen dataclass; unknown options are rejected with the list of valid ones."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any

from formation_env.communication import CommConfig
from formation_env.disturbances import Disturbances
from formation_env.initial_states import RandomStart
from formation_env.paths import PATH_NAMES
from formation_env.rewards import CostWeights
from formation_env.sensing import SensingNoise
from formation_env.validation import check_bool


@dataclass(frozen=True)
class EnvConfig:
    """Options of ``formation_env.parallel_env(..., **options)``.

    Attributes:
        include_position: add the follower's own absolute position ``x`` to its observation (off by default).
            Note that with the default ``broadcast_position=True`` a follower that sees the leader can still
            reconstruct its own position, x_F = w_x_L - R_F d_FL beta_FL (to float32 precision), because eq. 8
            broadcasts the leader's position.
        broadcast_position: include the leader's position ``w_x_L`` of the broadcast w_L (eq. 8) in the
            follower's observation (default True, as in the paper). False leaves it out, so that a follower has
            no absolute position at all (unless ``include_position``); the NMPC follower does not need it.
        range_noise_std: Gaussian range-measurement noise [m] (eq. 6), 0 = off.
        bearing_noise_std: Gaussian bearing-measurement noise (~rad), 0 = off.
        message_loss: probability that a follower misses a broadcast (eq. 8), 0 = off.
        message_delay: broadcast transport delay [control steps], 0 = off.
        terminate_on_disconnect: end the episode when a follower leaves the leader's sensing radius.
        cost_weights: reward weights (shared with the NMPC baselines).

    Robustness conditions (all off by default; the controllers keep the nominal model, ``formation_env.disturbances``):

    Attributes:
        mass_scale: true mass of every quad = ``mass_scale`` x nominal (1 = nominal).
        airframe_spread: s in [0, 0.5]: per episode and quad, mass, each inertia entry, the thrust gain and the torque
            gain are multiplied by independent draws from U[1 - s, 1 + s] (0 = off).
        airframe_leader: apply ``mass_scale`` and ``airframe_spread`` to the leader too (default); False keeps the
            leader nominal, so that only the followers' airframes differ from the model.
        wind_force: constant inertial force on every quad [N] (3 numbers).
        wind_gust_std: stationary standard deviation of an Ornstein-Uhlenbeck gust force, per quad and axis [N].
        wind_gust_tau: correlation time of the gusts [s].
        motor_lag: time constant of a first-order lag between the commanded and the applied input [s] (0 = off).
        thrust_loss: fraction in [0, 1) of thrust (and torque) that follower ``thrust_loss_follower`` loses from
            ``thrust_loss_time`` [s] on.
        thrust_loss_follower: the follower i (1 .. M) that loses thrust under ``thrust_loss``.
        thrust_loss_time: the time [s] from which ``thrust_loss`` applies.
        failure_follower: 0 = none; i = follower_i's motors stop at ``failure_time`` [s]: it falls, leaves
            ``env.agents`` (terminated, ``termination_reason`` "failed") and the team goes on without it.
        failure_time: the time [s] at which follower ``failure_follower``'s motors stop.
        ground: a ground plane at z = 0: a team quad that reaches it has crashed (termination reason "ground").
        random_start: ``True``, a ``RandomStart`` or a dict of its fields: random yaw, tilt, velocity and
            displacement within r at every reset (instead of the scenario's start).
        reference_path: the leader's reference velocity: ``"scenario"`` (the scenario's, eq. 19 by default),
            ``"random"`` (a random smooth velocity within v_max per episode) or ``"turns"`` (constant speed with
            random turns), see ``formation_env.paths``.
    """

    include_position: bool = False
    broadcast_position: bool = True
    range_noise_std: float = 0.0
    bearing_noise_std: float = 0.0
    message_loss: float = 0.0
    message_delay: int = 0
    terminate_on_disconnect: bool = False
    cost_weights: CostWeights = field(default_factory=CostWeights)
    # the plant options: their defaults are defined once, in Disturbances
    mass_scale: float = Disturbances.mass_scale
    airframe_spread: float = Disturbances.airframe_spread
    airframe_leader: bool = Disturbances.airframe_leader
    wind_force: tuple[float, float, float] = Disturbances.wind_force
    wind_gust_std: float = Disturbances.wind_gust_std
    wind_gust_tau: float = Disturbances.wind_gust_tau
    motor_lag: float = Disturbances.motor_lag
    thrust_loss: float = Disturbances.thrust_loss
    thrust_loss_follower: int = Disturbances.thrust_loss_follower
    thrust_loss_time: float = Disturbances.thrust_loss_time
    failure_follower: int = Disturbances.failure_follower
    failure_time: float = Disturbances.failure_time
    ground: bool = False
    random_start: bool | RandomStart = False
    reference_path: str = "scenario"

    def __post_init__(self) -> None:
        for name in ("include_position", "broadcast_position", "terminate_on_disconnect", "ground"):
            check_bool(f"option {name}", getattr(self, name))
        if isinstance(self.random_start, Mapping):  # RandomStart fields, e.g. from a JSON config
            try:
                object.__setattr__(self, "random_start", RandomStart(**self.random_start))
            except TypeError as exc:
                raise TypeError(f"option random_start: {exc}; RandomStart fields: "
                                f"{[f.name for f in fields(RandomStart)]}") from exc
        if not isinstance(self.random_start, RandomStart):
            check_bool("option random_start", self.random_start)
        if self.reference_path not in PATH_NAMES:
            raise ValueError(f"option reference_path must be one of {list(PATH_NAMES)}, got {self.reference_path!r}")
        disturbances = Disturbances.from_options(self)  # validates the condition options
        for name in Disturbances.option_names():
            object.__setattr__(self, name, getattr(disturbances, name))
        if not isinstance(self.cost_weights, CostWeights):
            raise TypeError(f"option cost_weights must be a CostWeights, got {type(self.cost_weights).__name__}")
        # validate the parts early, with their own messages, and keep the checked values (2.0 -> 2)
        noise, comm = self.sensing_noise, self.comm
        object.__setattr__(self, "range_noise_std", noise.range_std)
        object.__setattr__(self, "bearing_noise_std", noise.bearing_std)
        object.__setattr__(self, "message_loss", comm.loss_probability)
        object.__setattr__(self, "message_delay", comm.delay_steps)

    @property
    def sensing_noise(self) -> SensingNoise:
        return SensingNoise(self.range_noise_std, self.bearing_noise_std)

    @property
    def disturbances(self) -> Disturbances:
        """The model-mismatch, wind and fault options (``formation_env.disturbances``)."""
        return Disturbances.from_options(self)

    @property
    def start_sampler(self) -> RandomStart | None:
        """The ``RandomStart`` of ``random_start`` (None: the scenario's own start)."""
        if isinstance(self.random_start, RandomStart):
            return self.random_start
        return RandomStart() if self.random_start else None

    @property
    def comm(self) -> CommConfig:
        return CommConfig(self.message_loss, self.message_delay)

    @classmethod
    def option_names(cls) -> list[str]:
        return [f.name for f in fields(cls)]

    @classmethod
    def from_options(cls, options: Mapping[str, Any]) -> EnvConfig:
        """Build from keyword options; unknown names raise ``TypeError`` listing the valid ones."""
        unknown = sorted(set(options) - set(cls.option_names()))
        if unknown:
            raise TypeError(f"unknown option(s) {unknown}; valid options: {cls.option_names()}")
        return cls(**options)
