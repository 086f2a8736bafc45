"""``baselines.benchmarl.curves``: the runs of a Hydra multirun found by their overrides, and their learning curves
(no training: the folders are written here as BenchMARL and Hydra lay them out)."""

from __future__ import annotations

import csv
import os
import time

import pytest

pytest.importorskip("matplotlib")
pytest.importorskip("benchmarl")  # importing baselines.benchmarl registers the tasks in BenchMARL

from baselines.benchmarl import curves  # noqa: E402


def _job(sweep, index, algorithm, seed, save_folder, started):
    hydra = sweep / str(index) / ".hydra"
    hydra.mkdir(parents=True)
    (hydra / "overrides.yaml").write_text(f"- algorithm={algorithm}\n- task=formation/paper_2\n- seed={seed}\n"
                                          f"- experiment.save_folder={save_folder}\n")
    os.utime(hydra, (started, started))


def _experiment(root, algorithm, started, returns):
    stamp = time.strftime("%y_%m_%d-%H_%M_%S", time.localtime(started))
    folder = root / f"{algorithm}_paper_2_mlp__abcd1234_{stamp}"
    scalars = folder / folder.name / "scalars"
    scalars.mkdir(parents=True)
    (folder / "config.pkl").write_bytes(b"")
    for key, values in (("counters_total_frames", [6000 * (k + 1) for k in range(len(returns))]),
                        ("collection_reward_episode_reward_mean", returns),
                        ("collection_follower_info_formation_error", [0.3 - 0.01 * k for k in range(len(returns))])):
        (scalars / f"{key}.csv").write_text("".join(f"{k},{v}\n" for k, v in enumerate(values)))
    return folder


def test_each_job_gets_the_experiment_it_started_and_the_curves_are_written(tmp_path):
    sweep, root = tmp_path / "multirun", tmp_path / "runs"
    root.mkdir()
    t0 = time.time() - 3600
    plan = [("mappo", 0, t0, [-600.0, -590.0]), ("mappo", 1, t0 + 600, [-610.0, -580.0, -570.0]),
            ("ippo", 0, t0 + 1200, [-620.0, -615.0])]
    folders = []
    for index, (algorithm, seed, started, returns) in enumerate(plan):
        _job(sweep, index, algorithm, seed, root, started)
        folders.append(_experiment(root, algorithm, started + 1, returns))
    runs = curves.find_runs(sweep)
    assert [(r.algorithm, r.seed, r.folder) for r in runs] == [(a, s, f) for (a, s, _, _), f in zip(plan, folders)]
    out = curves.plot_curves(runs, tmp_path / "fig" / "curves.png")
    assert out.is_file() and out.stat().st_size > 0
    with out.with_suffix(".csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 2 + 3 + 2
    assert [float(r["episode_return_mean"]) for r in rows if r["seed"] == "1"] == [-610.0, -580.0, -570.0]
    assert {r["experiment"] for r in rows if r["algorithm"] == "ippo"} == {folders[2].name}


def test_a_sweep_without_jobs_or_with_a_missing_experiment_says_so(tmp_path):
    with pytest.raises(FileNotFoundError, match="no Hydra job folders"):
        curves.find_runs(tmp_path)
    root = tmp_path / "runs"
    root.mkdir()
    _job(tmp_path / "multirun", 0, "mappo", 0, root, time.time())
    with pytest.raises(FileNotFoundError, match="no BenchMARL experiment folder"):
        curves.find_runs(tmp_path / "multirun")
