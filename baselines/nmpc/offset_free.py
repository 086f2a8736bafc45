"""The offset-free NMPC (``nmpc-of``, beyond the paper): the paper's leader and follower NMPCs predicting with an
on-line disturbance estimate.

The paper's NMPC has no integral action: a heavier quad, a weaker motor or a steady wind leave a steady offset (or,
for the leader, a steady sink). ``nmpc-of`` is the standard remedy (Pannocchia and Rawlings 2003; Maeder, Borrelli
and Morari 2009): each agent augments eq. 1 with a constant inertial force and a constant body torque offset
(``model.state_derivative(..., disturbance=d)``), estimates them with an EKF on its own state only
(``estimator.DisturbanceEkf``), and its NMPC predicts with the estimate, the input cost taken about the input that
hovers against it (``model.steady_input``). Everything else (costs, constraints, solver, ladder) is the paper's
NMPC. The estimate is a parameter of the generated code: nothing is rebuilt at run time.

``make_offset_free_policies(env, estimator=EstimatorConfig(), **kwargs)``: ``kwargs`` as ``policies.make_policies``
(``solver``, ``motor_lag_model`` for an actuator-lag model, ...). ``policy.last_stats`` adds the EKF's figures
(``estimator.DisturbanceEkf.stats``).
"""

from __future__ import annotations

from baselines.nmpc.estimator import EstimatorConfig
from baselines.nmpc.ocp import SolverOptions
from baselines.nmpc.policies import SOLVER_ALIASES, make_policies

DEFAULT_BUDGET: float | None = SolverOptions().budget
"""The real-time budget of ``nmpc-of``'s fast solver per control step, in control periods of CPU time
(``SolverOptions.budget``): the same as the paper's ``nmpc``, off by default (a closed loop in which it binds
depends on the machine's load); ``options=SolverOptions(budget=1.0)`` sets one period."""


def make_offset_free_policies(env, estimator: EstimatorConfig | None = None, solver: str = "fast",
                              options: SolverOptions | None = None, **kwargs) -> dict:
    """Offset-free NMPC policies ``{agent: policy}`` for every agent of ``env`` (leader included).

    Args:
        env: the environment (as ``make_policies``).
        estimator: the EKF's tuning (default ``EstimatorConfig()``).
        solver: as ``make_policies`` (the real-time budget: ``DEFAULT_BUDGET``).
        options: full ``SolverOptions`` (overrides ``solver`` and the default budget).
        **kwargs: the other arguments of ``policies.make_policies`` (e.g. ``motor_lag_model``).
    """
    if options is None:
        if solver not in SOLVER_ALIASES:
            raise ValueError(f"unknown solver {solver!r}; use one of {sorted(SOLVER_ALIASES)}")
        options = SolverOptions(solver=SOLVER_ALIASES[solver], budget=DEFAULT_BUDGET)
    return make_policies(env, options=options, estimator=EstimatorConfig() if estimator is None else estimator,
                         **kwargs)
