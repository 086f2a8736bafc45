"""Train a parameter-shared PPO follower policy (stable-baselines3) on the formation env.

``formation-env train --scenario paper-2 --timesteps 3000000 --seed 0 --out runs/NAME``

The run folder holds::

    config.json                 the TrainConfig (a resumed run reads it back)
    checkpoints/ppo_<steps>.zip periodic checkpoints (also written when the run is interrupted: Ctrl-C / SIGTERM)
    tb/                         TensorBoard logs (rollout/*, train/*, eval/formation_rms_cm, eval/reached_pct ...)
    eval.csv, train.csv         the evaluation callback's and the rollouts' figures against timesteps
    best_policy.zip             the policy with the lowest evaluation mean formation error so far (seeds 10000+)
    policy.zip                  the final policy
    training_curve.png          training return and evaluation formation error against timesteps
    profile.json                wall time split (env stepping vs. the rest), from the adapter's timers

``--resume`` continues from the newest *valid* checkpoint (same config; ``--timesteps`` is the new total), and says
which broken ones it skipped. Every file is written atomically (a temporary file renamed into place, the metadata
inside the zip), and a second Ctrl-C while a checkpoint is being written waits until it is complete, so an
interruption never leaves a truncated checkpoint. Saved policies are self-contained (``baselines.ppo.policy``).
Optional warm start (``bc_samples > 0``): before PPO, the actor is fitted to the simple baseline's actions (behaviour
cloning on PD rollouts with perturbed actions, DART-style) and the critic to the discounted training returns of those
rollouts; PPO then improves on it.
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import re
import signal
import threading
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from baselines import controllers
from baselines.files import write_atomic
from baselines.ppo.policy import (
    NumpyActor,
    PPOFollowerPolicy,
    policy_file_problem,
    policy_load_problem,
    save_policy,
)
from baselines.ppo.subproc import SubprocSharedFollowerVecEnv
from baselines.ppo.vec_env import SharedFollowerVecEnv
from baselines.seeds import TRAIN_BC_OFFSET, TRAIN_EVAL_OFFSET
from baselines.training.features import FEATURE_SETS, FollowerFeatures
from baselines.training.fixed import make_fixed_policies
from baselines.training.hyperparameters import PPO_DEFAULTS
from baselines.training.reward import TrainReward
from formation_env.config import EnvConfig
from formation_env.validation import check_int, check_real, check_seed

CHECKPOINT_RE = re.compile(r"ppo_(\d+)\.zip$")

ROBUST_ENV_OPTIONS = {
    "airframe_spread": 0.1,  # followers' mass, inertia, thrust and torque gains each within +-10 % per episode
    "airframe_leader": False,  # the PD leader of training has no integral action: a mismatched one sinks
    "wind_gust_std": 0.02,  # [N] Ornstein-Uhlenbeck gusts, about 3 % of the weight (0.68 kg)
    "wind_gust_tau": 2.0,  # [s]
    # milder than the suite's random starts (yaw 180 deg, tilt 20 deg, 0.3 m/s): from a yaw of 180 deg a follower's
    # body-frame slot (eq. 7) is across the leader, and 3M steps of PPO did not learn to survive that (the first run)
    "random_start": {"max_yaw_deg": 45.0, "max_tilt_deg": 10.0, "max_speed": 0.15, "max_displacement": 0.4},
    "message_loss": 0.3,  # broadcast loss (eq. 8)
    "ground": True,
}
"""The randomised training conditions of the robust shipped policy (``formation-env train --recipe robust``)."""
RECIPES: dict[str, dict[str, Any]] = {
    "nominal": {},
    # alive bonus 2: from a random start a follower may be 1 m off its slot (training reward about -1 per step with
    # the bonus of 1), and then crashing at once (-50) pays better than living: the first robust run learned that.
    # and a behaviour-cloning warm start from the PD followers under the same conditions
    "robust": {"env_options": ROBUST_ENV_OPTIONS, "alive_bonus": 2.0, "bc_samples": 200_000},
}
"""``TrainConfig`` fields of each ``--recipe`` (the nominal recipe is the defaults)."""

FLOAT_RANGES: dict[str, tuple[float | None, float | None, bool, bool]] = {
    # field: (low, high, low_open, high_open); every value must also be finite (env_clip may be inf: no clip)
    "env_clip": (0.0, None, False, False),
    "alive_bonus": (-1e6, 1e6, False, False),
    "formation_l1": (0.0, 1e6, False, False),
    "crash_penalty": (0.0, 1e6, False, False),
    "learning_rate": (0.0, 1.0, True, False),
    "lr_final_fraction": (0.0, 1.0, False, False),  # the rate decays: a fraction above 1 or below 0 is a mistake
    "target_kl": (0.0, 1e3, True, False),  # None = off
    "gamma": (0.0, 1.0, False, True),  # < 1: the warm start's returns divide by 1 - gamma
    "gae_lambda": (0.0, 1.0, False, False),
    "clip_range": (0.0, 1.0, True, False),
    "ent_coef": (0.0, 1e3, False, False),
    "vf_coef": (0.0, 1e3, False, False),
    "max_grad_norm": (0.0, 1e6, True, False),
    "log_std_init": (-10.0, 2.0, False, False),  # the action std of a normalised action in [4.5e-5, 7.4]
    "bc_noise": (0.0, 2.0, False, False),  # std of a perturbation of an action in [-1, 1]
}
"""The range of every float field of ``TrainConfig``, checked there and by the ``train`` command's options (one
definition)."""


@dataclass
class TrainConfig:
    """Everything a training run depends on (saved as ``config.json`` in the run folder).

    Attributes:
        scenario: built-in scenario name.
        timesteps: total environment steps of one follower slot summed over slots (SB3 ``total_timesteps``).
        seed: seed of the formations, the policy initialisation and the evaluation episodes.
        leader: fixed leader during training: ``pd`` (default, cheap) or ``nmpc``.
        n_envs: formations stepped side by side (each contributes M follower slots to the VecEnv).
        n_workers: processes the formations are split over (1 = in this process; see the profile).
        features: follower feature set (``relative`` or ``raw``).
        normalize_obs: wrap the VecEnv in SB3's ``VecNormalize`` (observations only); the statistics are saved
            inside the policy file.
        max_cycles: training episode length (None = the scenario's 800 steps).
        env_clip, alive_bonus, formation_l1, crash_penalty: the ``TrainReward``.
        n_steps ... activation: PPO hyper-parameters (``n_steps`` per slot and rollout). The learning rate decays
            linearly from ``learning_rate`` to ``lr_final_fraction * learning_rate``; ``target_kl`` stops a
            rollout's epochs early (SB3). Without both, the policy collapsed after ~2.4M steps (approx. KL 0.05-0.15
            once the action std had shrunk to 0.025).
        bc_samples: follower samples of the behaviour-cloning warm start (0 = PPO from scratch).
        bc_epochs, bc_noise: BC epochs, std of the perturbation added to the PD actions while collecting.
        checkpoint_every, eval_every: in timesteps; eval_episodes: episodes per evaluation (PD leader unless
            ``leader`` is nmpc).
        threads: torch threads (1 on a shared 2-core machine).
        init_from: a saved policy (zip or run folder, e.g. of ``formation-env imitate``) whose actor and critic start
            PPO instead of a fresh initialisation (its ``net_arch`` and ``activation`` replace this config's; its
            feature set and observation normalisation must match); excludes ``bc_samples``.
        env_options: options of the training env (``formation_env.EnvConfig``: noise, loss, the robustness conditions
            of ``formation_env.disturbances`` ...), also used by the evaluations during training. ``ROBUST_ENV_OPTIONS``
            is the randomised recipe (``formation-env train --recipe robust``).
    """

    scenario: str = "paper-2"
    timesteps: int = 3_000_000
    seed: int = 0
    leader: str = "pd"
    n_envs: int = 2
    n_workers: int = 1
    features: str = "relative"
    normalize_obs: bool = False
    max_cycles: int | None = None
    env_clip: float = TrainReward.env_clip  # the reward's defaults are defined once, in TrainReward
    alive_bonus: float = TrainReward.alive_bonus
    formation_l1: float = TrainReward.formation_l1
    crash_penalty: float = TrainReward.crash_penalty
    n_steps: int = 1024
    batch_size: int = 512
    n_epochs: int = PPO_DEFAULTS.n_epochs  # PPO's defaults are defined once, shared with RLlib
    learning_rate: float = PPO_DEFAULTS.learning_rate
    lr_final_fraction: float = 0.1
    target_kl: float | None = 0.02
    gamma: float = PPO_DEFAULTS.gamma
    gae_lambda: float = PPO_DEFAULTS.gae_lambda
    clip_range: float = PPO_DEFAULTS.clip_range
    ent_coef: float = PPO_DEFAULTS.ent_coef
    vf_coef: float = PPO_DEFAULTS.vf_coef
    max_grad_norm: float = PPO_DEFAULTS.max_grad_norm
    log_std_init: float = PPO_DEFAULTS.log_std_init
    net_arch: list[int] = field(default_factory=lambda: list(PPO_DEFAULTS.net_arch))
    activation: str = PPO_DEFAULTS.activation
    bc_samples: int = 0
    bc_epochs: int = 30
    bc_noise: float = 0.05
    checkpoint_every: int = 200_000
    eval_every: int = 200_000
    eval_episodes: int = 8
    threads: int = 1
    env_options: dict = field(default_factory=dict)
    init_from: str | None = None

    def __post_init__(self) -> None:
        for name in ("timesteps", "n_envs", "n_workers", "n_steps", "batch_size", "n_epochs", "checkpoint_every",
                     "eval_every", "eval_episodes", "threads", "bc_epochs"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"TrainConfig.{name} must be an integer >= 1, got {value!r}")
        if isinstance(self.bc_samples, bool) or not isinstance(self.bc_samples, int) or self.bc_samples < 0:
            raise ValueError(f"TrainConfig.bc_samples must be an integer >= 0, got {self.bc_samples!r}")
        try:  # the envs' rules; TypeErrors reported as ValueErrors, as every other field's (the CLI's usage errors)
            check_seed("TrainConfig.seed", self.seed, allow_none=False)
            if self.max_cycles is not None:
                check_int("TrainConfig.max_cycles", self.max_cycles, minimum=1)
            for name, (low, high, low_open, high_open) in FLOAT_RANGES.items():
                value = getattr(self, name)
                if (name == "target_kl" and value is None) or (name == "env_clip" and value == math.inf):
                    continue
                setattr(self, name, check_real(f"TrainConfig.{name}", value, low, high, low_open, high_open))
            if not isinstance(self.net_arch, list | tuple) or not self.net_arch:
                raise ValueError(f"TrainConfig.net_arch must be a non-empty list of widths, got {self.net_arch!r}")
            for width in self.net_arch:
                check_int("TrainConfig.net_arch width", width, minimum=1, maximum=65_536)
        except TypeError as exc:
            raise ValueError(str(exc)) from exc
        for name, valid in (("leader", tuple(controllers.leader_names())), ("features", FEATURE_SETS),
                            ("activation", ("tanh", "relu", "elu"))):
            if getattr(self, name) not in valid:
                raise ValueError(f"TrainConfig.{name} must be one of {list(valid)}, got {getattr(self, name)!r}")
        if not isinstance(self.env_options, dict):
            raise ValueError(f"TrainConfig.env_options must be a dict of env options, got {self.env_options!r}")
        try:
            EnvConfig.from_options(self.env_options)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"TrainConfig.env_options: {exc}") from exc
        if self.init_from is not None and self.bc_samples > 0:
            raise ValueError("TrainConfig: init_from and bc_samples are two warm starts; give one")
        if self.env_options.get("failure_follower"):
            raise ValueError("TrainConfig.env_options: failure_follower is not supported for training (a failed "
                             "follower's slot cannot reset on its own)")

    def reward(self) -> TrainReward:
        return TrainReward(env_clip=self.env_clip, alive_bonus=self.alive_bonus, formation_l1=self.formation_l1,
                           crash_penalty=self.crash_penalty)

    @classmethod
    def from_dict(cls, data: dict) -> TrainConfig:
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"unknown TrainConfig field(s) {unknown}; valid: {sorted(names)}")
        return cls(**data)


# ---------------------------------------------------------------------------------------------- helpers


class LinearLR:
    """Learning rate ``start -> end`` linear in SB3's ``progress_remaining`` (1 -> 0); picklable."""

    def __init__(self, start: float, end: float) -> None:
        self.start, self.end = float(start), float(end)

    def __call__(self, progress_remaining: float) -> float:
        return self.end + (self.start - self.end) * progress_remaining


