"""The paper's NMPC controllers (section 3) as reference policies: ``make_policies(env)``.

Needs the ``nmpc`` extra (casadi). ``solver="fast"`` (default) is a real-time-iteration SQP on CasADi-generated C
(compiled once with the system C compiler, cached under ``$FORMATION_ENV_CACHE`` or ``~/.cache/formation_env``);
``solver="ipopt"`` is the converged CasADi + IPOPT reference, also used where no C compiler exists.
"""

from baselines.nmpc.codegen import cache_dir
from baselines.nmpc.follower import FollowerNmpc
from baselines.nmpc.leader import DEFAULT_ALPHA, LeaderNmpc
from baselines.nmpc.ocp import SolverOptions
from baselines.nmpc.policies import FollowerPolicy, LeaderPolicy, make_policies
from baselines.nmpc.solver import OcpSolver
from baselines.nmpc.weights import NmpcWeights

__all__ = [
    "DEFAULT_ALPHA",
    "FollowerNmpc",
    "FollowerPolicy",
    "LeaderNmpc",
    "LeaderPolicy",
    "NmpcWeights",
    "OcpSolver",
    "SolverOptions",
    "cache_dir",
    "make_policies",
]
