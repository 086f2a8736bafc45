"""Train one PPO follower policy per training seed, and summarise the runs over seeds.

``formation-env train --seeds 0,1,2,3,4 [--recipe robust] [--workers N] --out DIR`` runs ``formation-env train
--seed S --out DIR/seed-S`` (every other option as given) once per seed, one process per seed, at most ``--workers``
at once (default: the number of cores), each logging to ``DIR/seed-S/train.log``. When they are done it writes:

* ``DIR/seeds.json``: the manifest of the runs that produced a ``policy.zip`` (``{"runs": [{"seed", "path"}]}``),
  and the runs that failed with their exit code. ``ppo:DIR`` is then a seed-set controller for ``formation-env
  evaluate`` and the suite (``baselines.seeds.expand_seed_set``);
* ``DIR/seeds_summary.md`` / ``.csv``: each seed's last in-training evaluation (its ``eval.csv``: final RMS error,
  episodes reaching the formation, crashes) and, across the seeds, the mean with a bootstrap interval over seeds and
  the min / max;
* ``DIR/seeds_curves.png``: the in-training evaluation against timesteps, the mean over seeds and its min-max band.

A seed that fails to learn is a result: it stays in the manifest and in the summary. A seed whose process failed
(non-zero exit) is reported, and the command exits non-zero. ``--resume`` resumes every seed's run.
"""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from baselines.seeds import SEED_MANIFEST

SUMMARY_FIGURES = ("final_rms_cm", "reached_pct", "crashes", "time_to_formation_s")


def parse_seeds(text: str) -> list[int]:
    """``"0,1,2"`` or ``"0-4"`` -> ``[0, 1, 2, 3, 4]``; ``ValueError`` naming a bad, negative or repeated seed."""
    seeds: list[int] = []
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        first, dash, last = part.partition("-")
        try:
            values = list(range(int(first), int(last) + 1)) if dash else [int(part)]
        except ValueError:
            raise ValueError(f"--seeds: {part!r} is not a seed or a range like 0-4") from None
        if dash and int(last) < int(first):
            raise ValueError(f"--seeds: the range {part!r} is empty")
        seeds += values
    if not seeds:
        raise ValueError("--seeds: no seed given")
    if any(s < 0 for s in seeds):
        raise ValueError(f"--seeds: seeds must be >= 0, got {[s for s in seeds if s < 0]}")
    repeated = sorted({s for s in seeds if seeds.count(s) > 1})
    if repeated:
        raise ValueError(f"--seeds: seed(s) {repeated} named more than once")
    return seeds


def run_dir(out: Path, seed: int) -> Path:
    """The run folder of one seed."""
    return out / f"seed-{seed}"


TRAIN_COMMAND = (sys.executable, "-m", "baselines.cli", "train")


def train_seeds(seeds: Sequence[int], out: str | Path, train_args: Sequence[str], workers: int,
                log: Callable[[str], None] = print, poll_s: float = 2.0,
                command: Sequence[str] = TRAIN_COMMAND) -> dict[int, int]:
    """Run ``formation-env train TRAIN_ARGS --seed S --out OUT/seed-S`` per seed, ``workers`` at a time; write the
    manifest, the summary and the curves; returns ``{seed: exit code}``.

    ``train_args`` are the command's other options (no ``--seed``, ``--seeds``, ``--out`` or ``--workers``);
    ``command`` the training command they follow (``formation-env train`` in this Python)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    pending, running, codes = list(seeds), {}, {}
    try:
        while pending or running:
            while pending and len(running) < workers:
                seed = pending.pop(0)
                folder = run_dir(out, seed)
                folder.mkdir(parents=True, exist_ok=True)
                argv = [*command, *train_args, "--seed", str(seed), "--out", str(folder), "--no-progress"]
                handle = (folder / "train.log").open("a")
                running[seed] = (subprocess.Popen(argv, stdout=handle, stderr=subprocess.STDOUT), handle)
                log(f"seed {seed}: started ({folder}, log {folder / 'train.log'})")
            for seed, (process, handle) in list(running.items()):
                if process.poll() is not None:
                    handle.close()
                    codes[seed] = process.returncode
                    del running[seed]
                    log(f"seed {seed}: " + ("done" if process.returncode == 0 else
                                            f"FAILED (exit code {process.returncode}; see its train.log)"))
            time.sleep(poll_s if running else 0)
    except KeyboardInterrupt:  # the runs checkpoint on SIGINT themselves; wait for them, then report
        for seed, (process, handle) in running.items():
            process.wait()
            handle.close()
            codes[seed] = process.returncode
        raise
    finally:
        if codes:
            write_seed_set(out, seeds, codes)
    return codes


def write_seed_set(out: Path, seeds: Sequence[int], codes: dict[int, int] | None = None) -> dict[str, Path]:
    """The manifest, summary and curves of the runs of ``seeds`` in ``out`` (also for runs made one by one)."""
    codes = codes or {}
    runs = [{"seed": s, "path": run_dir(out, s).name} for s in seeds if (run_dir(out, s) / "policy.zip").exists()]
    failed = [{"seed": s, "exit_code": codes.get(s)} for s in seeds if not (run_dir(out, s) / "policy.zip").exists()]
    manifest = out / SEED_MANIFEST
    manifest.write_text(json.dumps({"runs": runs, "failed": failed}, indent=1) + "\n")
    files = {"manifest": manifest}
    evals = {s: read_eval(run_dir(out, s) / "eval.csv") for s in seeds}
    evals = {s: e for s, e in evals.items() if e}
    if evals:
        files.update(write_summary(out, evals, failed))
    return files


def read_eval(path: Path) -> list[dict[str, float]]:
    """The rows of a run's ``eval.csv`` as floats (``[]`` when it is missing)."""
    if not path.exists():
        return []
    with path.open() as fh:
        rows = list(csv.DictReader(fh))
    return [{k: float(v) if v not in ("", None) else math.nan for k, v in row.items()} for row in rows]