def latest_checkpoint(out: str | Path, log=None, load: bool = True) -> Path | None:
    """The newest usable ``checkpoints/ppo_<steps>.zip`` of a run folder, or None.

    Broken checkpoints (truncated, not a zip, metadata missing, and with ``load`` one that fails a trial
    ``PPO.load``, such as a valid zip with a corrupt ``policy.pth``) are skipped; ``log`` (if given) is told which
    and why.
    """
    folder = Path(out) / "checkpoints"
    if not folder.is_dir():
        return None
    found = sorted(((int(m.group(1)), p) for p in folder.iterdir() if (m := CHECKPOINT_RE.search(p.name))),
                   reverse=True)
    check = policy_load_problem if load else policy_file_problem
    for _, path in found:
        problem = check(path)
        if problem is None:
            return path
        if log is not None:
            log(f"skipping broken checkpoint {path}: {problem}")
    return None


@contextlib.contextmanager
def interrupts_deferred(log=None):
    """Hold Ctrl-C / SIGTERM until the block is done (e.g. a checkpoint being written), then raise
    ``KeyboardInterrupt`` if one came. Outside the main thread (no signal handlers there) it does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    received: list[int] = []

    def hold(signum, frame):
        received.append(signum)
        if log is not None:
            log("interrupt received: finishing the checkpoint first")

    old = {sig: signal.signal(sig, hold) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
    if received:
        raise KeyboardInterrupt


def _write_json_atomic(path: Path, data: dict) -> None:
    write_atomic(path, json.dumps(data, indent=1).encode())


def _timed(venv: Any) -> Any:
    """Wrap a VecEnv so that the wall time of its ``step_wait`` / ``reset`` (the env side) is accumulated."""
    from stable_baselines3.common.vec_env import VecEnvWrapper

    class TimedVecEnv(VecEnvWrapper):
        def __init__(self, inner: Any) -> None:
            super().__init__(inner)
            self.env_time = 0.0
            self.env_steps = 0

        @property
        def timers(self) -> dict[str, float]:
            return dict(self.venv.timers)

        def step_wait(self):
            start = time.perf_counter()
            out = self.venv.step_wait()
            self.env_time += time.perf_counter() - start
            self.env_steps += 1
            return out

        def reset(self):
            start = time.perf_counter()
            out = self.venv.reset()
            self.env_time += time.perf_counter() - start
            return out

    return TimedVecEnv(venv)


def _meta(cfg: TrainConfig, num_timesteps: int) -> dict:
    return {"format": 1, "features": cfg.features, "scenario": cfg.scenario, "leader": cfg.leader,
            "timesteps": int(num_timesteps), "reward": cfg.reward().as_dict(), "normalize_obs": cfg.normalize_obs,
            "clip_obs": 10.0, "train_config": asdict(cfg)}


def _obs_rms(venv: Any) -> Any:
    from stable_baselines3.common.vec_env import VecNormalize

    return venv.obs_rms if isinstance(venv, VecNormalize) else None


def _make_venv(cfg: TrainConfig, seed: int):
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    kwargs = dict(n_envs=cfg.n_envs, leader=cfg.leader, features=cfg.features, reward=cfg.reward(),
                  max_cycles=cfg.max_cycles, seed=seed, env_options=dict(cfg.env_options))
    if cfg.n_workers > 1:
        inner = SubprocSharedFollowerVecEnv(cfg.scenario, n_workers=cfg.n_workers, **kwargs)
    else:
        inner = SharedFollowerVecEnv(cfg.scenario, **kwargs)
    raw = _timed(inner)
    venv = VecMonitor(raw)
    if cfg.normalize_obs:
        venv = VecNormalize(venv, norm_obs=True, norm_reward=False, clip_obs=10.0, gamma=cfg.gamma)
    return venv, raw


def _policy_kwargs(cfg: TrainConfig) -> dict:
    import torch

    act = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU, "elu": torch.nn.ELU}[cfg.activation]
    return {"log_std_init": cfg.log_std_init, "activation_fn": act,
            "net_arch": {"pi": list(cfg.net_arch), "vf": list(cfg.net_arch)}}


def evaluation_policies(model: Any, env: Any, cfg: TrainConfig, obs_rms: Any, leader_policies: dict) -> dict:
    """Deterministic follower policies from the current ``model`` (numpy actor) plus the given leader."""
    base = getattr(env, "unwrapped", env)
    followers = base.possible_agents[1:]
    features = FollowerFeatures(base.observation_layout(followers[0]), cfg.features)
    norm = None
    if obs_rms is not None:
        norm = {"mean": obs_rms.mean.tolist(), "var": obs_rms.var.tolist(), "clip": 10.0}
    actor = NumpyActor(model.policy)
    policies = {f: PPOFollowerPolicy(actor, features, norm) for f in followers}
    policies["leader"] = leader_policies["leader"]
    return policies


# ---------------------------------------------------------------------------------------------- callbacks


def _callbacks(cfg: TrainConfig, out: Path):
    from stable_baselines3.common.callbacks import BaseCallback

    import formation_env
    from baselines.evaluate import episode_metrics, summarise
    from baselines.rollout import run_episode

    class FormationCallback(BaseCallback):
        """Checkpoints, evaluation (formation error, to TensorBoard and eval.csv), train.csv, best policy."""

        def __init__(self) -> None:
            super().__init__()
            self.next_ckpt = 0
            self.next_eval = 0
            self.best = math.inf
            self.eval_env = formation_env.parallel_env(cfg.scenario, max_cycles=cfg.max_cycles, **cfg.env_options)
            self.eval_leader = make_fixed_policies(cfg.leader, self.eval_env)
            self.start = time.time()

        def _on_training_start(self) -> None:
            n = self.model.num_timesteps
            self.next_ckpt = (n // cfg.checkpoint_every + 1) * cfg.checkpoint_every
            self.next_eval = (n // cfg.eval_every + 1) * cfg.eval_every if n else 0
            best_file = out / "best.json"
            if best_file.exists():
                self.best = json.loads(best_file.read_text())["score"]

        def _on_step(self) -> bool:
            n = self.model.num_timesteps
            if n >= self.next_ckpt:
                with interrupts_deferred():
                    save_checkpoint(self.model, cfg, out)
                self.next_ckpt += cfg.checkpoint_every
            if n >= self.next_eval:
                self.evaluate()
                self.next_eval += cfg.eval_every
            return True

        def _on_rollout_end(self) -> None:
            buf = self.model.ep_info_buffer
            if not buf:
                return
            row = {"timesteps": self.model.num_timesteps, "wall_s": round(time.time() - self.start, 1),
                   "ep_return": float(np.mean([e["r"] for e in buf])),
                   "ep_length": float(np.mean([e["l"] for e in buf]))}
            _append_csv(out / "train.csv", row)

        def evaluate(self) -> None:
            policies = evaluation_policies(self.model, self.eval_env, cfg, _obs_rms(self.training_env),
                                           self.eval_leader)
            metrics = []
            for i in range(cfg.eval_episodes):
                traj = run_episode(self.eval_env, policies, seed=TRAIN_EVAL_OFFSET + cfg.seed + i)
                metrics.append(episode_metrics(traj, self.eval_env, TRAIN_EVAL_OFFSET + cfg.seed + i))
            s = summarise(metrics)
            # score: mean formation error over the episode (approach and steady state), a crash counted as 1 m
            score = float(np.mean([1.0 if m.crashed else m.mean_error for m in metrics]))
            for key in ("final_rms_cm", "reached_pct", "time_to_formation_s", "crashes", "speed_violation_pct",
                        "connected_pct"):
                value = s[key]
                if np.isfinite(value):
                    self.logger.record(f"eval/{key}", value)
            self.logger.record("eval/mean_error_cm", 100 * float(np.mean([m.mean_error for m in metrics])))
            self.logger.record("eval/episode_steps", float(np.mean([m.steps for m in metrics])))
            row = {"timesteps": self.model.num_timesteps, "wall_s": round(time.time() - self.start, 1),
                   "score_m": score, **{k: s[k] for k in ("final_rms_cm", "reached_pct", "time_to_formation_s",
                                                          "crashes", "speed_violation_pct", "connected_pct")},
                   "mean_error_cm": 100 * float(np.mean([m.mean_error for m in metrics])),
                   "episode_steps": float(np.mean([m.steps for m in metrics]))}
            _append_csv(out / "eval.csv", row)
            if self.verbose or True:
                print(f"[eval] {row['timesteps']:>9d} steps  final RMS {row['final_rms_cm']:.2f} cm  "
                      f"reached {row['reached_pct']:.0f} %  crashes {row['crashes']}  steps {row['episode_steps']:.0f}",
                      flush=True)
            if score < self.best:
                self.best = score
                with interrupts_deferred():
                    save_policy(self.model, out / "best_policy.zip", _meta(cfg, self.model.num_timesteps),
                                _obs_rms(self.training_env))
                    _write_json_atomic(out / "best.json", {"score": score, "timesteps": self.model.num_timesteps})

    return FormationCallback()


def _append_csv(path: Path, row: dict) -> None:
    new = not path.exists()
    with path.open("a", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(row))
        if new:
            writer.writeheader()
        writer.writerow(row)


def save_checkpoint(model: Any, cfg: TrainConfig, out: Path, keep: int = 5) -> Path:
    """``checkpoints/ppo_<steps>.zip`` (a self-contained policy file; PPO.load resumes from it)."""
    folder = out / "checkpoints"
    path = save_policy(model, folder / f"ppo_{model.num_timesteps:010d}.zip", _meta(cfg, model.num_timesteps),
                       _obs_rms(model.get_env()))
    old = sorted((int(m.group(1)), p) for p in folder.iterdir() if (m := CHECKPOINT_RE.search(p.name)))
    for _, p in old[:-keep]:
        p.unlink(missing_ok=True)
    return path


# ---------------------------------------------------------------------------------------------- BC warm start


def collect_demonstrations(cfg: TrainConfig, n_samples: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Follower (features, PD action, discounted training return) from PD-flown episodes with perturbed actions."""
    import formation_env

    env = formation_env.parallel_env(cfg.scenario, max_cycles=cfg.max_cycles, **cfg.env_options)
    followers = env.possible_agents[1:]
    features = FollowerFeatures(env.observation_layout(followers[0]), cfg.features)
    pd = make_fixed_policies("pd", env)
    leader = make_fixed_policies(cfg.leader, env)["leader"] if cfg.leader != "pd" else pd["leader"]
    reward = cfg.reward()
    rng = np.random.default_rng(seed)
    xs, ys, gs = [], [], []
    episode = 0
    while sum(len(x) for x in xs) < n_samples:
        obs, _ = env.reset(seed=seed + episode)
        for p in pd.values():
            p.reset()
        leader.reset() if hasattr(leader, "reset") else None
        noise = cfg.bc_noise * rng.uniform(0.0, 2.0)  # vary the perturbation per episode
        ep_x, ep_y, ep_r = [], [], []
        while env.agents:
            act = {"leader": leader(obs["leader"])}
            labels = np.stack([pd[f](obs[f]) for f in followers])
            ep_x.append(features(np.stack([obs[f] for f in followers])))
            ep_y.append(labels)
            executed = np.clip(labels + noise * rng.standard_normal(labels.shape), -1, 1).astype(np.float32)
            act.update({f: executed[j] for j, f in enumerate(followers)})
            obs, rew, term, trunc, info = env.step(act)
            terminated = bool(term["leader"])
            ep_r.append([reward(rew[f], info[f]["formation_error"], terminated) for f in followers])
        r = np.asarray(ep_r)
        g = np.zeros_like(r)
        tail = r[-1] * cfg.gamma / (1 - cfg.gamma) if not terminated else np.zeros(r.shape[1])
        for k in range(len(r) - 1, -1, -1):
            tail = r[k] + cfg.gamma * tail
            g[k] = tail
        xs.append(np.concatenate(ep_x))
        ys.append(np.concatenate(ep_y))
        gs.append(g.reshape(-1))
        episode += 1
    # rows were stacked step-major (step, follower); returns were (step, follower) too
    return np.concatenate(xs)[:n_samples], np.concatenate(ys)[:n_samples], np.concatenate(gs)[:n_samples]


