"""Environment options: one frozen dataclass; unknown options are rejected with the list of valid ones."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any

from formation_env.communication import CommConfig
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
    """

    include_position: bool = False
    broadcast_position: bool = True
    range_noise_std: float = 0.0
    bearing_noise_std: float = 0.0
    message_loss: float = 0.0
    message_delay: int = 0
    terminate_on_disconnect: bool = False
    cost_weights: CostWeights = field(default_factory=CostWeights)

    def __post_init__(self) -> None:
        for name in ("include_position", "broadcast_position", "terminate_on_disconnect"):
            check_bool(f"option {name}", getattr(self, name))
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
