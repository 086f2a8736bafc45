"""Minari datasets of a demonstration folder (``baselines.imitation.demos``): the follower view and the leader view.

For each condition, two datasets under ``DIR/minari`` (a ``MINARI_DATASETS_PATH`` root):

* ``formation-env/<scenario>-<condition>/<controller>-follower-v0``: one Minari episode per follower and flown
  episode (follower 1 of seed s, follower 2 of seed s, ...), each the single-follower Gymnasium env
  ``agent_env.AgentEnv`` would give: observations (K + 1, n_F) float32, actions (K, 4), rewards, terminations,
  truncations, and infos: the env's ``NUMERIC_INFOS``, ``agent_index`` (1 .. M) and the controller's numeric
  ``last_stats`` as ``stats_<key>`` (row k + 1 holds the stats of the action of step k; row 0 is NaN);
* ``formation-env/<scenario>-<condition>/<controller>-leader-v0``: the leader, the same way.

Episode ``seed`` is the seed the formation was reset with. The dataset's ``env_spec`` is ``agent_env.AgentEnv``
with the scenario, controller, leader, env options and agent, so ``recover_environment()`` rebuilds the env, and its
metadata key ``formation_env`` holds ``demos.json`` (configuration, env options, seeds, project version).

Read one back with::

    MINARI_DATASETS_PATH=DIR/minari python -c "import minari; d = minari.load_dataset(
        'formation-env/paper-2-nominal/nmpc-follower-v0'); print(d.total_episodes)"

or ``with datasets_root(DIR): minari.load_dataset(...)`` from Python. Needs the ``demos`` extra (``minari[hdf5]``).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from baselines.imitation import demos as demos_lib
from baselines.imitation.agent_env import ENTRY_POINT, ENV_ID

VIEWS = ("follower", "leader")


def minari_missing() -> str | None:
    """Why Minari datasets cannot be written here (None when they can)."""
    try:
        import h5py  # noqa: F401
        import minari  # noqa: F401
    except ImportError as exc:
        return f"Minari is not installed ({exc.name}): pip install 'formation-env[demos]'"
    return None


def dataset_id(scenario: str, condition: str, controller: str, view: str) -> str:
    """``formation-env/<scenario>-<condition>/<controller>-<view>-v0`` (a ``name:PATH`` controller: its name)."""
    if view not in VIEWS:
        raise ValueError(f"unknown view {view!r}; valid: {list(VIEWS)}")
    name = re.sub(r"[^A-Za-z0-9_-]+", "_", controller.split(":")[0])
    return f"formation-env/{scenario}-{condition}/{name}-{view}-v0"


@contextlib.contextmanager
def datasets_root(out: str | Path) -> Iterator[Path]:
    """Point Minari's ``MINARI_DATASETS_PATH`` at ``out/minari`` for the block (restored after)."""
    root = Path(out).resolve() / "minari"
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        yield root
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


def env_spec(info: dict, condition: str, agent: str) -> Any:
    """The Gymnasium ``EnvSpec`` of ``agent_env.AgentEnv`` for one condition and agent of a demonstration folder."""
    from gymnasium.envs.registration import EnvSpec

    cfg = info["config"]
    name, _, path = cfg["controller"].partition(":")
    kwargs = {"scenario": cfg["scenario"], "agent": agent, "controller": name, "leader": cfg["leader"],
              "env_options": info["conditions"][condition], "max_cycles": cfg["max_cycles"],
              "controller_path": path or None}
    return EnvSpec(id=ENV_ID, entry_point=ENTRY_POINT, kwargs=json.loads(json.dumps(kwargs)),
                   disable_env_checker=True)


def _buffer(episode: dict[str, np.ndarray], agent: str, index: int, episode_id: int) -> Any:
    from minari.data_collector import EpisodeBuffer

    part = demos_lib.agent_steps(episode, agent)
    steps = len(part["rewards"])
    infos: dict[str, np.ndarray] = dict(part["infos"])
    infos["agent_index"] = np.full(steps + 1, index, dtype=np.int64)
    for key, values in part["stats"].items():
        if values.dtype == bool:
            infos[f"stats_{key}"] = np.concatenate([[False], values])
        elif values.dtype.kind == "f":
            infos[f"stats_{key}"] = np.concatenate([[np.nan], values])
    return EpisodeBuffer(id=episode_id, seed=int(episode["seed"]), observations=part["observations"],
                         actions=part["actions"], rewards=part["rewards"], terminations=part["terminations"],
                         truncations=part["truncations"], infos=infos)


def write_minari(out: str | Path, log=print) -> list[str]:
    """(Re)write the Minari datasets of every condition of a demonstration folder; returns their ids."""
    problem = minari_missing()
    if problem is not None:
        raise RuntimeError(problem)
    import minari

    out = Path(out)
    info = demos_lib.read_config(out)
    cfg = info["config"]
    written = []
    with datasets_root(out):
        for condition in cfg["conditions"]:
            files = demos_lib.episode_files(out, [condition])
            if not files:
                continue
            episodes = [demos_lib.load_episode(p) for p in files]
            agents = [str(a) for a in episodes[0]["agents"]]
            for view in VIEWS:
                members = agents[1:] if view == "follower" else agents[:1]
                buffers = []
                for episode in episodes:
                    for agent in members:
                        buffers.append(_buffer(episode, agent, agents.index(agent), len(buffers)))
                ident = dataset_id(cfg["scenario"], condition, cfg["controller"], view)
                if ident in minari.list_local_datasets():
                    minari.delete_dataset(ident)
                spec = env_spec(info, condition, members[0])
                with warnings.catch_warnings():  # Minari's advice on author e-mail and code permalink
                    warnings.filterwarnings("ignore", category=UserWarning, module=r"minari\.")
                    dataset = minari.create_dataset_from_buffers(
                        ident, buffers, env=spec, eval_env=spec,
                        algorithm_name=f"{cfg['controller']} (leader {cfg['leader']})", author="formation-env demos",
                        description=f"{view} view of `formation-env demos` on {cfg['scenario']} / {condition}: "
                                    f"{len(episodes)} episodes, seeds {cfg['seed']} .. "
                                    f"{cfg['seed'] + cfg['episodes'] - 1} ({len(buffers)} Minari episodes: one per "
                                    f"{view} and flight)")
                dataset.storage.update_metadata({"formation_env": json.dumps(info)})
                written.append(ident)
                log(f"minari: {ident} ({len(buffers)} episodes, {dataset.total_steps} steps)")
    return written


def load(out: str | Path, ident: str) -> Any:
    """``minari.load_dataset(ident)`` from the ``minari`` folder of a demonstration folder."""
    import minari

    with datasets_root(out):
        return minari.load_dataset(ident)