def behaviour_clone(model: Any, venv: Any, cfg: TrainConfig, seed: int, log=print) -> dict:
    """Fit the actor mean to PD actions and the critic to the returns (see module docstring;
    ``baselines.ppo.fit.fit_policy``)."""
    from stable_baselines3.common.vec_env import VecNormalize

    from baselines.ppo.fit import fit_policy

    start = time.time()
    x, y, g = collect_demonstrations(cfg, cfg.bc_samples, seed)
    collect_s = time.time() - start
    if isinstance(venv, VecNormalize):
        venv.obs_rms.update(x)
        x = venv.normalize_obs(x)
    fit = fit_policy(model.policy, x, y, g, epochs=cfg.bc_epochs, batch_size=512, learning_rate=1e-3, seed=seed,
                     value_weight=0.1, log=log)
    n, total = fit["samples"], fit["action_mse"] * fit["samples"]
    return {"bc_samples": n, "bc_collect_s": collect_s, "bc_total_s": time.time() - start,
            "bc_action_mse": total / n}


def _with_init_architecture(cfg: TrainConfig, log=print) -> TrainConfig:
    """``cfg`` with the ``net_arch`` / ``activation`` of its ``init_from`` policy."""
    from dataclasses import replace

    from baselines.ppo.policy import read_meta, resolve_path

    saved = read_meta(resolve_path(cfg.init_from)).get("train_config", {})
    arch, activation = saved.get("net_arch", cfg.net_arch), saved.get("activation", cfg.activation)
    if list(arch) != list(cfg.net_arch) or activation != cfg.activation:
        log(f"init_from {cfg.init_from}: net_arch {list(arch)}, activation {activation} (from the policy)")
    return replace(cfg, net_arch=list(arch), activation=activation)


