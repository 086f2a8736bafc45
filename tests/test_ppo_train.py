"""A tiny PPO training run: saves, loads, resumes, survives an interruption; the saved-policy format; the CLI."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import formation_env  # noqa: E402
from baselines.controllers import leader_factory  # noqa: E402
from baselines.ppo.policy import make_ppo_policies, read_meta  # noqa: E402
from baselines.ppo.train import TrainConfig, latest_checkpoint, train  # noqa: E402

hover_leader = leader_factory("hover")


def tiny_config(**kw) -> TrainConfig:
    base = dict(timesteps=2048, n_envs=1, n_steps=256, batch_size=256, n_epochs=2, max_cycles=60,
                checkpoint_every=1024, eval_every=1024, eval_episodes=1)
    base.update(kw)
    return TrainConfig(**base)


def _fly(policies, steps=20):
    env = formation_env.parallel_env("paper-2", max_cycles=steps)
    obs, _ = env.reset(seed=0)
    while env.agents:
        obs, *_ = env.step({a: policies[a](obs[a]) for a in env.agents})
    return env


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    path = train(tiny_config(), out, progress_bar=False, log=lambda *_: None)
    return out, path


def test_tiny_run_saves_its_files(tiny_run):
    out, path = tiny_run
    assert path == out / "policy.zip" and path.exists()
    for name in ("config.json", "eval.csv", "train.csv", "profile.json", "best_policy.zip", "training_curve.png"):
        assert (out / name).exists(), name
    assert any((out / "tb").rglob("events.out.tfevents*"))
    ckpt = latest_checkpoint(out)
    assert ckpt is not None and ckpt.name == "ppo_0000002048.zip"
    meta = read_meta(path)
    assert meta["features"] == "relative" and meta["timesteps"] == 2048 and meta["scenario"] == "paper-2"
    profile = json.loads((out / "profile.json").read_text())
    assert 0 < profile["env_share"] < 1


def test_saved_policy_loads_with_sb3_and_numpy_actor_matches_predict(tiny_run):
    from stable_baselines3 import PPO

    out, path = tiny_run
    model = PPO.load(path, device="cpu")  # the extra metadata member does not bother SB3
    env = formation_env.parallel_env("paper-2")
    policies = make_ppo_policies(env, path, leader=hover_leader)
    assert set(policies) == set(env.possible_agents)
    obs, _ = env.reset(seed=2)
    feats = policies["follower_1"].features(obs["follower_1"])
    expected, _ = model.predict(feats, deterministic=True)
    np.testing.assert_allclose(policies["follower_1"](obs["follower_1"]), np.clip(expected, -1, 1), atol=1e-5)
    assert policies["follower_1"].last_stats["solve_time"] > 0
    _fly(policies)
    # a run folder resolves to its policy.zip
    assert make_ppo_policies(env, out, leader=hover_leader)["follower_2"].features.size == feats.size


def test_resume_continues_from_the_latest_checkpoint(tiny_run, tmp_path):
    import shutil

    out, _ = tiny_run
    run = tmp_path / "resumed"
    shutil.copytree(out, run)
    train(tiny_config(timesteps=3072), run, resume=True, progress_bar=False, log=lambda *_: None)
    assert latest_checkpoint(run).name == "ppo_0000003072.zip"
    assert read_meta(run / "policy.zip")["timesteps"] == 3072
    rows = (run / "train.csv").read_text().strip().splitlines()
    assert int(rows[-1].split(",")[0]) == 3072


def test_interrupted_run_leaves_a_resumable_checkpoint(tmp_path):
    from stable_baselines3.common.callbacks import BaseCallback

    class Interrupt(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps >= 700:
                raise KeyboardInterrupt
            return True

    run = tmp_path / "interrupted"
    with pytest.raises(KeyboardInterrupt):
        train(tiny_config(checkpoint_every=10_000, eval_every=10_000), run, progress_bar=False,
              log=lambda *_: None, callbacks=[Interrupt()])
    ckpt = latest_checkpoint(run)
    assert ckpt is not None and 700 <= int(ckpt.stem.split("_")[1]) < 2048
    assert not (run / "policy.zip").exists()
    path = train(tiny_config(timesteps=1024, checkpoint_every=10_000, eval_every=10_000), run, resume=True,
                 progress_bar=False, log=lambda *_: None)
    assert read_meta(path)["timesteps"] >= 1024  # SB3 finishes its rollout


def test_behaviour_cloning_warm_start_and_vecnormalize(tmp_path):
    cfg = tiny_config(timesteps=512, bc_samples=600, bc_epochs=2, normalize_obs=True, eval_every=10_000)
    path = train(cfg, tmp_path / "bc", progress_bar=False, log=lambda *_: None)
    meta = read_meta(path)
    assert len(meta["obs_norm"]["mean"]) == 27
    profile = json.loads((tmp_path / "bc" / "profile.json").read_text())
    assert profile["bc_samples"] == 600
    _fly(make_ppo_policies(formation_env.parallel_env("paper-2"), path))


def test_train_command_cli(tmp_path):
    from click.testing import CliRunner

    from baselines.ppo.commands import evaluate_command, train_command

    runner = CliRunner()
    out = tmp_path / "cli"
    res = runner.invoke(train_command, ["--timesteps", "2048", "--n-envs", "1", "--max-cycles", "50", "--out",
                                        str(out), "--no-progress", "--eval-every", "100000"])
    assert res.exit_code == 0, res.output
    assert (out / "policy.zip").exists()
    res = runner.invoke(train_command, ["--timesteps", "4096", "--n-envs", "1", "--out", str(out), "--resume",
                                        "--no-progress", "--eval-every", "100000"])
    assert res.exit_code == 0, res.output
    assert "resuming from" in res.output and read_meta(out / "policy.zip")["timesteps"] == 4096
    assert runner.invoke(evaluate_command, ["--help"]).exit_code == 0


# ---------------------------------------------------------------- nothing lost on an interrupt


class _SaveInterrupted:
    """A model whose ``save`` writes the first bytes of a zip, then is interrupted (Ctrl-C mid-write)."""

    num_timesteps = 4096

    def save(self, target):
        data = b"PK\x03\x04" + b"\0" * 18  # 22 bytes, as the issue found
        if isinstance(target, (str, bytes)) or hasattr(target, "write_bytes"):
            from pathlib import Path

            Path(target).write_bytes(data)
        else:
            target.write(data)
        raise KeyboardInterrupt

    def get_env(self):
        return None


def test_an_interrupted_checkpoint_save_leaves_no_broken_file(tiny_run, tmp_path):
    import shutil

    from baselines.ppo.train import save_checkpoint

    out, _ = tiny_run
    run = tmp_path / "run"
    shutil.copytree(out, run)
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(_SaveInterrupted(), tiny_config(), run)
    names = sorted(p.name for p in (run / "checkpoints").iterdir())
    assert "ppo_0000004096.zip" not in names and not any(n.endswith(".partial") for n in names)
    assert latest_checkpoint(run).name == "ppo_0000002048.zip"


def test_resume_takes_the_newest_valid_checkpoint_and_names_the_broken_ones(tiny_run, tmp_path):
    import shutil

    out, _ = tiny_run
    run = tmp_path / "run"
    shutil.copytree(out, run)
    newest = run / "checkpoints" / "ppo_0000002048.zip"
    newest.write_bytes(newest.read_bytes()[:22])  # truncated by a kill
    (run / "checkpoints" / "ppo_0000003000.zip").write_bytes(b"not a zip")
    (run / "config.json").write_text('{"scenario": "pap')  # and the config was cut short too
    messages = []
    train(tiny_config(timesteps=2048), run, resume=True, progress_bar=False, log=messages.append)
    text = "\n".join(messages)
    assert "skipping broken checkpoint" in text and "ppo_0000003000.zip" in text and "ppo_0000002048.zip" in text
    assert "config.json unreadable" in text
    assert re.search(r"resuming from \S*ppo_0000001024\.zip \(1024 steps\)", text), text
    assert read_meta(run / "policy.zip")["timesteps"] == 2048


def test_a_second_ctrl_c_during_the_interrupt_checkpoint_waits_for_it(tmp_path, monkeypatch):
    import os
    import signal
    import threading

    from stable_baselines3.common.callbacks import BaseCallback

    from baselines.ppo import train as train_module
    from baselines.ppo.policy import policy_file_problem

    if threading.current_thread() is not threading.main_thread():
        pytest.skip("signals need the main thread")

    class Interrupt(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps >= 700:
                raise KeyboardInterrupt
            return True

    real_save = train_module.save_policy

    def save_with_second_ctrl_c(model, path, *args, **kwargs):
        if "checkpoints" in str(path):
            os.kill(os.getpid(), signal.SIGINT)  # the user presses Ctrl-C again while the checkpoint is written
        return real_save(model, path, *args, **kwargs)

    monkeypatch.setattr(train_module, "save_policy", save_with_second_ctrl_c)
    run = tmp_path / "twice"
    # Python's own Ctrl-C handler, also where SIGINT starts ignored (a shell's background job, e.g. `nohup ... &`)
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            train(tiny_config(checkpoint_every=10_000, eval_every=10_000), run, progress_bar=False,
                  log=lambda *_: None, callbacks=[Interrupt()])
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # handlers restored
    finally:
        signal.signal(signal.SIGINT, previous)
    ckpt = latest_checkpoint(run)
    assert ckpt is not None and policy_file_problem(ckpt) is None and 700 <= int(ckpt.stem.split("_")[1]) < 2048


def test_train_rejects_non_positive_timesteps(tmp_path):
    with pytest.raises(ValueError, match="timesteps must be an integer >= 1"):
        tiny_config(timesteps=0)
    with pytest.raises(ValueError, match="n_envs"):
        tiny_config(n_envs=0)
    from click.testing import CliRunner

    from baselines.ppo.commands import train_command

    for value in ("0", "-100"):
        res = CliRunner().invoke(train_command, ["--timesteps", value, "--out", str(tmp_path / "r"), "--no-progress"])
        assert res.exit_code == 2 and "Invalid value for '--timesteps'" in res.output
    assert not (tmp_path / "r").exists()


def test_resume_skips_a_valid_zip_whose_policy_is_corrupt(tiny_run, tmp_path):
    import shutil
    import zipfile

    from baselines.ppo.policy import policy_file_problem

    out, _ = tiny_run
    run = tmp_path / "run"
    shutil.copytree(out, run)
    newest = run / "checkpoints" / "ppo_0000002048.zip"
    good = zipfile.ZipFile(newest)
    corrupt = run / "checkpoints" / "rewritten.zip"
    with zipfile.ZipFile(corrupt, "w") as zf:  # every CRC right, every member there: only the weights are garbage
        for info in good.infolist():
            zf.writestr(info, b"\x80\x02garbage" * 64 if info.filename == "policy.pth" else good.read(info))
    good.close()
    corrupt.replace(newest)
    assert policy_file_problem(newest) is None  # the zip check alone lets it through
    messages = []
    assert latest_checkpoint(run, log=messages.append).name == "ppo_0000001024.zip"
    assert "ppo_0000002048.zip: does not load" in messages[0]
    messages.clear()
    train(tiny_config(timesteps=2048), run, resume=True, progress_bar=False, log=messages.append)
    text = "\n".join(messages)
    assert re.search(r"resuming from \S*ppo_0000001024\.zip \(1024 steps\)", text), text


def test_an_interrupt_after_the_bytes_reach_the_disk_leaves_the_previous_file(tmp_path, monkeypatch):
    import os

    from baselines import files

    target = tmp_path / "best_policy.zip"
    target.write_bytes(b"the previous, complete file")
    real_fsync = os.fsync

    def fsync_then_ctrl_c(fd):
        real_fsync(fd)  # the new bytes are on the disk now
        raise KeyboardInterrupt

    monkeypatch.setattr(files.os, "fsync", fsync_then_ctrl_c)
    with pytest.raises(KeyboardInterrupt):
        files.write_atomic(target, b"PK\x03\x04" + b"\0" * 18)  # the start of a new zip
    assert target.read_bytes() == b"the previous, complete file"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["best_policy.zip"]  # no .partial left behind
    monkeypatch.setattr(files.os, "fsync", real_fsync)
    files.write_atomic(target, b"new")
    assert target.read_bytes() == b"new"


@pytest.mark.parametrize("option, value", [
    ("--learning-rate", "nan"), ("--learning-rate", "0"), ("--learning-rate", "inf"), ("--log-std-init", "inf"),
    ("--log-std-init", "-nan"), ("--log-std-init", "50"), ("--lr-final-fraction", "-5"),
    ("--lr-final-fraction", "1.5"), ("--target-kl", "nan"), ("--target-kl", "-1"), ("--crash-penalty", "inf"),
    ("--crash-penalty", "-1"), ("--seed", "-1"), ("--seed", str(2**63)),
])
def test_every_train_float_is_finite_and_in_range_or_a_usage_error(tmp_path, option, value):
    from click.testing import CliRunner

    from baselines.ppo.commands import train_command

    small = ["--timesteps", "256", "--n-envs", "1", "--max-cycles", "20", "--eval-every", "100000"]  # if it ran
    res = CliRunner().invoke(train_command, [option, value, *small, "--out", str(tmp_path / "r"), "--no-progress"])
    assert res.exit_code == 2 and f"Invalid value for '{option}'" in res.output, res.output
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("field, value", [
    ("learning_rate", float("nan")), ("log_std_init", float("inf")), ("lr_final_fraction", -5.0), ("gamma", 1.0),
    ("gae_lambda", 1.5), ("clip_range", 0.0), ("ent_coef", float("nan")), ("vf_coef", -1.0), ("bc_noise", "0.1"),
    ("max_grad_norm", 0.0), ("seed", -1), ("seed", 1.5), ("bc_epochs", 0), ("net_arch", [64, 0]), ("net_arch", []),
    ("leader", "nope"), ("features", "pixels"), ("activation", "sigmoid"), ("max_cycles", 2.5), ("env_clip", -1.0),
])
def test_train_config_checks_every_field(field, value):
    with pytest.raises(ValueError, match=f"TrainConfig.{field}"):
        tiny_config(**{field: value})
    tiny_config(env_clip=float("inf"), target_kl=None)  # the documented special values
