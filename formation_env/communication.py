"""One-way leader broadcast, eq. 8: w_L = [xi_L (13), v_hat_L (3)] (16 numbers) every control step.

Only the leader transmits; followers never send anything. Each follower keeps the last message it received. With
the defaults every follower receives every message at once (age 0). Optional, off by default:

* ``delay_steps`` d: a message broadcast at step k arrives at step k + d, so a fresh arrival has age d;
* ``loss_probability`` p: each follower independently misses each arriving message with probability p (drawn
  from the env's generator); a follower that misses it keeps its previous message, whose age grows by 1.

The message age (steps since the held message was broadcast) is part of the follower's observation. At reset the
channel is primed with the initial broadcast, as if the hovering team had been broadcasting before t = 0, so
every follower starts with a message of age d.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from formation_env.dynamics import STATE_DIM
from formation_env.validation import check_int, check_real

MESSAGE_DIM = STATE_DIM + 3


@dataclass(frozen=True)
class CommConfig:
    """Broadcast channel settings.

    Attributes:
        loss_probability: probability in [0, 1] that a follower misses an arriving message.
        delay_steps: fixed transport delay d in control steps (>= 0).
    """

    loss_probability: float = 0.0
    delay_steps: int = 0

    def __post_init__(self) -> None:
        # option names (message_loss / message_delay) beside the field names, so an env user knows what to fix
        object.__setattr__(self, "loss_probability", check_real("option message_loss (CommConfig.loss_probability)",
                                                                 self.loss_probability, 0.0, 1.0))
        object.__setattr__(self, "delay_steps", check_int("option message_delay (CommConfig.delay_steps)",
                                                           self.delay_steps, minimum=0, maximum=100_000))


_ALL_DELIVERED = np.ones(0, dtype=np.bool_)


def draw_deliveries(loss_probability: float, n_followers: int, rng: np.random.Generator) -> np.ndarray:
    """Per follower, whether it receives the message arriving now (``rng.random(M) >= p``); an empty array when
    ``p = 0`` (every message delivered, no random draw)."""
    if loss_probability <= 0.0:
        return _ALL_DELIVERED
    return rng.random(n_followers) >= loss_probability


@numba.njit(cache=True)
def transmit_row(message, history, head, received, age, got, delay):  # pragma: no cover - compiled
    """One formation's channel step (module docstring, eq. 8): push ``message`` into the delay line ``history``
    (d + 1, 16) at ``head[0]``, deliver the message broadcast d steps ago to the followers with ``got`` True (all of
    them when ``got`` is empty) at age d; a follower that misses it keeps its message, one step older."""
    if delay == 0:
        arriving = message
    else:
        h = (head[0] + 1) % (delay + 1)
        head[0] = h
        for j in range(message.shape[0]):
            history[h, j] = message[j]
        arriving = history[(h + 1) % (delay + 1)]  # broadcast `delay` steps ago
    for i in range(received.shape[0]):
        if got.shape[0] == 0 or got[i]:
            for j in range(arriving.shape[0]):
                received[i, j] = arriving[j]
            age[i] = delay
        else:
            age[i] += 1.0