def init_from_policy(model: Any, venv: Any, cfg: TrainConfig, log=print) -> None:
    """Load the actor and critic of the saved policy ``cfg.init_from`` into ``model`` (and its observation
    normalisation into ``venv``); ``ValueError`` if the feature set, spaces or normalisation differ."""
    from stable_baselines3 import PPO

    from baselines.ppo.policy import read_meta, resolve_path

    path = resolve_path(cfg.init_from)
    meta = read_meta(path)
    if meta.get("features", "relative") != cfg.features:
        raise ValueError(f"init_from {path}: features {meta.get('features')!r}, this run {cfg.features!r}")
    if bool(meta.get("obs_norm")) != cfg.normalize_obs:
        raise ValueError(f"init_from {path}: observation normalisation {'on' if meta.get('obs_norm') else 'off'}, "
                         f"this run {'on' if cfg.normalize_obs else 'off'} (--normalize-obs)")
    source = PPO.load(path, device="cpu")
    if source.observation_space.shape != model.observation_space.shape:
        raise ValueError(f"init_from {path}: observations {source.observation_space.shape}, this run's "
                         f"{model.observation_space.shape}")
    try:
        model.policy.load_state_dict(source.policy.state_dict())
    except RuntimeError as exc:
        raise ValueError(f"init_from {path}: the policy does not fit this run's network: {exc}") from exc
    if cfg.normalize_obs:
        venv.obs_rms.mean = np.asarray(meta["obs_norm"]["mean"])
        venv.obs_rms.var = np.asarray(meta["obs_norm"]["var"])
    log(f"initialised the policy from {path}")