def write_summary(out: Path, evals: dict[int, list[dict[str, float]]], failed: list[dict]) -> dict[str, Path]:
    """``seeds_summary.md`` / ``.csv`` and ``seeds_curves.png`` (module docstring)."""
    from baselines.intervals import format_interval, stratified_bootstrap

    last = {s: rows[-1] for s, rows in evals.items()}
    per_seed = [{"seed": s, "timesteps": int(r["timesteps"]), **{k: r.get(k, math.nan) for k in SUMMARY_FIGURES}}
                for s, r in last.items()]
    summary = []
    for key in SUMMARY_FIGURES:
        values = [r[key] for r in per_seed if math.isfinite(r[key])]
        est, lo, hi = stratified_bootstrap([values]) if values else (math.nan,) * 3
        summary.append({"figure": key, "seeds": len(values), "mean": est, "mean_lo": lo, "mean_hi": hi,
                        "min": min(values) if values else math.nan, "max": max(values) if values else math.nan})
    from baselines.evaluate import write_csv

    files = {"summary_csv": write_csv(out / "seeds_summary.csv", per_seed + [{"seed": "over seeds", **{
        s["figure"] + "_" + k: s[k] for s in summary for k in ("mean", "mean_lo", "mean_hi", "min", "max")}}])}
    lines = [f"# Training over {len(per_seed)} seeds: {out}", "",
             "The last in-training evaluation of each seed (`eval.csv`: its episodes use env seeds 10000 + S + i, "
             "8 by default; the suite and `formation-env evaluate` measure the policies properly).", "",
             "| seed | timesteps | " + " | ".join(SUMMARY_FIGURES) + " |", "|---" * (len(SUMMARY_FIGURES) + 2) + "|"]
    for r in per_seed:
        lines.append(f"| {r['seed']} | {r['timesteps']} | " + " | ".join(f"{r[k]:.2f}" for k in SUMMARY_FIGURES) + " |")
    lines += ["", "| figure | seeds | mean [95 % bootstrap over seeds] | min | max |", "|---|---|---|---|---|"]
    for s in summary:
        lines.append(f"| {s['figure']} | {s['seeds']} | {format_interval(s['mean'], s['mean_lo'], s['mean_hi'])} | "
                     f"{s['min']:.2f} | {s['max']:.2f} |")
    if failed:
        lines += ["", "Runs without a policy.zip (failed or not finished): " +
                  ", ".join(f"seed {f['seed']} (exit code {f['exit_code']})" for f in failed)]
    files["summary_md"] = out / "seeds_summary.md"
    files["summary_md"].write_text("\n".join(lines) + "\n")
    try:
        files["curves_png"] = plot_curves(evals, out / "seeds_curves.png", title=str(out))
    except ImportError:
        pass
    return files


def plot_curves(evals: dict[int, list[dict[str, float]]], path: Path, title: str = "") -> Path:
    """In-training evaluation against timesteps: each seed thin, the mean over seeds and the min-max band."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    for ax, key, label in ((axes[0], "final_rms_cm", "final RMS error [cm] (log)"),
                           (axes[1], "reached_pct", "episodes reaching the formation [%]")):
        n = min(len(rows) for rows in evals.values())
        steps = np.array([r["timesteps"] for r in next(iter(evals.values()))[:n]])
        values = np.array([[r.get(key, math.nan) for r in rows[:n]] for rows in evals.values()])
        for seed, row in zip(evals, values):
            ax.plot(steps, row, lw=0.7, alpha=0.6, label=f"seed {seed}")
        with np.errstate(all="ignore"):
            ax.plot(steps, np.nanmean(values, axis=0), color="k", lw=2, label="mean over seeds")
            ax.fill_between(steps, np.nanmin(values, axis=0), np.nanmax(values, axis=0), color="k", alpha=0.12,
                            label="min-max over seeds")
        if key == "final_rms_cm":
            ax.set_yscale("log")
        ax.set_xlabel("timesteps")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=7)
    fig.suptitle(f"In-training evaluation over {len(evals)} seeds {title}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
