"""Expert demonstrations: every agent of a formation flown by a registered controller, recorded step by step.

``formation-env demos --controller nmpc --scenario paper-2 --conditions nominal,random-start,random-path
--episodes N --out DIR`` flies N episodes per condition (the conditions of ``baselines.suite``, seeds ``seed ..
seed + N - 1`` in every condition, default from ``seeds.DEMO_SEED_BASE``, always below the evaluation seeds) and
writes::

    DIR/demos.json                                 provenance: DemoConfig, each condition's env options, seeds,
                                                   formation-env version (and git commit), the command
    DIR/episodes/<condition>/seed_<seed>.npz       one multi-agent episode (the per-agent format below)
    DIR/minari/                                    Minari datasets built from the episodes (``dataset``)

Per-agent format of one episode (``numpy.load``; no pickles). K_a is agent a's number of steps, keys are
``<agent>/<field>``:

* ``<agent>/observations`` float32 (K_a + 1, n_a): row 0 after reset, row k + 1 after step k;
* ``<agent>/actions`` float32 (K_a, 4): the controller's normalised action in step k (as sent to the env);
* ``<agent>/rewards`` float64, ``<agent>/terminations``, ``<agent>/truncations`` bool (K_a,);
* ``<agent>/infos/<key>`` (K_a + 1,): the env's info keys ``agent_env.NUMERIC_INFOS`` (floats, bools,
  ``termination_reason`` as its int code, ``formation_env.TERMINATION_REASONS``), row 0 from reset;
* ``<agent>/stats/<key>`` (K_a,): the controller's ``policy.last_stats`` after step k's call (the NMPC's
  ``solve_time`` [s], ``iterations``, ``cost``, ``status`` ...): bools, float64 (NaN where a step lacks the key) or
  strings;
* ``agents`` (the agent names), ``seed``, ``condition``, ``scenario``, ``controller``, ``leader``.

An episode file is written atomically when its episode ends, so Ctrl-C keeps every finished episode; running the
same command again skips them (a run folder with another configuration is refused).
"""

from __future__ import annotations

import io
import json
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from baselines.files import write_atomic
from baselines.imitation.agent_env import NUMERIC_INFOS, numeric_info
from baselines.imitation.seeds import DEMO_SEED_BASE, check_training_seeds

FORMAT = 1
CONFIG_NAME = "demos.json"


@dataclass(frozen=True)
class DemoConfig:
    """What a demonstration run flies (saved in ``demos.json``; a resumed run must match it).

    Attributes:
        scenario: built-in scenario name.
        controller: registered controller flying the followers (``name`` or ``name:PATH``).
        leader: leading controller flying the leader (ignored by a controller that brings its own).
        conditions: names of ``baselines.suite`` robustness conditions (their env options are recorded).
        episodes: episodes per condition.
        seed: first seed; episode i of every condition has seed ``seed + i`` (below ``TRAINING_SEED_LIMIT``).
        max_cycles: episode length in steps (None: the scenario's, 800 for paper-2 = 40 s).
    """

    scenario: str = "paper-2"
    controller: str = "nmpc"
    leader: str = "nmpc"
    conditions: tuple[str, ...] = ("nominal",)
    episodes: int = 10
    seed: int = DEMO_SEED_BASE
    max_cycles: int | None = None

    def __post_init__(self) -> None:
        if isinstance(self.episodes, bool) or not isinstance(self.episodes, int) or self.episodes < 1:
            raise ValueError(f"DemoConfig.episodes must be an integer >= 1, got {self.episodes!r}")
        if self.max_cycles is not None and (isinstance(self.max_cycles, bool) or not isinstance(self.max_cycles, int)
                                            or self.max_cycles < 1):
            raise ValueError(f"DemoConfig.max_cycles must be None or an integer >= 1, got {self.max_cycles!r}")
        check_training_seeds(self.seed, self.episodes, "DemoConfig.seed")
        object.__setattr__(self, "conditions", tuple(self.conditions))

    @property
    def controller_name(self) -> tuple[str, str | None]:
        """``(name, path)`` of ``controller`` (``"ppo:run/x.zip"`` -> ``("ppo", "run/x.zip")``)."""
        name, _, path = self.controller.partition(":")
        return name, (path or None)

    def seeds(self) -> list[int]:
        return [self.seed + i for i in range(self.episodes)]