# ---------------------------------------------------------------------------------------------- training


def train(cfg: TrainConfig, out: str | Path, resume: bool = False, progress_bar: bool = True, verbose: int = 0,
          log=print, callbacks: list | None = None) -> Path:
    """Train (or resume) a run in ``out``; returns the path of the final ``policy.zip``.

    An interruption (Ctrl-C, SIGTERM) writes a checkpoint first (a further Ctrl-C waits until it is complete),
    then re-raises ``KeyboardInterrupt``; ``resume=True`` continues from the newest valid checkpoint.
    ``callbacks``: extra SB3 callbacks.
    """
    import torch
    from stable_baselines3 import PPO

    if cfg.timesteps < 1:  # TrainConfig checks too; a config changed after construction
        raise ValueError(f"timesteps must be >= 1, got {cfg.timesteps}")
    torch.set_num_threads(cfg.threads)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt = latest_checkpoint(out, log=log) if resume else None
    if resume and ckpt is None:
        log(f"no valid checkpoint in {out / 'checkpoints'}; starting a new run")
    if ckpt is not None:
        saved = _saved_config(out, ckpt, log)
        saved.timesteps = cfg.timesteps
        cfg = saved
    elif cfg.init_from is not None:
        cfg = _with_init_architecture(cfg, log)
    _write_json_atomic(out / "config.json", asdict(cfg))

    start_wall = time.time()
    if ckpt is not None:
        from baselines.ppo.policy import read_meta

        done = int(CHECKPOINT_RE.search(ckpt.name).group(1))
        venv, raw = _make_venv(cfg, seed=cfg.seed + done)  # fresh initial conditions after a resume
        meta = read_meta(ckpt)
        if cfg.normalize_obs and meta.get("obs_norm"):
            venv.obs_rms.mean = np.asarray(meta["obs_norm"]["mean"])
            venv.obs_rms.var = np.asarray(meta["obs_norm"]["var"])
            venv.obs_rms.count = float(meta["obs_norm"].get("count", venv.obs_rms.count))
        model = PPO.load(ckpt, env=venv, device="cpu", tensorboard_log=str(out / "tb"))
        log(f"resuming from {ckpt} ({model.num_timesteps} steps)")
        bc_stats = {}
    else:
        venv, raw = _make_venv(cfg, seed=cfg.seed)
        model = PPO("MlpPolicy", venv, n_steps=cfg.n_steps, batch_size=cfg.batch_size, n_epochs=cfg.n_epochs,
                    learning_rate=LinearLR(cfg.learning_rate, cfg.learning_rate * cfg.lr_final_fraction),
                    target_kl=cfg.target_kl, gamma=cfg.gamma, gae_lambda=cfg.gae_lambda,
                    clip_range=cfg.clip_range, ent_coef=cfg.ent_coef, vf_coef=cfg.vf_coef,
                    max_grad_norm=cfg.max_grad_norm, policy_kwargs=_policy_kwargs(cfg), seed=cfg.seed,
                    device="cpu", verbose=verbose, tensorboard_log=str(out / "tb"))
        bc_stats = behaviour_clone(model, venv, cfg, cfg.seed + TRAIN_BC_OFFSET, log=log) if cfg.bc_samples > 0 else {}
        if cfg.init_from is not None:
            init_from_policy(model, venv, cfg, log)
    callback = [_callbacks(cfg, out), *(callbacks or [])]
    remaining = cfg.timesteps - model.num_timesteps
    interrupted = False

    def _sigterm(signum, frame):  # SIGTERM -> the same path as Ctrl-C
        raise KeyboardInterrupt

    old_handler = signal.signal(signal.SIGTERM, _sigterm) if os.name == "posix" else None
    learn_start = time.time()
    try:
        if remaining > 0:
            model.learn(remaining, callback=callback, reset_num_timesteps=False, tb_log_name="PPO",
                        progress_bar=progress_bar)
    except KeyboardInterrupt:
        interrupted = True
        try:
            with interrupts_deferred(log):  # a second Ctrl-C must not cut this checkpoint short
                path = save_checkpoint(model, cfg, out)
        except KeyboardInterrupt:
            pass  # it came during the save, which completed; we are stopping anyway
        log(f"interrupted at {model.num_timesteps} steps; checkpoint {path}; continue with --resume")
    finally:
        if old_handler is not None:
            signal.signal(signal.SIGTERM, old_handler)
    learn_s = time.time() - learn_start
    share = {f"{k}_share": v / max(learn_s, 1e-9) for k, v in raw.timers.items()}
    if cfg.n_workers > 1:
        share = {k: v / cfg.n_workers for k, v in share.items()}  # workers run side by side
    profile = {"learn_wall_s": learn_s, "adapter_wall_s": raw.env_time,
               "adapter_share": raw.env_time / max(learn_s, 1e-9),
               "env_share": (raw.timers["env_step"] + raw.timers["env_reset"]) / max(learn_s, 1e-9), **share,
               "vec_steps": raw.env_steps, "timesteps": int(model.num_timesteps),
               "total_wall_s": time.time() - start_wall, **bc_stats}
    _write_json_atomic(out / "profile.json", profile)
    if interrupted:
        venv.close()
        raise KeyboardInterrupt
    with interrupts_deferred(log):
        save_checkpoint(model, cfg, out)
        final = save_policy(model, out / "policy.zip", _meta(cfg, model.num_timesteps), _obs_rms(venv))
    try:
        plot_training_curve(out)
    except Exception as exc:  # plotting is optional (matplotlib)
        log(f"training curve not plotted: {exc}")
    venv.close()
    log(f"saved {final} ({model.num_timesteps} steps, {learn_s:.0f} s learning; wall share: env "
        f"{100 * profile['env_share']:.1f} %, leader {100 * profile['leader_share']:.1f} %, features "
        f"{100 * profile['features_share']:.1f} %, whole adapter {100 * profile['adapter_share']:.1f} %)")
    return final


