"""The NMPC controllers as env policies: observation in, normalised action out.

``make_policies(env)`` returns ``{agent: policy}``. Each policy reads **only its own agent's observation**
(through ``env.observation_layout(agent)``), plus what the agent knows by construction: its scenario entry
(desired offset, its own ``QuadrotorParams``, delta, N). It solves its NMPC for a physical input and returns the
env's normalised action (``formation_env.actions.input_to_action``, float32, shape (4,)).

* follower: chi_FL(k) = d_FL beta_FL (eq. 6) when the leader is visible. When it is not, the policy dead-reckons
  its last measurement with eq. 18 (own velocity and attitude, the last broadcast leader velocity); before any
  measurement it assumes it is on its slot and only tracks the broadcast velocity. The broadcast w_L (eq. 8) is
  used as received: with message age a > 0 the leader velocity and v_hat_L of that old message are held
  constant over the horizon.
* leader: chi_LF_i = d_LF_i beta_LF_i for visible followers (mask for the others), the reference preview
  v_hat_L(k..k+N) from its observation (``v_hat_L`` and ``v_hat_preview``).

``policy.last_stats``: the solver's statistics (``solver.OcpSolver``): ``status`` (``"ok"`` only for a plan that
passed its check), ``rung``, ``solve_time`` [s], ``iterations``, ``cost``, ``fallback`` / ``degraded`` (bool) and the
episode counts ``fallbacks`` / ``hover_fallbacks`` (reset with the policy; ``fallbacks_total`` is cumulative);
``policy.build_info`` reports the first build (compile) time.

An observation with a non-finite entry in a field the policy reads is not solved on: the step falls back (the
shifted plan, else hover) with status ``fallback_shift (non_finite_observation: <fields>)``, and nothing of it is
stored (the follower's dead-reckoning memory keeps its last finite values).
"""

from __future__ import annotations

import numpy as np

from baselines.nmpc.estimator import EstimatorConfig
from baselines.nmpc.follower import FollowerNmpc
from baselines.nmpc.leader import DEFAULT_ALPHA, LeaderNmpc
from baselines.nmpc.ocp import SolverOptions
from baselines.nmpc.weights import CONNECTIVITY_MARGIN
from formation_env.actions import input_to_action
from formation_env.dynamics import rotation_matrix

# "fast": the compiled SQP-RTI where a C compiler exists, else CasADi + IPOPT (with a warning). "rti" forces the
# RTI, which without a compiler runs in CasADi's virtual machine (~8 ms per follower solve, still faster than IPOPT).
SOLVER_ALIASES = {"fast": "auto", "auto": "auto", "rti": "rti", "ipopt": "ipopt"}


CHI_HAT_TOLERANCE = 1e-5
"""[m] chi_hat_LF in the (float32) observation equal to the controller's within this needs no rebuild."""


def _non_finite_fields(layout, obs: np.ndarray, names) -> list[str]:
    """The fields among ``names`` with a non-finite entry in ``obs``."""
    return [name for name in names if not np.all(np.isfinite(layout.get(obs, name)))]


def _own_state(layout, obs: np.ndarray) -> np.ndarray:
    xi = np.zeros(13)
    if "x" in layout.slices:
        xi[0:3] = layout.get(obs, "x")  # the position never enters the NMPC costs; zeros when not observed
    xi[3:6] = layout.get(obs, "v")
    q = np.asarray(layout.get(obs, "q"), dtype=np.float64)
    xi[6:10] = q / np.linalg.norm(q)
    xi[10:13] = layout.get(obs, "omega")
    return xi


class _PolicyBase:
    def __init__(self, agent: str, layout, params, controller):
        self.agent = agent
        self.layout = layout
        self.params = params
        self.controller = controller

    @property
    def last_stats(self) -> dict:
        return self.controller.last_stats

    @property
    def build_info(self) -> dict:
        return self.controller.solver.build_info

    def _action(self, u: np.ndarray) -> np.ndarray:
        return input_to_action(u, self.params).astype(np.float32).reshape(4)


