"""``baselines.cells`` and the suite's resume: worker counts, interrupts, seed sets, training-seed checks."""

from __future__ import annotations

import json
from dataclasses import asdict

import numpy as np
import pytest

from baselines import suite as su
from baselines.cells import Cell, run_cells
from baselines.seeds import check_disjoint, expand_seed_set, training_env_seeds

TIMES = ("follower_compute_ms", "leader_compute_ms", "follower_cpu_ms", "leader_cpu_ms", "first_call_ms", "wall_s")


def _figures(metrics) -> list[dict]:
    return [{k: ("nan" if isinstance(v, float) and v != v else v) for k, v in asdict(m).items()
             if k not in TIMES and k != "compute_steps"} for m in metrics]  # NaN compared as equal to NaN


def test_the_number_of_workers_does_not_change_the_results():
    pytest.importorskip("casadi")
    # the NMPC has no batched form: its episodes are split over the workers in chunks of seeds
    cells = [Cell(("nominal", "nmpc", "nmpc"), "paper-2", {"ground": True}, (("nmpc", None, ""),), "nmpc",
                  (5, 6, 7), 15),
             Cell(("nominal", "pd", "nmpc"), "paper-2", {"ground": True}, (("pd", None, ""),), "nmpc", (5, 6, 7), 15)]
    one = run_cells(cells, workers=1)
    two = run_cells(cells, workers=2)
    for (a, _), (b, _) in zip(one, two):
        assert [m.seed for m in a] == [5, 6, 7] == [m.seed for m in b]
        assert _figures(a) == _figures(b)


def test_an_interrupted_suite_resumes_with_the_same_rows(tmp_path, monkeypatch):
    from baselines import cells

    args = dict(controllers="pd,hover", conditions="nominal,loss", episodes=2, max_cycles=30, leaders="pd",
                log=None, plots=False)
    full = su.run_suite(out=tmp_path / "full", **args)
    real, calls = cells.fly_task, []

    def interrupt_third(task):
        calls.append(task)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(task)

    monkeypatch.setattr(cells, "fly_task", interrupt_third)
    part = su.run_suite(out=tmp_path / "part", **args)
    assert part.interrupted and len(part.rows) == 2
    assert len(list((tmp_path / "part" / "cells").glob("*.pkl"))) == 2
    flown = []
    monkeypatch.setattr(cells, "fly_task", lambda task: (flown.append(task.spec.key), real(task))[1])
    resumed = su.run_suite(out=tmp_path / "part", resume=True, **args)
    assert not resumed.interrupted and len(flown) == 2  # only the two missing cells flew
    keep = [k for k in full.rows[0] if not any(t in k for t in ("compute", "cpu", "first_call"))]

    def same(r):  # NaN compared as equal to NaN
        return {k: ("nan" if isinstance(r[k], float) and r[k] != r[k] else r[k]) for k in keep}

    assert [same(r) for r in resumed.rows] == [same(r) for r in full.rows]
    # a cell file that does not load is flown again, with a warning
    victim = sorted((tmp_path / "part" / "cells").glob("*.pkl"))[0]
    victim.write_bytes(b"not a pickle")
    flown.clear()
    logged = []
    su.run_suite(out=tmp_path / "part", resume=True, **{**args, "log": logged.append})
    assert len(flown) == 1 and any("does not load" in line for line in logged)
    # without --resume the kept cells are not used
    flown.clear()
    su.run_suite(out=tmp_path / "part", **args)
    assert len(flown) == 4


def _fake_run(folder, seed):
    folder.mkdir(parents=True)
    (folder / "policy.zip").write_bytes(b"")
    return folder