def _saved_config(out: Path, ckpt: Path, log) -> TrainConfig:
    """The run's ``config.json``, or (if that is missing or broken) the config saved inside the checkpoint."""
    from baselines.ppo.policy import read_meta

    try:
        return TrainConfig.from_dict(json.loads((out / "config.json").read_text()))
    except (OSError, ValueError, TypeError) as exc:
        log(f"config.json unreadable ({exc}); using the config saved in {ckpt.name}")
        return TrainConfig.from_dict(read_meta(ckpt)["train_config"])


def plot_training_curve(out: str | Path, path: str | Path | None = None, title: str | None = None) -> Path:
    """``training_curve.png``: training episode return, and evaluation formation error / reached share."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    out = Path(out)
    path = Path(path) if path is not None else out / "training_curve.png"
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    if (out / "train.csv").exists():
        tr = _read_csv(out / "train.csv")
        ax1.plot(tr["timesteps"], tr["ep_return"], lw=1)
        ax1b = ax1.twinx()
        ax1b.plot(tr["timesteps"], tr["ep_length"], color="tab:gray", lw=0.8, ls=":")
        ax1b.set_ylabel("episode length [steps] (dotted)")
    ax1.set_ylabel("training return (shaped)")
    ax1.grid(alpha=0.3)
    if (out / "eval.csv").exists():
        ev = _read_csv(out / "eval.csv")
        ax2.plot(ev["timesteps"], ev["mean_error_cm"], "o-", ms=3, label="mean formation error [cm]")
        ax2.plot(ev["timesteps"], ev["final_rms_cm"], "s-", ms=3, label="final RMS error [cm]")
        ax2.axhline(5.0, color="k", ls="--", lw=0.8, label="5 cm")
        ax2.set_yscale("log")
        ax2b = ax2.twinx()
        ax2b.plot(ev["timesteps"], ev["reached_pct"], "^:", color="tab:green", ms=3)
        ax2b.set_ylabel("reached formation [%] (green)")
        ax2b.set_ylim(-5, 105)
        ax2.legend(fontsize=8, loc="upper right")
    ax2.set_xlabel("timesteps (follower slots)")
    ax2.set_ylabel("evaluation (deterministic)")
    ax2.grid(alpha=0.3, which="both")
    fig.suptitle(title or f"PPO training: {out.name}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _read_csv(path: Path) -> dict[str, np.ndarray]:
    with path.open() as fh:
        rows = list(csv.DictReader(fh))
    out: dict[str, np.ndarray] = {}
    for key in rows[0]:
        vals = []
        for r in rows:
            try:
                vals.append(float(r[key]))
            except (TypeError, ValueError):
                vals.append(float("nan"))
        out[key] = np.asarray(vals)
    return out
