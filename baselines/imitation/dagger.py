"""DAgger (Ross, Gordon and Bagnell 2011, "A reduction of imitation learning and structured prediction to no-regret
online learning", Algorithm 3.1) with a registered controller (the NMPC) as the interactive expert.

Iteration i flies the mixture policy pi_i = beta_i pi* + (1 - beta_i) pi_hat_i on the learner's own states, with
``beta_i = beta ** i`` (so iteration 0 is the expert alone, i.e. behaviour cloning's data; Ross et al.'s
``beta_i = p^(i-1)``): in every step and follower slot, the expert's action is executed with probability beta_i
(a draw of this run's seeded generator), the student's otherwise. The expert labels *every* visited state, whoever
acted: the labels are aggregated over all iterations and the student is refitted on them (``bc.fit_policy``).

The learner flies ``formation_env.vector_env`` (E formations per condition). ``agent="follower"`` (the default): the
student is the shared follower policy and the leader of each formation is a fixed leading controller (``leader``).
``agent="leader"`` (``rollout_leader``): the student is the leader, which sees its own observation (the reference
velocity v_hat_L of eq. 19 and its preview, the followers' range and bearing, eqs. 5-7), through
``LeaderFeatures``; the expert's leader (the NMPC leader of eqs. 11-15) labels its states, and the followers are flown
by a fixed controller (``followers``: the expert's own followers, or e.g. the distilled follower policy).

Each formation has its own expert policies (``make_fixed_policies(expert, env)``, e.g. the NMPC's follower policies,
which act from one follower's observation, ``baselines.nmpc.policies``), called
in every step on the observation the learner sees, so a stateful expert (warm starts, dead reckoning) follows the
learner's trajectory; they are reset when their formation's episode ends. Expert labelling is done in this process
(the NMPC solves one follower in well under a millisecond on an idle core; worker processes did not pay on the shared
2-core machine).

Seeds: iteration i, condition c, formation e is reset with ``seed + 10_000 i + 1_000 c + e`` (below the evaluation
seeds, ``seeds.TRAINING_SEED_LIMIT``); one episode per formation and iteration.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from baselines.imitation.bc import check_slot_error_floor, fit_policy, numpy_actor, slot_error_weights
from baselines.imitation.seeds import DAGGER_SEED_BASE, check_training_seeds
from baselines.training.features import FollowerFeatures, LeaderFeatures

PolicyFactory = Callable[[Any], dict]
AGENTS = ("follower", "leader")


@dataclass(frozen=True)
class DaggerConfig:
    """A DAgger run.

    Attributes:
        scenario: built-in scenario name.
        conditions: ``baselines.suite`` condition names the rollouts cycle through (one vector env each).
        iterations: DAgger iterations (iteration 0: the expert flies).
        n_envs: formations per condition and iteration (each flies one episode).
        beta: the expert's share decays as ``beta ** i`` (0: the student flies from iteration 1 on).
        max_cycles: rollout episode length in steps (None: the scenario's).
        seed: first rollout seed (see the module docstring) and the seed of the fits and the mixing draws.
        epochs: epochs of each refit over the aggregated data, at least enough for ``min_updates`` minibatch steps.
        min_updates: fewest gradient steps of a refit (a first iteration of 10k samples is 20 minibatches an epoch:
            15 epochs of it left the student near the hover policy, flipping in 14 steps).
        batch_size, learning_rate: of the fits (Adam).
        time_budget: [s] stop after the iteration that passes this wall time (None: no limit).
        agent: ``"follower"`` (the shared follower policy learns) or ``"leader"`` (the leader learns).
        followers: ``agent="leader"``: the controller flying the followers, ``name`` or ``name:PATH`` of the registry
            (None: the expert's followers).
        slot_error_floor: [m] weight each sample of a follower refit by ``bc.slot_error_weights`` with this floor
            (None: unweighted).
        lr_final_fraction: each refit's learning rate decays on a cosine to this fraction (1: constant).
    """

    scenario: str = "paper-2"
    conditions: tuple[str, ...] = ("nominal", "random-start", "random-path")
    iterations: int = 6
    n_envs: int = 2
    beta: float = 0.5
    max_cycles: int | None = None
    seed: int = DAGGER_SEED_BASE
    epochs: int = 20
    min_updates: int = 3000
    batch_size: int = 512
    learning_rate: float = 1e-3
    time_budget: float | None = None
    agent: str = "follower"
    followers: str | None = None
    slot_error_floor: float | None = None
    lr_final_fraction: float = 1.0

    def __post_init__(self) -> None:
        if self.agent not in AGENTS:
            raise ValueError(f"DaggerConfig.agent must be one of {AGENTS}, got {self.agent!r}")
        if self.followers is not None and self.agent != "leader":
            raise ValueError(f"DaggerConfig.followers is for agent='leader' (the followers' controller), got "
                             f"followers={self.followers!r} with agent={self.agent!r}")
        for name in ("iterations", "n_envs", "epochs", "batch_size", "min_updates"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"DaggerConfig.{name} must be an integer >= 1, got {value!r}")
        if not 0.0 <= float(self.beta) <= 1.0:
            raise ValueError(f"DaggerConfig.beta must be in [0, 1], got {self.beta!r}")
        if self.slot_error_floor is not None:
            if self.agent != "follower":
                raise ValueError("DaggerConfig.slot_error_floor weights follower samples (their slot error); the "
                                 f"leader's student has none, got agent={self.agent!r}")
            check_slot_error_floor(self.slot_error_floor)
        if not 0.0 < float(self.lr_final_fraction) <= 1.0:
            raise ValueError(f"DaggerConfig.lr_final_fraction must be in (0, 1], got {self.lr_final_fraction!r}")
        if self.n_envs > 1_000:
            raise ValueError(f"DaggerConfig.n_envs must be <= 1000 (seed layout), got {self.n_envs}")
        object.__setattr__(self, "conditions", tuple(self.conditions))
        if len(self.conditions) > 10:
            raise ValueError(f"DaggerConfig.conditions: at most 10 (seed layout), got {len(self.conditions)}")
        check_training_seeds(self.seed, 10_000 * self.iterations, "DaggerConfig.seed")

    def rollout_seed(self, iteration: int, condition: int) -> int:
        return self.seed + 10_000 * iteration + 1_000 * condition


@dataclass
class Rollout:
    """One condition's rollouts of one iteration: student features ``x``, expert labels ``y`` (N, 4), raw follower
    observations ``obs`` (N, n_F), the executed actions ``executed`` (N, 4) and whether the expert executed them
    (``expert_acted`` (N,)), the formation and follower of each row, and per-formation ``steps`` / ``termination``."""

    x: np.ndarray
    y: np.ndarray
    obs: np.ndarray
    executed: np.ndarray
    expert_acted: np.ndarray
    formation: np.ndarray
    follower: np.ndarray
    steps: np.ndarray
    termination: np.ndarray


def _build_env(scenario: str, n_envs: int, max_cycles: int | None, options: dict) -> tuple[Any, Any]:
    import formation_env

    venv = formation_env.vector_env(scenario, n_envs, max_cycles=max_cycles, **options)
    single = formation_env.parallel_env(scenario, max_cycles=max_cycles, **options)
    return venv, single


def _step_live(venv: Any, actions: dict, live: np.ndarray, running: np.ndarray, steps: np.ndarray,
               termination: np.ndarray) -> dict:
    """Step ``venv``, count the step of the ``live`` formations and stop those whose episode ended (``running``
    False, ``termination`` its reason code); returns the observations."""
    obs, _, terminated, truncated, infos = venv.step(actions)
    steps[live] += 1
    for e in np.flatnonzero((terminated | truncated) & running):
        termination[e] = int(infos["final_info"]["termination_reason"][e]) if "final_info" in infos else 0
        running[e] = False
    return obs


def rollout(venv: Any, single: Any, student: Callable[[np.ndarray], np.ndarray], expert: str | PolicyFactory,
            leader: str | PolicyFactory, features: FollowerFeatures, beta: float, seed: int,
            rng: np.random.Generator) -> Rollout:
    """Fly one episode in each formation of ``venv`` with the mixture policy and label every follower step.

    Args:
        venv: ``formation_env.vector_env`` (E formations); ``single``: a parallel env of the same options (the
            experts' and leaders' factories build from it).
        student: ``features (n, F) -> actions (n, 4)`` (clipped here).
        expert: a name of ``baselines.training.fixed.make_fixed_policies`` (leading controllers) or a factory
            ``env -> {agent: policy}``; the expert's follower policies label.
        leader: the same choices; the leader's leader flies.
        beta: probability that the expert's action is executed (per step and follower slot).
        seed: formation e is reset with ``seed + e``.
    """
    from baselines.training.fixed import make_fixed_policies

    n_env, m = venv.num_envs, venv.n_followers
    followers = list(single.possible_agents[1:])
    experts = [make_fixed_policies(expert, single) for _ in range(n_env)]
    leaders = [e["leader"] for e in experts] if leader == expert else \
        [make_fixed_policies(leader, single)["leader"] for _ in range(n_env)]
    for policies in experts:
        for p in policies.values():
            getattr(p, "reset", lambda: None)()
    for p in leaders:
        getattr(p, "reset", lambda: None)()
    obs, _ = venv.reset(seed=seed)
    running = np.ones(n_env, dtype=bool)
    steps = np.zeros(n_env, dtype=np.int64)
    termination = np.zeros(n_env, dtype=np.int64)
    rows: dict[str, list] = {k: [] for k in ("x", "y", "obs", "executed", "expert", "formation", "follower")}
    hover = np.zeros(4, np.float32)
    while running.any():
        live = np.flatnonzero(running)
        raw = obs["followers"][live].reshape(-1, obs["followers"].shape[-1])
        x = features(raw)
        student_actions = np.clip(student(x), -1.0, 1.0).astype(np.float32).reshape(len(live), m, 4)
        labels = np.empty((len(live), m, 4), np.float32)
        actions = {"leader": np.zeros((n_env, 4), np.float32), "followers": np.zeros((n_env, m, 4), np.float32)}
        actions["followers"][:] = hover
        use_expert = rng.random((len(live), m)) < beta
        for r, e in enumerate(live):
            actions["leader"][e] = leaders[e](obs["leader"][e])
            for j, agent in enumerate(followers):
                labels[r, j] = experts[e][agent](obs["followers"][e, j])
        executed = np.where(use_expert[..., None], labels, student_actions)
        actions["followers"][live] = executed
        rows["x"].append(x)
        rows["y"].append(labels.reshape(-1, 4))
        rows["obs"].append(raw.astype(np.float32))
        rows["executed"].append(executed.reshape(-1, 4))
        rows["expert"].append(use_expert.reshape(-1))
        rows["formation"].append(np.repeat(live, m))
        rows["follower"].append(np.tile(np.arange(m), len(live)))
        obs = _step_live(venv, actions, live, running, steps, termination)
    return Rollout(*(np.concatenate(rows[k]) for k in ("x", "y", "obs", "executed", "expert", "formation",
                                                        "follower")), steps, termination)


def rollout_leader(venv: Any, single: Any, student: Callable[[np.ndarray], np.ndarray], expert: str | PolicyFactory,
                   followers: str | PolicyFactory | None, features: LeaderFeatures, beta: float, seed: int,
                   rng: np.random.Generator) -> Rollout:
    """Fly one episode in each formation of ``venv`` with the mixture policy for the *leader* and label every leader
    step with the expert's leader (its NMPC, eqs. 11-15, called on the observation the learner sees).

    ``venv``, ``single``, ``expert``, ``beta``, ``seed`` and ``rng`` are as in ``rollout``; ``student`` maps
    ``LeaderFeatures`` (n, F) to actions (n, 4).

    Args:
        followers: who flies the followers (``baselines.training.fixed.follower_policies``); None: the expert's
            own followers.
        features: ``LeaderFeatures`` of the leader's observation.

    Returns:
        A ``Rollout`` whose rows are leader steps (``follower`` is -1).
    """
    from baselines.training.fixed import follower_policies, make_fixed_policies, reset_policy

    n_env, agents = venv.num_envs, list(single.possible_agents)
    experts = [make_fixed_policies(expert, single) for _ in range(n_env)]
    flyers = [{a: e[a] for a in agents[1:]} if followers is None else follower_policies(followers, single)
              for e in experts]
    for e in range(n_env):
        for p in (experts[e]["leader"], *flyers[e].values()):
            reset_policy(p)
    obs, _ = venv.reset(seed=seed)
    running = np.ones(n_env, dtype=bool)
    steps = np.zeros(n_env, dtype=np.int64)
    termination = np.zeros(n_env, dtype=np.int64)
    rows: dict[str, list] = {k: [] for k in ("x", "y", "obs", "executed", "expert", "formation")}
    while running.any():
        live = np.flatnonzero(running)
        raw = obs["leader"][live]
        x = features(raw)
        student_actions = np.clip(student(x), -1.0, 1.0).astype(np.float32)
        labels = np.stack([experts[e]["leader"](obs["leader"][e]) for e in live]).astype(np.float32)
        actions = {"leader": np.zeros((n_env, 4), np.float32), "followers": np.zeros((n_env, len(agents) - 1, 4),
                                                                                       np.float32)}
        for e in live:
            for j, agent in enumerate(agents[1:]):
                actions["followers"][e, j] = flyers[e][agent](obs["followers"][e, j])
        use_expert = rng.random(len(live)) < beta
        executed = np.where(use_expert[:, None], labels, student_actions)
        actions["leader"][live] = executed
        for key, value in (("x", x), ("y", labels), ("obs", raw.astype(np.float32)), ("executed", executed),
                           ("expert", use_expert), ("formation", live)):
            rows[key].append(value)
        obs = _step_live(venv, actions, live, running, steps, termination)
    out = {k: np.concatenate(v) for k, v in rows.items()}
    return Rollout(out["x"], out["y"], out["obs"], out["executed"], out["expert"], out["formation"],
                   np.full(len(out["x"]), -1), steps, termination)


def dagger(cfg: DaggerConfig, model: Any, expert: str | PolicyFactory = "nmpc", leader: str | PolicyFactory = "nmpc",
           features: str = "relative", log: Callable[[str], None] = print,
           on_iteration: Callable[[int, dict], None] | None = None, data_path: str | Path | None = None) -> list[dict]:
    """Run DAgger on ``model`` (an SB3 model from ``bc.make_student`` over ``student_features(env, cfg.agent)``; its
    actor is refitted in place). ``cfg.agent == "leader"``: the leader learns (``rollout_leader``, followers flown by
    ``cfg.followers``) and ``leader`` is not used; ``"follower"``: the followers learn behind ``leader``.

    ``data_path``: the aggregated data (features ``x``, expert labels ``y``) is saved there after every iteration
    (``.npz``, atomically), so a policy can be refitted on it without flying again.

    Returns one dict per iteration (samples, the student's imitation loss on the new states before the refit, the
    fit's action MSE, crashes, wall time); ``on_iteration(i, row)`` is called after each (e.g. to save the policy).
    """
    from baselines.suite import select_conditions

    conditions = select_conditions(list(cfg.conditions))
    rng = np.random.default_rng(cfg.seed)
    envs = [_build_env(cfg.scenario, cfg.n_envs, cfg.max_cycles, c.env_options) for c in conditions]
    feats = student_features(envs[0][1], cfg.agent, features)
    data_x: list[np.ndarray] = []
    data_y: list[np.ndarray] = []
    history: list[dict] = []
    start = time.time()
    try:
        for i in range(cfg.iterations):
            beta = float(cfg.beta) ** i
            actor = numpy_actor(model)
            it_start = time.time()
            new_x, new_y, crashes, steps = [], [], 0, 0
            for c, (venv, single) in enumerate(envs):
                if cfg.agent == "leader":
                    ro = rollout_leader(venv, single, actor, expert, cfg.followers, feats, beta,
                                        cfg.rollout_seed(i, c), rng)
                else:
                    ro = rollout(venv, single, actor, expert, leader, feats, beta, cfg.rollout_seed(i, c), rng)
                new_x.append(ro.x)
                new_y.append(ro.y)
                crashes += int(np.count_nonzero(ro.termination))
                steps += int(ro.steps.sum())
            x, y = np.concatenate(new_x), np.concatenate(new_y)
            on_policy = float(np.mean((np.clip(actor(x), -1, 1) - y) ** 2))
            data_x.append(x)
            data_y.append(y)
            rollout_s = time.time() - it_start
            all_x, all_y = np.concatenate(data_x), np.concatenate(data_y)
            epochs = max(cfg.epochs, -(-cfg.min_updates // -(-len(all_x) // cfg.batch_size)))
            if data_path is not None:
                save_data(data_path, all_x, all_y)
            weights = None if cfg.slot_error_floor is None else slot_error_weights(all_x, cfg.slot_error_floor)
            fit = fit_policy(model.policy, all_x, all_y, epochs=epochs,
                             batch_size=cfg.batch_size, learning_rate=cfg.learning_rate, seed=cfg.seed + i, log=None,
                             standardize=True, sample_weight=weights, lr_final_fraction=cfg.lr_final_fraction)
            row = {"iteration": i, "beta": beta, "epochs": epochs, "new_samples": len(x),
                   "samples": int(sum(len(a) for a in data_x)),
                   "episodes": len(envs) * cfg.n_envs, "crashes": crashes, "steps": steps,
                   "student_loss_on_new_states": on_policy, "fit_action_mse": fit["action_mse"],
                   "rollout_s": rollout_s, "fit_s": time.time() - it_start - rollout_s,
                   "wall_s": time.time() - start}
            history.append(row)
            log(f"[dagger] iteration {i}: beta {beta:.3f}, {len(x)} new samples ({row['samples']} total), "
                f"{crashes}/{row['episodes']} episodes terminated, student loss on them {on_policy:.2e}, "
                f"fit MSE {fit['action_mse']:.2e}, {rollout_s:.0f} s rollouts + {row['fit_s']:.0f} s fit")
            if on_iteration is not None:
                on_iteration(i, row)
            if cfg.time_budget is not None and time.time() - start > cfg.time_budget:
                log(f"[dagger] time budget {cfg.time_budget:.0f} s reached after iteration {i}")
                break
    finally:
        for venv, single in envs:
            venv.close()
            single.close()
    return history


def student_features(env: Any, agent: str, kind: str = "relative") -> FollowerFeatures | LeaderFeatures:
    """The student's input map on ``env``: ``FollowerFeatures(kind)`` of a follower, or ``LeaderFeatures``."""
    if agent == "leader":
        return LeaderFeatures(env.observation_layout("leader"))
    return FollowerFeatures(env.observation_layout(env.possible_agents[1]), kind)


def config_dict(cfg: DaggerConfig) -> dict:
    return asdict(cfg)


def save_data(path: str | Path, x: np.ndarray, y: np.ndarray) -> Path:
    """The aggregated DAgger data as ``.npz`` (``x``: features, ``y``: expert labels), written atomically."""
    import io

    from baselines.files import write_atomic

    buffer = io.BytesIO()
    np.savez_compressed(buffer, x=x, y=y)
    return write_atomic(Path(path), buffer.getvalue())
