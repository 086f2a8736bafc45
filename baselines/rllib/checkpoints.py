"""Run folders of ``formation-env rllib train``: settings, checkpoints and their validity.

Layout of ``--out DIR``::

    DIR/rllib_config.json               the settings (RLlibTrainConfig), checked on --resume
    DIR/metrics.csv                     one row per training iteration
    DIR/checkpoints/iter_000010/        RLlib's Algorithm.save_to_path, plus formation_checkpoint.json
    DIR/checkpoints/iter_000010/learner_group/learner/rl_module/{leader,follower}   the modules

A checkpoint is written to ``iter_N.partial`` and renamed when complete, with ``formation_checkpoint.json`` (the
iteration, the agent steps, the settings) written last inside it, so an interrupted save never looks complete.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

from baselines.files import write_atomic
from baselines.rllib.config import CONFIG_FILE, RLlibTrainConfig

MARKER = "formation_checkpoint.json"
CHECKPOINT_DIR = "checkpoints"
MODULE_DIR = Path("learner_group") / "learner" / "rl_module"


class CheckpointError(RuntimeError):
    """A run folder or checkpoint that cannot be used, with the reason."""


def checkpoint_problem(path: Path) -> str | None:
    """Why ``path`` is not a complete checkpoint (None if it looks complete)."""
    if not path.is_dir():
        return "not a folder"
    marker = path / MARKER
    if not marker.is_file():
        return f"{MARKER} missing (an interrupted or foreign save)"
    try:
        meta = json.loads(marker.read_text())
        RLlibTrainConfig.from_dict(meta["config"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        return f"{MARKER} unreadable ({exc})"
    for module in meta.get("modules", []):
        if not (path / MODULE_DIR / module).is_dir():
            return f"module {module!r} missing under {MODULE_DIR}"
    return None


def read_marker(path: Path) -> dict[str, Any]:
    """The ``formation_checkpoint.json`` of a checkpoint (raises ``CheckpointError`` naming the problem)."""
    problem = checkpoint_problem(path)
    if problem:
        raise CheckpointError(f"{path} is not a usable checkpoint: {problem}")
    return json.loads((path / MARKER).read_text())


def checkpoints(run: Path) -> list[Path]:
    """Checkpoint folders of a run, newest (highest iteration) first, complete or not (no ``.partial``)."""
    folder = run / CHECKPOINT_DIR
    if not folder.is_dir():
        return []
    found = [p for p in folder.iterdir() if p.is_dir() and p.name.startswith("iter_") and "." not in p.name]
    return sorted(found, key=lambda p: p.name, reverse=True)


def newest_valid(run: Path) -> tuple[Path | None, list[tuple[Path, str]]]:
    """The newest complete checkpoint of ``run`` and the (path, problem) of newer broken ones it skipped."""
    skipped = []
    for path in checkpoints(run):
        problem = checkpoint_problem(path)
        if problem is None:
            return path, skipped
        skipped.append((path, problem))
    return None, skipped


def resolve_checkpoint(path: str | Path) -> Path:
    """A checkpoint folder from a checkpoint folder or a run folder (its newest complete checkpoint)."""
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"{path} does not exist")
    if (path / MARKER).exists():
        read_marker(path)
        return path
    if (path / CHECKPOINT_DIR).is_dir():
        best, skipped = newest_valid(path)
        if best is None:
            reasons = "; ".join(f"{p.name}: {why}" for p, why in skipped) or "no checkpoints"
            raise CheckpointError(f"run folder {path} has no complete checkpoint ({reasons})")
        return best
    raise CheckpointError(f"{path} is neither an RLlib checkpoint (no {MARKER}) nor a run folder (no "
                          f"{CHECKPOINT_DIR}/)")


def save_checkpoint(algo: Any, run: Path, iteration: int, meta: dict[str, Any]) -> Path:
    """``algo.save_to_path`` into ``run/checkpoints/iter_N`` atomically (module docstring)."""
    folder = run / CHECKPOINT_DIR
    folder.mkdir(parents=True, exist_ok=True)
    final = folder / f"iter_{iteration:06d}"
    partial = folder / f"iter_{iteration:06d}.partial"
    shutil.rmtree(partial, ignore_errors=True)
    algo.save_to_path(str(partial.resolve()))
    write_atomic(partial / MARKER, json.dumps(meta, indent=1).encode())
    if final.exists():
        shutil.rmtree(final)
    os.replace(partial, final)
    return final


def prune(run: Path, keep: int) -> None:
    """Keep the ``keep`` newest complete checkpoints of ``run``."""
    complete = [p for p in checkpoints(run) if checkpoint_problem(p) is None]
    for path in complete[keep:]:
        shutil.rmtree(path, ignore_errors=True)


def load_run_config(run: Path) -> RLlibTrainConfig:
    """The settings saved in ``run/rllib_config.json`` (``CheckpointError`` if unreadable)."""
    path = run / CONFIG_FILE
    try:
        return RLlibTrainConfig.from_dict(json.loads(path.read_text()))
    except FileNotFoundError:
        raise CheckpointError(f"{path} missing: {run} is not an RLlib run folder") from None
    except (OSError, ValueError, TypeError) as exc:
        raise CheckpointError(f"{path} is unreadable: {exc}") from exc
