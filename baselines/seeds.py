"""Which env seeds training uses and which evaluation uses: two ranges that never overlap, checked in code.

* **Training** (``formation-env train --seed S``, ``baselines.ppo.train``) resets its formations with env seeds
  below ``EVAL_SEED_BASE``: formation k of the training VecEnv with ``S + k`` (then each continues its own generator),
  the evaluations during training with ``10_000 + S + i``, the behaviour-cloning demonstrations with
  ``50_000 + S + i`` (``training_env_seeds``). Imitation datasets and DAgger use the training range as well.
* **Evaluation** (``formation-env evaluate`` and the suite) uses seeds from ``EVAL_SEED_BASE`` = 1,000,000 on by
  default (``--seed``; episodes ``seed .. seed + episodes - 1``). ``formation-env paper`` and the NMPC sweep fly no
  learned policy and keep their seed 0.

A learned controller whose saved training settings (``train_config`` in the policy zip) put one of its training env
seeds among the evaluation seeds is refused by ``check_disjoint`` (``ValueError`` naming both), so that no policy
is scored on an initial condition it was trained on.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

EVAL_SEED_BASE = 1_000_000
"""The first evaluation seed of ``evaluate`` and the suite (training seeds lie below it)."""
TRAIN_EVAL_OFFSET = 10_000
"""Env seeds of the evaluations during training: ``TRAIN_EVAL_OFFSET + S + i`` (``baselines.ppo.train``)."""
TRAIN_BC_OFFSET = 50_000
"""Env seeds of the behaviour-cloning demonstrations of training: ``TRAIN_BC_OFFSET + S + i``."""


def training_env_seeds(train_config: Mapping[str, Any]) -> list[range]:
    """The env seed ranges a training run with these settings (``TrainConfig`` as a dict) resets formations with:
    its VecEnv's formations, its evaluations and (an upper bound) its behaviour-cloning episodes."""
    seed = int(train_config.get("seed", 0))
    n_envs = int(train_config.get("n_envs", 1))
    eval_episodes = int(train_config.get("eval_episodes", 0))
    bc_samples = int(train_config.get("bc_samples", 0))
    ranges = [range(seed, seed + n_envs), range(TRAIN_EVAL_OFFSET + seed, TRAIN_EVAL_OFFSET + seed + eval_episodes)]
    if bc_samples > 0:  # at most one episode per sample
        ranges.append(range(TRAIN_BC_OFFSET + seed, TRAIN_BC_OFFSET + seed + bc_samples))
    return ranges


def check_disjoint(label: str, train_config: Mapping[str, Any] | None, eval_seeds: Iterable[int]) -> None:
    """``ValueError`` if an evaluation seed is one of the training env seeds of ``train_config`` (None: a
    controller that was not trained, nothing to check)."""
    if not train_config:
        return
    seeds = sorted(int(s) for s in eval_seeds)
    if not seeds:
        return
    for r in training_env_seeds(train_config):
        clash = [s for s in seeds if s in r]
        if clash:
            raise ValueError(
                f"evaluation seeds {clash[0]}..{clash[-1]} of {label} overlap its training env seeds "
                f"{r.start}..{r.stop - 1} (training seed {train_config.get('seed', 0)}); evaluate on seeds from "
                f"{EVAL_SEED_BASE} on (--seed {EVAL_SEED_BASE}), the range training never uses")


SEED_MANIFEST = "seeds.json"
"""A folder holding this file is a seed set: ``{"runs": [{"seed": S, "path": "seed-S"}, ...]}`` (paths relative to
the folder), written by ``formation-env train --seeds``."""


def expand_seed_set(path: str) -> list[tuple[Path, str]] | None:
    """The training runs of a seed-set controller path, ``[(run path, training-seed label), ...]``, or None when
    ``path`` names one policy. A seed set is a glob (``runs/nominal/*``: every matching run folder or policy zip, in
    sorted order) or a folder with a ``seeds.json`` manifest. ``FileNotFoundError`` when the set is empty."""
    import glob
    import json

    if any(ch in path for ch in "*?["):
        matches = sorted(Path(p) for p in glob.glob(path))
        runs = [p for p in matches if p.is_dir() or p.suffix == ".zip"]
        if not runs:
            raise FileNotFoundError(f"the seed set {path!r} matches no run folder or policy zip")
        return [(p, _seed_label(p)) for p in runs]
    folder = Path(path)
    manifest = folder / SEED_MANIFEST
    if not (folder.is_dir() and manifest.is_file()):
        return None
    try:
        entries = json.loads(manifest.read_text())["runs"]
        runs = [(folder / str(e["path"]), str(e["seed"])) for e in entries]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"seed manifest {manifest} is not valid ({type(exc).__name__}: {exc})") from exc
    if not runs:
        raise FileNotFoundError(f"the seed manifest {manifest} lists no runs")
    missing = [str(p) for p, _ in runs if not p.exists()]
    if missing:
        raise FileNotFoundError(f"the seed manifest {manifest} lists runs that do not exist: {missing}")
    return runs


def _seed_label(path: Path) -> str:
    """``"3"`` for ``.../seed-3`` (or ``seed_3``), else the file or folder name."""
    name = path.stem if path.suffix == ".zip" else path.name
    for prefix in ("seed-", "seed_", "seed"):
        if name.startswith(prefix) and name[len(prefix):].isdigit():
            return name[len(prefix):]
    return name
