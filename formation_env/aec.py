"""The AEC view of the ParallelEnv: PettingZoo's ``parallel_to_aec`` with each action checked as it is given.

PettingZoo's wrapper buffers the actions of a cycle and only steps the ParallelEnv after the last agent. A bad
action of an earlier agent then raises at the last agent's turn, with that earlier agent's action still in the
buffer: every further ``step`` raises again and the episode cannot continue. Here each action is checked
(``FormationParallelEnv.check_action``) before it is buffered: a bad one raises at once, the turn stays with the
same agent, and a valid action for it continues the episode.
"""

from __future__ import annotations

from typing import Any

from pettingzoo.utils.conversions import parallel_to_aec_wrapper
from pettingzoo.utils.wrappers import OrderEnforcingWrapper


class FormationAECWrapper(parallel_to_aec_wrapper):
    """``parallel_to_aec_wrapper`` that rejects a bad action at the turn of the agent that gave it."""

    def step(self, action: Any) -> None:
        agent = self.agent_selection
        if not (self.terminations[agent] or self.truncations[agent]):
            self.env.check_action(agent, action)
        super().step(action)


def to_aec(parallel_env: Any) -> OrderEnforcingWrapper:
    """The AEC env (``OrderEnforcingWrapper`` around ``FormationAECWrapper``), as ``parallel_to_aec`` builds it."""
    return OrderEnforcingWrapper(FormationAECWrapper(parallel_env))
