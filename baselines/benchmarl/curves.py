"""Learning curves of a BenchMARL multirun over algorithms and seeds (``python -m baselines.benchmarl.curves``).

A Hydra multirun (``python -m baselines.benchmarl.run -m algorithm=mappo,ippo seed=0,1,2 ...``) writes one job
folder per run, ``<sweep dir>/<job>/.hydra/overrides.yaml`` naming its ``algorithm`` and ``seed``; BenchMARL writes
the run's experiment folder (``<algorithm>_<task>_<model>__<hash>_<yy_mm_dd-HH_MM_SS>``, with ``config.pkl``,
``checkpoints/`` and the CSV logger's ``<name>/scalars/<key>.csv``) into the job folder, or into
``experiment.save_folder`` when that is set. There, the runs being sequential, a job's experiment folder is the
first one created at or after the job started (the time in its name).

``python -m baselines.benchmarl.curves SWEEP_DIR --out docs/figures/marl_curves.png`` plots, per algorithm, the mean
episode return of the collected episodes and the followers' mean formation error (eq. 9b) against frames, every
seed as a thin line and their mean bold, and writes ``<out>.csv`` (algorithm, seed, experiment folder, frames,
return, formation error); it prints the experiment folders, the names for ``--controllers benchmarl:DIR``.
"""

from __future__ import annotations

import argparse
import csv
import datetime as dt
from dataclasses import dataclass
from pathlib import Path

import numpy as np

SCALARS = {"frames": "counters_total_frames", "return": "collection_reward_episode_reward_mean",
           "formation_error": "collection_follower_info_formation_error"}
"""The CSV logger's keys read (``scalars/<key>.csv``: rows ``iteration,value``)."""


@dataclass(frozen=True)
class Run:
    """One run of the sweep: its algorithm and seed (Hydra overrides) and BenchMARL experiment folder."""

    algorithm: str
    seed: int
    folder: Path

    def curve(self, name: str) -> np.ndarray:
        """The values of ``SCALARS[name]`` per iteration (one CSV of the run's CSV logger)."""
        files = list(self.folder.glob(f"*/scalars/{SCALARS[name]}.csv"))
        if len(files) != 1:
            raise FileNotFoundError(f"{self.folder}: expected one */scalars/{SCALARS[name]}.csv, found {len(files)} "
                                    "(was the run started with experiment.loggers=[csv]?)")
        with files[0].open() as fh:
            return np.array([float(row[1]) for row in csv.reader(fh) if row])


def _overrides(job: Path) -> dict[str, str]:
    lines = (job / ".hydra" / "overrides.yaml").read_text().splitlines()
    pairs = (line.removeprefix("- ").split("=", 1) for line in lines if "=" in line)
    return {key.strip(): value.strip() for key, value in pairs}


def _created(folder: Path) -> dt.datetime:
    """The creation time in a BenchMARL experiment folder's name (``..._yy_mm_dd-HH_MM_SS``)."""
    return dt.datetime.strptime(folder.name[-17:], "%y_%m_%d-%H_%M_%S")


def find_runs(sweep: str | Path) -> list[Run]:
    """The runs of a Hydra multirun folder (the folder holding the numbered job folders), in job order."""
    sweep = Path(sweep)
    jobs = sorted((j for j in sweep.iterdir() if (j / ".hydra" / "overrides.yaml").is_file()),
                  key=lambda j: int(j.name) if j.name.isdigit() else j.name)
    if not jobs:
        raise FileNotFoundError(f"{sweep}: no Hydra job folders (<job>/.hydra/overrides.yaml)")
    runs = []
    for job in jobs:
        o = _overrides(job)
        if "algorithm" not in o or "seed" not in o:
            raise ValueError(f"{job}: its overrides name no algorithm and seed: {o}")
        inside = [f for f in job.iterdir() if (f / "config.pkl").is_file()]
        if not inside:
            started = dt.datetime.fromtimestamp((job / ".hydra").stat().st_mtime).replace(microsecond=0)
            root = Path(o.get("experiment.save_folder", job))
            earliest = started - dt.timedelta(seconds=2)
            later = sorted((f for f in root.iterdir() if (f / "config.pkl").is_file()
                            and f.name.startswith(o["algorithm"] + "_") and _created(f) >= earliest), key=_created)
            inside = later[:1]
        if not inside:
            raise FileNotFoundError(f"{job}: no BenchMARL experiment folder found for it")
        runs.append(Run(o["algorithm"], int(o["seed"]), inside[0]))
    return runs


def _aligned(*curves: np.ndarray) -> tuple[np.ndarray, ...]:
    """The curves cut to their common length (a run still writing has one more row in some files)."""
    n = min(len(c) for c in curves)
    return tuple(c[:n] for c in curves)


def plot_curves(runs: list[Run], out: str | Path) -> Path:
    """The figure (module docstring) and its CSV beside it; returns the figure's path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    rows = []
    for i, algorithm in enumerate(sorted({r.algorithm for r in runs})):
        mine = [r for r in runs if r.algorithm == algorithm]
        color = f"C{i}"
        for ax, name in zip(axes, ("return", "formation_error")):
            curves = [_aligned(r.curve("frames"), r.curve(name)) for r in mine]
            for frames, values in curves:
                ax.plot(frames, values, color=color, alpha=0.35, lw=0.8)
            n = min(len(v) for _, v in curves)
            ax.plot(curves[0][0][:n], np.mean([v[:n] for _, v in curves], axis=0), color=color, lw=2,
                    label=f"{algorithm} ({len(mine)} seeds)")
        for r in mine:
            curves = _aligned(r.curve("frames"), r.curve("return"), r.curve("formation_error"))
            for k, (f, ret, err) in enumerate(zip(*curves)):
                rows.append({"algorithm": algorithm, "seed": r.seed, "experiment": r.folder.name, "iteration": k,
                             "frames": int(f), "episode_return_mean": ret, "follower_formation_error_m": err})
    axes[0].set(xlabel="frames", ylabel="mean episode return (team)", title="collected episodes")
    axes[1].set(xlabel="frames", ylabel="follower formation error [m]", title="eq. 9b, mean over collected steps")
    axes[0].legend()
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    with out.with_suffix(".csv").open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("sweep", type=Path, help="the Hydra multirun folder (holding the job folders 0, 1, ...)")
    parser.add_argument("--out", type=Path, required=True, help="figure path (.png); its .csv is written beside it")
    args = parser.parse_args(argv)
    runs = find_runs(args.sweep)
    for r in runs:
        print(f"{r.algorithm} seed {r.seed}: {r.folder}")
    print(plot_curves(runs, args.out))


if __name__ == "__main__":
    main()
