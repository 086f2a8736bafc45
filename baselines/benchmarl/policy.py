"""Fly a trained BenchMARL policy in ``formation-env evaluate`` (the controller ``benchmarl:DIR``).

``DIR`` is a BenchMARL experiment folder (holding ``config.pkl`` and ``checkpoints/checkpoint_<frames>.pt``, as
``Experiment`` writes them), a save folder holding exactly one such experiment, or a checkpoint file. The experiment
is restored with BenchMARL's ``Experiment.reload_from_file`` (loggers off) and each agent flies its group's policy
deterministically (the mode of the action distribution, ``ExplorationType.DETERMINISTIC``). The learned leader flies
too (the task trains both groups).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np


def checkpoint_file(path: str | Path) -> Path:
    """The checkpoint of ``path``: the file itself, or the latest ``checkpoints/checkpoint_<frames>.pt`` of the
    experiment folder (or of the only experiment in a save folder); FileNotFoundError naming what is missing."""
    p = Path(path)
    if p.is_file():
        return p
    if not p.is_dir():
        raise FileNotFoundError(f"benchmarl:{path}: no such file or folder")
    folders = [p] if (p / "config.pkl").exists() else [f for f in p.iterdir() if (f / "config.pkl").exists()]
    if len(folders) != 1:
        raise FileNotFoundError(f"benchmarl:{path}: expected one BenchMARL experiment folder (with config.pkl), "
                                f"found {len(folders)}")
    checkpoints = sorted((folders[0] / "checkpoints").glob("checkpoint_*.pt"),
                         key=lambda f: int(f.stem.split("_")[-1]))
    if not checkpoints:
        raise FileNotFoundError(f"benchmarl:{path}: no checkpoints/checkpoint_*.pt in {folders[0]} (run with "
                                "experiment.checkpoint_at_end=True)")
    return checkpoints[-1]


class GroupAgentPolicy:
    """One agent's action from its group's BenchMARL policy: the agent's observation in its row of the group's
    input (the others zero; a decentralised actor maps each row on its own)."""

    last_stats: dict = {}

    def __init__(self, module: Any, group: str, index: int, n_agents: int) -> None:
        self.module, self.group, self.index, self.n_agents = module, group, index, n_agents

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        import torch
        from tensordict import TensorDict
        from torchrl.envs.utils import ExplorationType, set_exploration_type

        rows = torch.zeros((self.n_agents, int(np.shape(obs)[-1])), dtype=torch.float32)
        rows[self.index] = torch.as_tensor(np.asarray(obs, dtype=np.float32))
        td = TensorDict({self.group: TensorDict({"observation": rows}, batch_size=[self.n_agents])}, batch_size=[])
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            out = self.module(td)
        return out.get((self.group, "action"))[self.index].numpy().astype(np.float32)

    def reset(self) -> None:
        pass


def make_benchmarl_policies(env: Any, path: str | Path) -> dict[str, GroupAgentPolicy]:
    """A policy for every agent of ``env`` (a formation ``parallel_env``) from the BenchMARL run at ``path``."""
    from benchmarl.experiment import Experiment

    import baselines.benchmarl  # noqa: F401  (registers the tasks the pickled experiment names)

    experiment = Experiment.reload_from_file(str(checkpoint_file(path)),
                                             experiment_patch={"loggers": [], "create_json": False})
    base = getattr(env, "unwrapped", env)
    groups = {"leader": ["leader"], "follower": list(base.possible_agents[1:])}
    trained = experiment.group_map
    if {g: list(a) for g, a in trained.items()} != {g: a for g, a in groups.items()}:
        raise ValueError(f"benchmarl:{path} was trained on the groups {dict(trained)}, the env has {groups}")
    policies = {}
    for group, agents in groups.items():
        module = experiment.group_policies[group]
        for i, agent in enumerate(agents):
            policies[agent] = GroupAgentPolicy(module, group, i, len(agents))
    return policies