class FollowerPolicy(_PolicyBase):
    """Follower NMPC (eqs. 16-18) acting from a follower observation."""

    def __init__(self, agent, layout, params, chi_hat_FL, delta, horizon, weights=None, options=None,
                 connectivity_radius=None, motor_lag_model=None, estimator=None):
        super().__init__(agent, layout, params,
                         FollowerNmpc(params, chi_hat_FL, weights, delta, horizon, options,
                                      connectivity_radius=connectivity_radius, motor_lag_model=motor_lag_model,
                                      estimator=estimator))
        self.chi_hat = np.asarray(chi_hat_FL, dtype=float)
        self.delta = float(delta)
        self.reset()

    def reset(self) -> None:
        self.controller.reset()
        self._chi = None  # last measured / dead-reckoned chi_FL
        self._prev = None  # (R, v_F, v_L) of the previous step, for dead reckoning

    FIELDS = ("v", "q", "omega", "w_v_L", "w_v_hat_L", "visible_L", "d_FL", "beta_FL")

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        lay = self.layout
        obs = np.asarray(obs, dtype=np.float64)
        bad = _non_finite_fields(lay, obs, self.FIELDS)
        if bad:
            return self._action(self.controller.fallback(f"non_finite_observation: {', '.join(bad)}"))
        xi = _own_state(lay, obs)
        v_l = np.asarray(lay.get(obs, "w_v_L"), dtype=float)
        v_hat = np.asarray(lay.get(obs, "w_v_hat_L"), dtype=float)
        if lay.get(obs, "visible_L")[0] > 0.5:
            self._chi = float(lay.get(obs, "d_FL")[0]) * np.asarray(lay.get(obs, "beta_FL"), dtype=float)  # eq. 6
        elif self._chi is not None and self._prev is not None:
            r_prev, v_f_prev, v_l_prev = self._prev
            self._chi = self._chi + self.delta * r_prev.T @ (v_l_prev - v_f_prev)  # eq. 18 (with delta)
        chi = self.chi_hat.copy() if self._chi is None else self._chi
        self._prev = (rotation_matrix(xi[6:10]), xi[3:6].copy(), v_l)
        u = self.controller.solve(xi, chi, v_l, v_hat)
        return self._action(u)


class LeaderPolicy(_PolicyBase):
    """Leader NMPC (eqs. 11-15) acting from the leader observation."""

    def __init__(self, agent, layout, params, n_followers, follower_v_max, delta, horizon, weights=None,
                 alpha=DEFAULT_ALPHA, options=None, connectivity_radius=None, motor_lag_model=None, estimator=None):
        self.m = int(n_followers)
        self._motor_lag_model, self._estimator = motor_lag_model, estimator
        self.horizon = int(horizon)
        super().__init__(agent, layout, params, None)
        self._weights, self._alpha, self._options = weights, alpha, options
        self._connectivity_radius = connectivity_radius
        self._follower_v_max = follower_v_max
        self._delta = delta
        self._fields = ("v", "q", "omega", "v_hat_L", "v_hat_preview",
                        *(f"{name}{i + 1}" for i in range(self.m)
                          for name in ("visible_F", "d_LF", "beta_LF", "chi_hat_LF")))

    def _ensure(self, chi_hat: np.ndarray) -> None:
        """(Re)build the controller when the desired offsets differ from its own (beyond float32 rounding)."""
        if self.controller is None or not np.allclose(chi_hat, self.controller.chi_hat, rtol=0.0,
                                                       atol=CHI_HAT_TOLERANCE):
            # chi_hat_LF only enters the initial error (eq. 14): the compiled problem is shared (cached by hash)
            self.controller = LeaderNmpc(self.params, chi_hat, self._follower_v_max, self._weights, self._alpha,
                                         self._delta, self.horizon, self._options,
                                         connectivity_radius=self._connectivity_radius,
                                         motor_lag_model=self._motor_lag_model, estimator=self._estimator)

    def reset(self) -> None:
        if self.controller is not None:
            self.controller.reset()

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        lay = self.layout
        obs = np.asarray(obs, dtype=np.float64)
        bad = _non_finite_fields(lay, obs, self._fields)
        if bad:
            return self._action(self.controller.fallback(f"non_finite_observation: {', '.join(bad)}"))
        xi = _own_state(lay, obs)
        m = self.m
        chi = np.zeros((m, 3))
        vis = np.zeros(m)
        chi_hat = np.zeros((m, 3))
        for i in range(m):
            vis[i] = lay.get(obs, f"visible_F{i + 1}")[0] > 0.5
            chi[i] = float(lay.get(obs, f"d_LF{i + 1}")[0]) * np.asarray(lay.get(obs, f"beta_LF{i + 1}"))  # eq. 6
            chi_hat[i] = lay.get(obs, f"chi_hat_LF{i + 1}")
        self._ensure(chi_hat)
        v_hat = np.vstack([lay.get(obs, "v_hat_L"), np.asarray(lay.get(obs, "v_hat_preview")).reshape(-1, 3)])
        u = self.controller.solve(xi, chi, vis, v_hat[: self.horizon + 1])
        return self._action(u)

    @property
    def last_stats(self) -> dict:
        return {} if self.controller is None else self.controller.last_stats

    @property
    def build_info(self) -> dict:
        return {} if self.controller is None else self.controller.solver.build_info