def test_seed_sets_from_a_glob_and_from_a_manifest(tmp_path):
    for s in (0, 1, 2):
        _fake_run(tmp_path / "set" / f"seed-{s}", s)
    runs = expand_seed_set(str(tmp_path / "set" / "*"))
    assert [label for _, label in runs] == ["0", "1", "2"]
    (tmp_path / "set" / "seeds.json").write_text(json.dumps({"runs": [{"seed": 2, "path": "seed-2"},
                                                                      {"seed": 0, "path": "seed-0"}]}))
    runs = expand_seed_set(str(tmp_path / "set"))
    assert [(p.name, label) for p, label in runs] == [("seed-2", "2"), ("seed-0", "0")]
    assert expand_seed_set(str(tmp_path / "set" / "seed-0")) is None  # one run, not a set
    with pytest.raises(FileNotFoundError, match="matches no run"):
        expand_seed_set(str(tmp_path / "nothing" / "*"))
    (tmp_path / "set" / "seeds.json").write_text(json.dumps({"runs": [{"seed": 9, "path": "seed-9"}]}))
    with pytest.raises(FileNotFoundError, match="do not exist"):
        expand_seed_set(str(tmp_path / "set"))
    (tmp_path / "set" / "seeds.json").write_text("{")
    with pytest.raises(ValueError, match="not valid"):
        expand_seed_set(str(tmp_path / "set"))


def test_seed_set_rows_aggregate_every_run_with_the_per_seed_spread():
    from baselines.evaluate import summarise

    pytest.importorskip("stable_baselines3")
    from baselines.ppo.policy import SHIPPED_POLICY

    # the same shipped policy twice as a "seed set": two strata, each run flies every evaluation seed
    cell = Cell(("nominal", "ppo:set", "pd"), "paper-2", {}, (("ppo", str(SHIPPED_POLICY), "a"),
                                                              ("ppo", str(SHIPPED_POLICY), "b")), "pd", (3, 4), 40)
    ((metrics, _),) = run_cells([cell], workers=1)
    assert [(m.train_seed, m.seed) for m in metrics] == [("a", 3), ("a", 4), ("b", 3), ("b", 4)]
    row = summarise(metrics)
    assert row["episodes"] == 4 and row["train_seeds"] == 2
    assert row["final_rms_cm_seed_min"] == row["final_rms_cm_seed_max"] == pytest.approx(row["final_rms_cm"])


def test_evaluation_seeds_never_overlap_training_seeds():
    config = {"seed": 3, "n_envs": 2, "eval_episodes": 8, "bc_samples": 0}
    assert [(r.start, r.stop) for r in training_env_seeds(config)] == [(3, 5), (10_003, 10_011)]
    check_disjoint("ppo", config, range(1_000_000, 1_000_020))  # the default evaluation seeds
    with pytest.raises(ValueError, match="overlap its training env seeds 3..4"):
        check_disjoint("ppo", config, range(0, 20))
    with pytest.raises(ValueError, match="10003..10010"):
        check_disjoint("ppo", config, [10_005])
    check_disjoint("nmpc", None, range(0, 20))  # nothing trained, nothing to check


def test_the_evaluation_refuses_a_policy_scored_on_its_training_seeds(tmp_path):
    pytest.importorskip("stable_baselines3")
    from baselines.evaluate import evaluate

    with pytest.raises(ValueError, match="overlap its training env seeds"):
        evaluate("ppo", episodes=2, seed=0, out=None, leaders="pd", log=None)
    with pytest.raises(ValueError, match="overlap its training env seeds"):
        su.run_suite(controllers="ppo", conditions="nominal", episodes=2, seed=0, out=None, leaders="pd", log=None)
    assert np.isfinite(evaluate("ppo", episodes=1, max_cycles=20, out=None, leaders="pd", log=None
                                ).rows[0]["final_rms_cm"])  # the default seeds are fine


def test_a_local_ray_instance_flies_the_same_rows():
    pytest.importorskip("ray.util.multiprocessing")
    import ray

    cells = [Cell(("nominal", "pd", "pd"), "paper-2", {}, (("pd", None, ""),), "pd", (3, 4), 40),
             Cell(("nominal", "hover", "nmpc"), "paper-2", {}, (("hover", None, ""),), "nmpc", (3, 4), 10)]
    try:
        on_ray = run_cells(cells, workers=2, address="local")
    finally:
        ray.shutdown()
    here = run_cells(cells, workers=1)
    for (a, _), (b, _) in zip(on_ray, here):
        assert _figures(a) == _figures(b)
