"""``formation-env train --seeds``: one run per seed, the manifest, the summary over seeds, failures reported."""

from __future__ import annotations

import json
import sys

import pytest

from baselines.ppo import seeds as ts

FAKE_TRAIN = r'''
import sys, pathlib
args = sys.argv[1:]
seed, out = int(args[args.index("--seed") + 1]), pathlib.Path(args[args.index("--out") + 1])
if seed == 13:
    sys.exit(3)  # this seed's training fails
(out / "policy.zip").write_bytes(b"")
rows = ["timesteps,final_rms_cm,reached_pct,crashes,time_to_formation_s"]
rows += [f"{t},{10.0 / (1 + t) + seed},{50 + seed},0,{3.0 + seed}" for t in (0, 1, 2)]
(out / "eval.csv").write_text("\n".join(rows) + "\n")
print("args", args)
'''


def test_parse_seeds():
    assert ts.parse_seeds("0,1,2") == [0, 1, 2] and ts.parse_seeds("0-4") == [0, 1, 2, 3, 4]
    assert ts.parse_seeds("3, 5-6") == [3, 5, 6]
    for bad, match in (("", "no seed"), ("a", "not a seed"), ("1,1", "more than once"), ("4-2", "empty"),
                       ("-1", "not a seed")):
        with pytest.raises(ValueError, match=match):
            ts.parse_seeds(bad)


def test_one_process_per_seed_then_the_manifest_summary_and_failures(tmp_path):
    script = tmp_path / "fake_train.py"
    script.write_text(FAKE_TRAIN)
    logged = []
    codes = ts.train_seeds([11, 12, 13], tmp_path / "set", ["--recipe", "robust"], workers=2, log=logged.append,
                           poll_s=0.05, command=(sys.executable, str(script)))
    assert codes == {11: 0, 12: 0, 13: 3}
    manifest = json.loads((tmp_path / "set" / "seeds.json").read_text())
    assert [r["seed"] for r in manifest["runs"]] == [11, 12] and manifest["failed"] == [{"seed": 13, "exit_code": 3}]
    assert "--recipe robust" in (tmp_path / "set" / "seed-11" / "train.log").read_text().replace("', '", " ")
    assert any("seed 13: FAILED (exit code 3" in line for line in logged)
    summary = (tmp_path / "set" / "seeds_summary.md").read_text()
    assert "| 11 | 2 |" in summary and "| 12 | 2 |" in summary and "seed 13 (exit code 3)" in summary
    # across the seeds: the final RMS errors 11 + 10/3 and 12 + 10/3, mean 11.5 + 10/3, min and max
    assert f"| final_rms_cm | 2 | {11.5 + 10 / 3:.2f} [" in summary
    # the set is a controller path of evaluate: both runs, labelled by their seed
    from baselines.seeds import expand_seed_set

    assert [label for _, label in expand_seed_set(str(tmp_path / "set"))] == ["11", "12"]


def test_the_cli_passes_the_other_options_on_and_rejects_seed_with_seeds(tmp_path, monkeypatch):
    from click.testing import CliRunner

    from baselines.ppo.commands import train_command

    seen = {}
    monkeypatch.setattr(ts, "train_seeds", lambda seeds, out, args, workers, log: seen.update(
        seeds=seeds, args=args, workers=workers) or dict.fromkeys(seeds, 0))
    res = CliRunner().invoke(train_command, ["--seeds", "0-2", "--workers", "3", "--recipe", "robust",
                                             "--timesteps", "5000", "--no-normalize-obs", "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    assert seen["seeds"] == [0, 1, 2] and seen["workers"] == 3
    assert seen["args"] == ["--timesteps", "5000", "--no-normalize-obs", "--recipe", "robust"]
    bad = CliRunner().invoke(train_command, ["--seeds", "0,1", "--seed", "3", "--out", str(tmp_path)])
    assert bad.exit_code == 2 and "--seed and --seeds exclude each other" in bad.output
    bad = CliRunner().invoke(train_command, ["--workers", "2", "--out", str(tmp_path)])
    assert bad.exit_code == 2 and "--workers can only be used with --seeds" in bad.output
    monkeypatch.setattr(ts, "train_seeds", lambda seeds, out, args, workers, log: {0: 0, 1: 4})
    failed = CliRunner().invoke(train_command, ["--seeds", "0,1", "--out", str(tmp_path)])
    assert failed.exit_code == 1 and "seed(s) [1] failed" in failed.output


@pytest.mark.parametrize("recipe", ["nominal", "robust"])
def test_the_shipped_seed_sets_are_one_recipe_over_distinct_seeds(recipe):
    """baselines/ppo/shipped/seeds/<recipe>: the seed-set controller names every run, each a policy of the same
    training settings but its seed, and the seeds are distinct."""
    pytest.importorskip("stable_baselines3")
    from pathlib import Path

    import baselines
    from baselines.ppo.policy import read_meta, resolve_path
    from baselines.seeds import expand_seed_set

    folder = Path(baselines.__file__).parent / "ppo" / "shipped" / "seeds" / recipe
    runs = expand_seed_set(str(folder))
    labels = [label for _, label in runs]
    assert len(runs) >= 3 and labels == [str(s) for s in range(len(runs))]
    configs = [dict(read_meta(resolve_path(path))["train_config"]) for path, _ in runs]
    assert [c.pop("seed") for c in configs] == list(range(len(runs)))
    # seed 0 was saved by an older version: no env options written as None (not {}), and the settings added since
    # (e.g. init_from) absent, which reads as their default None
    for c in configs:
        c["env_options"] = c.get("env_options") or {}
    keys = set().union(*configs)
    assert [{k: (configs[0].get(k), c.get(k)) for k in keys if c.get(k) != configs[0].get(k)} for c in configs[1:]
            ] == [{}] * (len(runs) - 1)
    from baselines.ppo.train import RECIPES

    # and the settings are the recipe's (``train --recipe``): e.g. the robust env options, alive bonus, warm start
    assert {k: configs[0][k] for k in RECIPES[recipe]} == RECIPES[recipe]