def project_version() -> dict[str, str]:
    """The installed ``formation-env`` version and (where this is a git checkout) the commit of its source."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        info = {"formation_env": version("formation-env")}
    except PackageNotFoundError:
        info = {"formation_env": "unknown"}
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent,
                                capture_output=True, text=True, timeout=10, check=False).stdout.strip()
        if commit:
            info["git_commit"] = commit
    except (OSError, subprocess.SubprocessError):
        pass
    return info


def conditions_of(cfg: DemoConfig) -> list[Any]:
    """The ``baselines.suite.Condition`` objects of ``cfg.conditions`` (``ValueError`` naming unknown ones)."""
    from baselines.suite import select_conditions

    return select_conditions(list(cfg.conditions))


def make_env(cfg: DemoConfig, condition: Any) -> Any:
    """The parallel env of one condition."""
    import formation_env

    return formation_env.parallel_env(cfg.scenario, max_cycles=cfg.max_cycles, **condition.env_options)


def make_controller(cfg: DemoConfig, env: Any) -> dict[str, Any]:
    """Every agent's policy: ``cfg.controller`` for the followers, ``cfg.leader`` for the leader."""
    from baselines import controllers

    name, path = cfg.controller_name
    return controllers.make_policies(name, env, path, leader=cfg.leader)


def _column(values: list[Any]) -> np.ndarray:
    """One stats key over the steps: bool, float64 (None -> NaN) or str (None -> "")."""
    present = [v for v in values if v is not None]
    if present and all(isinstance(v, (bool, np.bool_)) for v in present) and len(present) == len(values):
        return np.asarray(values, dtype=bool)
    if all(isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))
           for v in present):
        return np.asarray([np.nan if v is None else float(v) for v in values], dtype=np.float64)
    return np.asarray(["" if v is None else str(v) for v in values], dtype=str)


def record_episode(env: Any, policies: dict[str, Any], seed: int,
                   progress: Callable[[int], None] | None = None) -> dict[str, np.ndarray]:
    """Fly one episode (every agent from its own observation) and return it in the per-agent format."""
    agents = list(env.possible_agents)
    for policy in policies.values():
        if hasattr(policy, "reset"):
            policy.reset()
    obs, infos = env.reset(seed=seed)
    rec = {a: {"obs": [np.asarray(obs[a], np.float32)], "act": [], "rew": [], "term": [], "trunc": [],
               "info": [numeric_info(infos[a])], "stats": []} for a in agents}
    while env.agents:
        acting = list(env.agents)
        actions = {}
        stats = {}
        for a in acting:
            actions[a] = np.asarray(policies[a](obs[a]), dtype=np.float32)
            stats[a] = dict(getattr(policies[a], "last_stats", {}) or {})
        obs, rewards, terms, truncs, infos = env.step(actions)
        for a in acting:
            r = rec[a]
            r["act"].append(actions[a])
            r["stats"].append(stats[a])
            r["obs"].append(np.asarray(obs[a], np.float32))
            r["rew"].append(float(rewards[a]))
            r["term"].append(bool(terms[a]))
            r["trunc"].append(bool(truncs[a]))
            r["info"].append(numeric_info(infos[a]))
        if progress is not None:
            progress(1)
    out: dict[str, np.ndarray] = {"agents": np.asarray(agents, dtype=str), "seed": np.int64(seed)}
    for a, r in rec.items():
        out[f"{a}/observations"] = np.stack(r["obs"])
        out[f"{a}/actions"] = np.stack(r["act"]).reshape(-1, 4).astype(np.float32)
        out[f"{a}/rewards"] = np.asarray(r["rew"], dtype=np.float64)
        out[f"{a}/terminations"] = np.asarray(r["term"], dtype=bool)
        out[f"{a}/truncations"] = np.asarray(r["trunc"], dtype=bool)
        for key in NUMERIC_INFOS:
            out[f"{a}/infos/{key}"] = np.asarray([row[key] for row in r["info"]])
        keys = sorted({k for s in r["stats"] for k in s})
        for key in keys:
            out[f"{a}/stats/{key}"] = _column([s.get(key) for s in r["stats"]])
    return out


def episode_path(out: Path, condition: str, seed: int) -> Path:
    return Path(out) / "episodes" / condition / f"seed_{seed}.npz"


def save_episode(path: Path, episode: dict[str, np.ndarray]) -> Path:
    """The episode as an ``.npz``, written atomically (a temporary file renamed into place)."""
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **episode)
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_atomic(path, buffer.getvalue())


def load_episode(path: str | Path) -> dict[str, np.ndarray]:
    """One episode file back as ``{key: array}`` (no pickles)."""
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


def agent_steps(episode: dict[str, np.ndarray], agent: str) -> dict[str, Any]:
    """One agent's part of an episode: ``observations``, ``actions``, ``rewards``, ``terminations``,
    ``truncations``, ``infos`` (dict) and ``stats`` (dict)."""
    prefix = f"{agent}/"
    if prefix + "observations" not in episode:
        raise ValueError(f"no agent {agent!r} in the episode; agents: {list(episode['agents'])}")
    part: dict[str, Any] = {"infos": {}, "stats": {}}
    for key, value in episode.items():
        if not key.startswith(prefix):
            continue
        name = key[len(prefix):]
        if name.startswith("infos/"):
            part["infos"][name[6:]] = value
        elif name.startswith("stats/"):
            part["stats"][name[6:]] = value
        else:
            part[name] = value
    return part