def make_policies(env, solver: str = "fast", weights=None, alpha: float = DEFAULT_ALPHA,
                  options: SolverOptions | None = None,
                  connectivity_margin: float | None = CONNECTIVITY_MARGIN, motor_lag_model: float | None = None,
                  estimator: EstimatorConfig | None = None) -> dict:
    """NMPC policies ``{agent: policy}`` for a ``formation_env`` env (parallel, AEC, or wrapped).

    Args:
        env: the environment; its scenario gives each agent's desired offset, parameters, delta and N.
        solver: "fast" (default: SQP-RTI on compiled generated C; CasADi + IPOPT where no C compiler exists),
            "rti" (the RTI even without a compiler, then in CasADi's virtual machine) or "ipopt" (converged
            reference).
        weights: cost weights (default: the env's own ``CostWeights``, so the NMPC minimises the env's cost).
        alpha: eq. 13's tuning parameter of the leader [1/m].
        options: full ``SolverOptions`` (overrides ``solver``).
        connectivity_margin: both NMPCs keep every ||chi|| below the sensing radius r less this margin [m], as
            a soft constraint (``weights.connectivity_residual``); None: no connectivity constraint.
        motor_lag_model: beyond the paper: the actuator time constant tau [s] of a first-order lag in the prediction
            model (``augment.py``); None (default): the paper's model.
        estimator: beyond the paper: an ``EstimatorConfig`` turns every agent's NMPC offset-free (a disturbance EKF
            whose estimate the NMPC predicts with; ``offset_free.make_offset_free_policies``); None (default): off.
    """
    base = getattr(env, "unwrapped", env)
    scenario = base.scenario
    radius = None
    if connectivity_margin is not None:
        radius = float(scenario.sensing_radius) - float(connectivity_margin)
        if not (np.isfinite(radius) and radius > 0):
            raise ValueError(f"connectivity_margin {connectivity_margin!r} leaves no room inside the sensing radius "
                             f"{scenario.sensing_radius} m")
    if weights is None:
        config = getattr(base, "config", None)
        weights = getattr(config, "cost_weights", None)
    if options is None:
        if solver not in SOLVER_ALIASES:
            raise ValueError(f"unknown solver {solver!r}; use one of {sorted(SOLVER_ALIASES)}")
        options = SolverOptions(solver=SOLVER_ALIASES[solver])
    m = scenario.n_followers
    params = [scenario.agent_params(i) for i in range(m + 1)]
    policies = {}
    for index, agent in enumerate(base.possible_agents):
        layout = base.observation_layout(agent)
        if index == 0:
            pol = LeaderPolicy(agent, layout, params[0], m, [p.v_max for p in params[1:]], scenario.delta,
                               scenario.horizon, weights, alpha, options, radius, motor_lag_model, estimator)
            pol._ensure(scenario.chi_hat_LF_array)
        else:
            pol = FollowerPolicy(agent, layout, params[index], scenario.chi_hat_FL_array[index - 1],
                                 scenario.delta, scenario.horizon, weights, options, radius, motor_lag_model,
                                 estimator)
        policies[agent] = pol
    return policies
