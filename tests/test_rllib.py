"""The RLlib path (``baselines/rllib``, the ``[rllib]`` extra; skipped when Ray RLlib is absent).

* ``FormationMultiAgentEnv`` against one ``parallel_env`` per formation: observations (features), training rewards
  (``TrainReward``), terminated / truncated, new agent IDs across autoresets, the RLlib-episode window, a fixed
  leader, bad input.
* One tiny training run (module fixture): train 1 iteration, checkpoint, resume to 2, the checkpoint as plain
  policies (numpy actor == the torch module), evaluated for 2 short episodes through ``formation-env evaluate``'s
  ``rllib:DIR`` controller.
* CLI errors: bad folders, an existing run without --resume, nothing to resume, a resume with other settings, a
  corrupt or incomplete checkpoint.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import replace

import numpy as np
import pytest

pytest.importorskip("ray.rllib")

import formation_env  # noqa: E402
from baselines.rllib.env import LEADER_VELOCITY_CAP, FormationMultiAgentEnv, policy_mapping_fn  # noqa: E402
from baselines.training.features import FollowerFeatures, LeaderFeatures  # noqa: E402
from baselines.training.reward import TrainReward  # noqa: E402

B, MAX_CYCLES, SEED = 3, 10, 7


def _reference(scenario: str = "paper-2"):
    envs = [formation_env.parallel_env(scenario, max_cycles=MAX_CYCLES) for _ in range(B)]
    obs = [env.reset(seed=SEED + e)[0] for e, env in enumerate(envs)]
    return envs, obs


def _features(env):
    return (LeaderFeatures(env.observation_layout("leader")),
            FollowerFeatures(env.observation_layout("follower_1"), "relative"))


def test_env_matches_parallel_env_across_autoresets():
    """Every agent's features, training reward and done flags equal those computed from one parallel_env per
    formation (seed + e, reset() at each end) over 3 episodes, crashes included; IDs change per episode."""
    menv = FormationMultiAgentEnv({"num_formations": B, "max_cycles": MAX_CYCLES, "seed": SEED, "horizon": 1000,
                                  "max_restarts": 1000})
    envs, ref_obs = _reference()
    lead_f, foll_f = _features(envs[0])
    reward, l1 = TrainReward(), menv.leader_velocity_l1
    obs, _ = menv.reset()
    rng = np.random.default_rng(0)
    ended = {"terminated": 0, "truncated": 0}
    for _ in range(3 * MAX_CYCLES):
        for e in range(B):
            ids = menv._ids(e)
            assert np.array_equal(obs[ids[0]], lead_f(ref_obs[e]["leader"]))
            for agent, name in zip(ids[1:], ("follower_1", "follower_2")):
                assert np.array_equal(obs[agent], foll_f(ref_obs[e][name]))
        actions = {a: rng.uniform(-0.6, 0.6, 4).astype(np.float32) for a in menv.agents}
        obs, rew, term, trunc, _ = menv.step(actions)
        assert not term["__all__"] and not trunc["__all__"]
        for e, env in enumerate(envs):
            ids = [a for a in actions if a.startswith(f"f{e}.")]
            o, r, te, tr, info = env.step({a.split("/")[1]: actions[a] for a in ids})
            for agent in ids:
                name = agent.split("/")[1]
                expected = reward(r[name], info[name]["formation_error"], te[name])
                if name == "leader":
                    expected -= l1 * min(info[name]["velocity_error"], LEADER_VELOCITY_CAP)
                    assert np.array_equal(obs[agent], lead_f(o[name]))  # the final observation
                else:
                    assert np.array_equal(obs[agent], foll_f(o[name]))
                assert rew[agent] == pytest.approx(expected, rel=1e-6, abs=1e-5)
            if env.agents:
                assert not any(a in term or a in trunc for a in ids)
                ref_obs[e] = o
            else:
                kind = "terminated" if te["leader"] else "truncated"
                ended[kind] += 1
                assert all(term[a] == bool(te["leader"]) and trunc[a] == bool(tr["leader"]) for a in ids)
                assert all(a not in menv.agents for a in ids)  # the next episode has new IDs
                ref_obs[e] = env.reset()[0]
    assert ended["terminated"] > 0 and ended["truncated"] > 0  # both kinds of end were checked


def test_env_window_ends_and_reset_continues_the_world():
    """``"__all__"`` after ``horizon`` steps; the next reset() continues the formations (same observations, no
    new start), reset(seed=...) starts over."""
    menv = FormationMultiAgentEnv({"num_formations": 2, "max_cycles": 50, "seed": 1, "horizon": 4})
    obs0, _ = menv.reset()
    for t in range(4):
        obs, _, _, trunc, _ = menv.step({a: np.zeros(4, np.float32) for a in menv.agents})
        assert trunc["__all__"] == (t == 3)
    assert menv.agents == []
    cont, _ = menv.reset()
    assert sorted(cont) == sorted(obs)  # fresh episode numbers restart at 0: same IDs as the window's agents
    for agent in cont:
        assert np.array_equal(cont[agent], obs[agent])
    assert np.array_equal(menv.venv.elapsed_steps, [4, 4])
    again, _ = menv.reset(seed=1)
    assert np.array_equal(menv.venv.elapsed_steps, [0, 0])
    for agent in again:
        assert np.array_equal(again[agent], obs0[agent])


def test_env_fixed_pd_leader_and_mapping():
    """With leader='pd' the leaders are not RLlib agents: the PD flies them, identically to a parallel_env run
    with the PD leader; the mapping sends leaders and followers to their modules."""
    from baselines.pd import make_pd_policies

    menv = FormationMultiAgentEnv({"num_formations": 1, "max_cycles": 30, "seed": 3, "leader": "pd"})
    obs, _ = menv.reset()
    assert sorted(obs) == ["f0.0/follower_1", "f0.0/follower_2"] and list(menv.module_spaces) == ["follower"]
    env = formation_env.parallel_env("paper-2", max_cycles=30)
    ref, _ = env.reset(seed=3)
    pd = make_pd_policies(env)["leader"]
    _, foll_f = _features(env)
    for _ in range(5):
        act = {a: np.full(4, 0.01, np.float32) for a in menv.agents}
        obs, *_ = menv.step(act)
        ref, *_ = env.step({"leader": pd(ref["leader"]), "follower_1": act["f0.0/follower_1"],
                            "follower_2": act["f0.0/follower_2"]})
        assert np.array_equal(obs["f0.0/follower_2"], foll_f(ref["follower_2"]))
    assert policy_mapping_fn("f3.1/leader") == "leader" and policy_mapping_fn("follower_2") == "follower"


def test_env_rejects_bad_config_and_missing_actions():
    with pytest.raises(ValueError, match="unknown env_config key"):
        FormationMultiAgentEnv({"num_formation": 2})
    with pytest.raises(ValueError, match="leader must be one of"):
        FormationMultiAgentEnv({"leader": "mpc"})
    menv = FormationMultiAgentEnv({"num_formations": 2, "max_cycles": 5})
    menv.reset(seed=0)
    actions = {a: np.zeros(4, np.float32) for a in menv.agents}
    actions.pop("f1.0/follower_2")
    with pytest.raises(ValueError, match="f1.0/follower_2"):
        menv.step(actions)
    actions["f1.0/follower_2"] = np.full(4, np.nan, np.float32)
    with pytest.raises(ValueError, match="not finite"):
        menv.step(actions)


# ------------------------------------------------------------------ one tiny training run


@pytest.fixture(scope="module")
def ray_local():
    import ray

    started = not ray.is_initialized()
    if started:
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    if started:
        ray.shutdown()


TINY = dict(formations_per_runner=4, batch_size=240, minibatch_size=64, num_epochs=1, max_cycles=20,
            hidden=(16, 16), checkpoint_every=1)


@pytest.fixture(scope="module")
def tiny_run(ray_local, tmp_path_factory):
    """A run folder after 1 iteration, then resumed to 2 (with the resume's log lines)."""
    from baselines.rllib.config import RLlibTrainConfig
    from baselines.rllib.train import train

    out = tmp_path_factory.mktemp("rllib") / "run"
    cfg = RLlibTrainConfig(**TINY)
    first = train(cfg, out, 1, log=lambda m: None)
    assert first.iterations == 1 and first.checkpoint.name == "iter_000001"
    lines: list[str] = []
    second = train(replace(cfg, checkpoint_every=5), out, 2, resume=True, log=lines.append)
    return out, cfg, first, second, lines


def test_train_checkpoint_resume(tiny_run):
    out, cfg, first, second, lines = tiny_run
    assert any("resumed from" in line and "iter_000001" in line for line in lines)
    assert second.iterations == 2 and second.checkpoint.name == "iter_000002"
    assert second.agent_steps > first.agent_steps >= cfg.batch_size
    rows = (out / "metrics.csv").read_text().strip().splitlines()
    assert rows[0].startswith("iteration,agent_steps") and [r.split(",")[0] for r in rows[1:]] == ["1", "2"]
    marker = json.loads((second.checkpoint / "formation_checkpoint.json").read_text())
    assert marker["iteration"] == 2 and marker["modules"] == ["leader", "follower"]


def test_checkpoint_as_policies_and_evaluate(tiny_run, tmp_path):
    """The numpy actors equal the torch modules' means; ``evaluate --controllers rllib:DIR`` flies 2 short
    episodes with the learned leader (its row labelled by the checkpoint) and reports the leader's e_vL."""
    import torch
    from ray.rllib.core.rl_module.rl_module import RLModule

    from baselines.evaluate import evaluate
    from baselines.rllib.checkpoints import MODULE_DIR
    from baselines.rllib.policy import load_actors, make_rllib_policies

    out, *_ = tiny_run
    actors, marker = load_actors(out)
    x = np.random.default_rng(1).normal(size=(6, 27)).astype(np.float32)
    module = RLModule.from_checkpoint(str(out / "checkpoints" / "iter_000002" / MODULE_DIR / "follower"))
    torch_mean = module.forward_inference({"obs": torch.from_numpy(x)})["action_dist_inputs"][:, :4]
    assert np.allclose(actors["follower"](x), torch_mean.detach().numpy(), atol=1e-5)
    env = formation_env.parallel_env("paper-2", max_cycles=15)
    policies = make_rllib_policies(env, out, leader=lambda e: pytest.fail("a learned leader needs no leader"))
    assert set(policies) == set(env.possible_agents) and policies["leader"].module == "leader"
    result = evaluate(f"rllib:{out},pd", episodes=2, max_cycles=15, leaders="pd", out=tmp_path / "ev", plots=False,
                      log=None)
    rows = {r["controller"]: r for r in result.rows}
    label = f"rllib:{out.parent.name}/{out.name}"
    assert rows[label]["leader"] == label and rows["pd"]["leader"] == "pd"
    assert all(np.isfinite(r["leader_velocity_error"]) for r in result.rows)
    assert "leader e_vL [m/s]" in (tmp_path / "ev" / "table.md").read_text()


# ------------------------------------------------------------------ CLI errors


def _cli(*args: str):
    from click.testing import CliRunner

    from baselines.cli import main

    return CliRunner().invoke(main, ["rllib", "train", *args])


TINY_ARGS = ["--formations-per-runner", "4", "--batch-size", "240", "--minibatch-size", "64", "--num-epochs", "1",
             "--max-cycles", "20"]


def test_cli_bad_folders(tmp_path):
    a_file = tmp_path / "file"
    a_file.write_text("x")
    result = _cli("--iterations", "1", "--out", str(a_file), *TINY_ARGS)
    assert result.exit_code == 1 and "exists and is not a folder" in result.output
    result = _cli("--iterations", "1", "--out", str(tmp_path / "empty"), "--resume")
    assert result.exit_code == 1 and "nothing to resume" in result.output
    result = _cli("--iterations", "0", "--out", str(tmp_path / "x"))
    assert result.exit_code == 2


def test_cli_refuses_existing_run_and_mismatched_resume(tiny_run, tmp_path):
    out, *_ = tiny_run
    result = _cli("--iterations", "3", "--out", str(out), *TINY_ARGS)
    assert result.exit_code == 1 and "already holds a run" in result.output
    result = _cli("--iterations", "3", "--out", str(out), "--resume", "--leader", "pd")
    assert result.exit_code == 1 and "leader: 'learned' (checkpoint) -> 'pd' (given)" in result.output
    result = _cli("--iterations", "2", "--out", str(out), "--resume")  # settings read from the run: nothing to do
    assert result.exit_code == 0 and "nothing to do" in result.output


def test_corrupt_and_incomplete_checkpoints(tiny_run, tmp_path, ray_local):
    """A truncated module file: loading it as policies and resuming from it fail naming the checkpoint; an
    incomplete newest checkpoint (no marker) is skipped, named, and the older one is used."""
    from baselines.rllib.checkpoints import MODULE_DIR, CheckpointError
    from baselines.rllib.policy import make_rllib_policies

    out, *_ = tiny_run
    copy = tmp_path / "run"
    shutil.copytree(out, copy)
    newest = copy / "checkpoints" / "iter_000002"
    state = newest / MODULE_DIR / "follower" / "module_state.pkl"
    state.write_bytes(state.read_bytes()[:40])
    env = formation_env.parallel_env("paper-2", max_cycles=10)
    with pytest.raises(CheckpointError, match="could not load module 'follower'"):
        make_rllib_policies(env, copy)
    result = _cli("--iterations", "3", "--out", str(copy), "--resume")
    assert result.exit_code == 1 and "could not restore" in result.output and "iter_000002" in result.output
    (newest / "formation_checkpoint.json").unlink()
    policies = make_rllib_policies(env, copy)  # falls back to iter_000001
    assert set(policies) == set(env.possible_agents)
    shutil.rmtree(copy / "checkpoints" / "iter_000001")
    with pytest.raises(CheckpointError, match="no complete checkpoint.*iter_000002.*missing"):
        make_rllib_policies(env, copy)


@pytest.mark.slow  # 28 s at load 1.7, about 2 minutes at load 5: two algorithm builds with remote actors
def test_runner_bench_with_two_local_env_runners(ray_local):
    """A local Ray instance with 1 then 2 remote env runners samples (the speed-up is a benchmark, not asserted)."""
    from baselines.rllib.bench import runners_bench

    text = runners_bench("paper-2", formations=4, counts=(1, 2), agent_steps=600, echo=lambda m: None)
    rows = [line.split() for line in text.splitlines()[2:]]
    assert [r[0] for r in rows] == ["1", "2"] and all(float(r[1].replace(",", "")) > 0 for r in rows)


def test_shipped_team_loads_and_flies():
    """The shipped checkpoint (``rllib:shipped``) holds a learned leader and flies 40 steps without a crash."""
    from baselines.rllib.policy import make_rllib_policies, trained_leader
    from baselines.rollout import run_episode

    assert trained_leader("shipped") == "learned"
    env = formation_env.parallel_env("paper-2", max_cycles=40)
    traj = run_episode(env, make_rllib_policies(env, "shipped"), seed=0)
    assert traj.actions.shape == (40, 3, 4) and traj.termination_reason == ""