def read_config(out: str | Path) -> dict:
    """``demos.json`` of a run folder."""
    path = Path(out) / CONFIG_NAME
    if not path.exists():
        raise FileNotFoundError(f"no {CONFIG_NAME} in {out} (not a demonstration folder of `formation-env demos`)")
    return json.loads(path.read_text())


def episode_files(out: str | Path, conditions: Sequence[str] | None = None) -> list[Path]:
    """The episode files of a run folder (of the named conditions; all by default), in condition and seed order."""
    info = read_config(out)
    names = list(info["config"]["conditions"]) if conditions is None else list(conditions)
    unknown = sorted(set(names) - set(info["config"]["conditions"]))
    if unknown:
        raise ValueError(f"condition(s) {unknown} not in {out}; it has {info['config']['conditions']}")
    return [p for c in names for s in info["seeds"] if (p := episode_path(Path(out), c, s)).exists()]


def follower_samples(out: str | Path, features: Callable[[np.ndarray], np.ndarray],
                     conditions: Sequence[str] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(features(observation), action)`` of every follower step of a demonstration folder: the observation before
    each action and the action the controller sent (behaviour cloning's data)."""
    xs, ys = [], []
    for path in episode_files(out, conditions):
        episode = load_episode(path)
        for agent in [str(a) for a in episode["agents"]][1:]:
            part = agent_steps(episode, agent)
            xs.append(features(part["observations"][:-1]))
            ys.append(part["actions"])
    if not xs:
        raise ValueError(f"no episodes in {out}" + (f" for the conditions {list(conditions)}" if conditions else ""))
    return np.concatenate(xs), np.concatenate(ys)


@dataclass
class DemoResult:
    """What a run wrote: ``episodes`` finished (``new`` of them in this run), ``interrupted``, the folder."""

    out: Path
    episodes: int
    new: int
    interrupted: bool
    seconds: float


def _provenance(cfg: DemoConfig, conditions: list[Any], command: str | None) -> dict:
    return {"format": FORMAT, "config": asdict(cfg),
            "conditions": {c.name: c.env_options for c in conditions}, "seeds": cfg.seeds(),
            "version": project_version(), "command": command}


def record_demos(cfg: DemoConfig, out: str | Path, progress: bool = True, log: Callable[[str], None] = print,
                 command: str | None = None) -> DemoResult:
    """Fly and save every episode of ``cfg`` not in ``out`` yet (see the module docstring).

    Ctrl-C (``KeyboardInterrupt``) stops after keeping every finished episode: the result says ``interrupted``.
    Raises ``ValueError`` if ``out`` holds a run of another configuration.
    """
    out = Path(out)
    conditions = conditions_of(cfg)
    provenance = _provenance(cfg, conditions, command)
    config_path = out / CONFIG_NAME
    if config_path.exists():
        saved = json.loads(config_path.read_text())
        if saved.get("config") != json.loads(json.dumps(provenance["config"])):
            raise ValueError(f"{out} holds demonstrations of another configuration ({saved.get('config')}); "
                             f"use another --out or the same options")
        provenance["command"] = saved.get("command") or command
    out.mkdir(parents=True, exist_ok=True)
    write_atomic(config_path, json.dumps(provenance, indent=1).encode())
    todo = [(c, s) for c in conditions for s in cfg.seeds() if not episode_path(out, c.name, s).exists()]
    total = len(conditions) * cfg.episodes
    log(f"demos: {total - len(todo)} of {total} episodes present in {out}, {len(todo)} to fly")
    start = time.time()
    new = 0
    interrupted = False
    bar = None
    if progress and todo:
        from tqdm import tqdm

        bar = tqdm(total=len(todo), desc=f"{cfg.controller} demos", unit="episode", file=sys.stderr)
    envs: dict[str, tuple[Any, dict]] = {}
    try:
        for condition, seed in todo:
            if condition.name not in envs:
                env = make_env(cfg, condition)
                envs[condition.name] = (env, make_controller(cfg, env))
            env, policies = envs[condition.name]
            episode = record_episode(env, policies, seed)
            episode.update(condition=np.asarray(condition.name), scenario=np.asarray(cfg.scenario),
                           controller=np.asarray(cfg.controller), leader=np.asarray(cfg.leader))
            save_episode(episode_path(out, condition.name, seed), episode)
            new += 1
            if bar is not None:
                bar.update(1)
    except KeyboardInterrupt:
        interrupted = True
        log(f"interrupted: {new} new episode(s) kept in {out}; run the same command again to continue")
    finally:
        if bar is not None:
            bar.close()
        for env, _ in envs.values():
            env.close()
    return DemoResult(out, total - len(todo) + new, new, interrupted, time.time() - start)
