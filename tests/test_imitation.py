"""Imitation (baselines.imitation): demonstrations and their Minari datasets, DAgger's labels, behaviour cloning, the
``distilled`` controller and ``train --init-from``."""

from __future__ import annotations

import importlib.util
import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import formation_env  # noqa: E402
from baselines import controllers  # noqa: E402
from baselines.imitation import bc, dagger, demos  # noqa: E402
from baselines.imitation.agent_env import NUMERIC_INFOS, AgentEnv  # noqa: E402
from baselines.imitation.seeds import TRAINING_SEED_LIMIT  # noqa: E402
from baselines.training.features import FollowerFeatures  # noqa: E402

HAVE_MINARI = importlib.util.find_spec("minari") is not None and importlib.util.find_spec("h5py") is not None
needs_minari = pytest.mark.skipif(not HAVE_MINARI, reason="Minari is not installed: pip install "
                                  "'formation-env[demos]' (minari[hdf5]); CI runs it with the demos extra")

SMALL = demos.DemoConfig(controller="pd", leader="pd", conditions=("nominal", "random-start"), episodes=2,
                         max_cycles=25)


@pytest.fixture(scope="module")
def small_demos(tmp_path_factory):
    out = tmp_path_factory.mktemp("demos")
    result = demos.record_demos(SMALL, out, progress=False, log=lambda *_: None)
    assert result.episodes == 4 and result.new == 4 and not result.interrupted
    return out


# ------------------------------------------------------------------------------------------ demonstrations


def test_demo_seeds_stay_below_the_evaluation_seeds():
    with pytest.raises(ValueError, match="evaluation seeds"):
        demos.DemoConfig(seed=TRAINING_SEED_LIMIT - 1, episodes=2)
    with pytest.raises(ValueError, match="evaluation seeds"):
        dagger.DaggerConfig(seed=TRAINING_SEED_LIMIT - 10_000, iterations=2)
    with pytest.raises(ValueError, match="unknown condition"):
        demos.record_demos(demos.DemoConfig(conditions=("nominal", "no-such")), "/nonexistent", progress=False)


def test_episode_file_holds_every_agent_as_flown(small_demos):
    """The per-agent format equals a fresh flight of the same seed, for every agent (bit for bit)."""
    condition = demos.conditions_of(SMALL)[1]  # random-start
    env = demos.make_env(SMALL, condition)
    policies = demos.make_controller(SMALL, env)
    seed = SMALL.seeds()[1]
    episode = demos.load_episode(demos.episode_path(small_demos, condition.name, seed))
    assert str(episode["condition"]) == "random-start" and int(episode["seed"]) == seed
    obs, infos = env.reset(seed=seed)
    for p in policies.values():
        p.reset()
    parts = {a: demos.agent_steps(episode, a) for a in env.possible_agents}
    k = 0
    while env.agents:
        for a in env.agents:
            assert np.array_equal(parts[a]["observations"][k], obs[a])
            assert parts[a]["infos"]["formation_error"][k] == infos[a]["formation_error"]
        actions = {a: policies[a](obs[a]) for a in env.agents}
        for a, action in actions.items():
            assert np.array_equal(parts[a]["actions"][k], action)
        obs, rewards, terms, truncs, infos = env.step(actions)
        for a in rewards:
            assert parts[a]["rewards"][k] == rewards[a]
            assert parts[a]["terminations"][k] == terms[a] and parts[a]["truncations"][k] == truncs[a]
        k += 1
    assert k == SMALL.max_cycles and all(len(p["actions"]) == k for p in parts.values())


def test_demos_resume_after_an_interruption_and_refuse_another_config(tmp_path, monkeypatch):
    calls = {"n": 0}
    real = demos.record_episode

    def interrupted(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(demos, "record_episode", interrupted)
    first = demos.record_demos(SMALL, tmp_path, progress=False, log=lambda *_: None)
    assert first.interrupted and first.new == 2 and first.episodes == 2
    monkeypatch.setattr(demos, "record_episode", real)
    second = demos.record_demos(SMALL, tmp_path, progress=False, log=lambda *_: None)
    assert not second.interrupted and second.new == 2 and second.episodes == 4
    assert len(demos.episode_files(tmp_path)) == 4
    info = demos.read_config(tmp_path)
    assert info["seeds"] == SMALL.seeds() and info["conditions"]["random-start"]["random_start"] is True
    assert info["version"]["formation_env"] and info["config"]["controller"] == "pd"
    with pytest.raises(ValueError, match="another configuration"):
        demos.record_demos(demos.DemoConfig(controller="pd", leader="pd", episodes=3, max_cycles=25), tmp_path,
                           progress=False, log=lambda *_: None)


def test_nmpc_demos_record_the_solver_stats(tmp_path):
    pytest.importorskip("casadi")
    cfg = demos.DemoConfig(controller="nmpc", leader="nmpc", episodes=1, max_cycles=3)
    demos.record_demos(cfg, tmp_path, progress=False, log=lambda *_: None)
    episode = demos.load_episode(demos.episode_files(tmp_path)[0])
    for agent in ("leader", "follower_1"):
        stats = demos.agent_steps(episode, agent)["stats"]
        assert stats["solve_time"].shape == (3,) and np.all(stats["solve_time"] > 0)
        assert stats["status"].dtype.kind == "U" and stats["iterations"].dtype == np.float64


@needs_minari
def test_minari_dataset_read_back_with_minari_equals_the_flown_episodes(small_demos):
    """minari.load_dataset gives, for every follower and seed, the single-follower env's episode bit for bit (the env
    rebuilt by the dataset's own recover_environment)."""
    from baselines.imitation import dataset

    ids = dataset.write_minari(small_demos, log=lambda *_: None)
    assert len(ids) == 4
    ident = dataset.dataset_id("paper-2", "random-start", "pd", "follower")
    data = dataset.load(small_demos, ident)
    assert data.total_episodes == 2 * SMALL.episodes and data.total_steps == 2 * SMALL.episodes * SMALL.max_cycles
    meta = json.loads(data.storage.metadata["formation_env"])
    assert meta["config"]["seed"] == SMALL.seed and meta["conditions"]["random-start"]["random_start"] is True
    episodes = list(data.iterate_episodes())
    for ep in episodes:
        index = int(ep.infos["agent_index"][0])
        env = AgentEnv("paper-2", agent=f"follower_{index}", controller="pd", leader="pd",
                       env_options={"ground": True, "random_start": True}, max_cycles=SMALL.max_cycles)
        seed = SMALL.seeds()[ep.id // 2]
        obs, info = env.reset(seed=seed)
        rows = [obs]
        infos = [info]
        actions, rewards, terms, truncs = [], [], [], []
        done = False
        while not done:
            action = env.expert_action()
            obs, r, te, tr, info = env.step(action)
            rows.append(obs)
            infos.append(info)
            actions.append(action)
            rewards.append(r)
            terms.append(te)
            truncs.append(tr)
            done = te or tr
        assert ep.observations.dtype == np.float32 and ep.observations.tobytes() == np.stack(rows).tobytes()
        assert ep.actions.tobytes() == np.stack(actions).tobytes()
        assert ep.rewards.tobytes() == np.asarray(rewards, np.float64).tobytes()
        assert np.array_equal(ep.terminations, terms) and np.array_equal(ep.truncations, truncs)
        for key in NUMERIC_INFOS:
            assert ep.infos[key].tobytes() == np.asarray([i[key] for i in infos]).tobytes(), key
    recovered = data.recover_environment()
    assert recovered.unwrapped.agent == "follower_1" and recovered.unwrapped.env.config.random_start
    first, _ = recovered.reset(seed=SMALL.seeds()[0])
    assert np.array_equal(first, episodes[0].observations[0])
    leader = dataset.load(small_demos, dataset.dataset_id("paper-2", "nominal", "pd", "leader"))
    assert leader.total_episodes == SMALL.episodes and leader.spec.observation_space.shape == (92,)


# ------------------------------------------------------------------------------------------ DAgger


def _toy_map(n):
    """A fixed nonlinear, stateless function of an n-entry observation to an action in [-0.05, 0.05]^4."""
    w = np.linspace(-1.0, 1.0, n * 4).reshape(n, 4)

    def policy(obs):
        return (0.05 * np.tanh(np.nan_to_num(np.asarray(obs, np.float64)) @ w)).astype(np.float32)

    return policy


def _toy_expert(env):
    """Followers: ``_toy_map`` of their own observation; leader: hover."""
    follower = _toy_map(35)
    return {a: (controllers.HoverPolicy() if a == "leader" else follower) for a in env.possible_agents}


@pytest.mark.parametrize("beta", [0.0, 0.5, 1.0])
def test_dagger_labels_are_the_experts_actions_on_the_learners_states(beta):
    venv = formation_env.vector_env("paper-2", 2, max_cycles=30)
    single = formation_env.parallel_env("paper-2", max_cycles=30)
    features = FollowerFeatures(single.observation_layout("follower_1"))

    def student(x):
        return 0.03 * np.tanh(x[:, :4])  # a learner unlike the expert

    ro = dagger.rollout(venv, single, student, _toy_expert, "hover", features, beta, seed=300_000,
                        rng=np.random.default_rng(0))
    expert = _toy_expert(single)["follower_1"]
    assert np.array_equal(ro.steps, [30, 30]) and not ro.termination.any()  # time limit: one whole episode each
    assert len(ro.y) == 2 * 2 * 30
    assert np.array_equal(ro.y, np.stack([expert(o) for o in ro.obs]))  # label = expert(observation seen)
    assert np.array_equal(ro.x, features(ro.obs))
    mine = np.clip(student(ro.x), -1, 1).astype(np.float32)
    assert np.array_equal(ro.executed[ro.expert_acted], ro.y[ro.expert_acted])
    assert np.array_equal(ro.executed[~ro.expert_acted], mine[~ro.expert_acted])
    assert ro.expert_acted.all() if beta == 1.0 else (not ro.expert_acted.any() if beta == 0.0 else
                                                      0.3 < ro.expert_acted.mean() < 0.7)
    # the states are the ones the executed actions lead to: replay them in a fresh env
    replay = formation_env.vector_env("paper-2", 2, max_cycles=30)
    obs, _ = replay.reset(seed=300_000)
    steps = len(ro.y) // 4
    for k in range(steps):
        rows = slice(4 * k, 4 * k + 4)
        assert np.array_equal(obs["followers"].reshape(-1, 35), ro.obs[rows])
        obs, *_ = replay.step({"leader": np.zeros((2, 4), np.float32),
                               "followers": ro.executed[rows].reshape(2, 2, 4)})


# ------------------------------------------------------------------------------------------ behaviour cloning


def _closed_loop_error(policies, steps=150, seed=7):
    env = formation_env.parallel_env("paper-2", max_cycles=steps, random_start=True)
    obs, infos = env.reset(seed=seed)
    for p in policies.values():
        getattr(p, "reset", lambda: None)()
    errors = []
    while env.agents:
        obs, _, _, _, infos = env.step({a: policies[a](obs[a]) for a in env.agents})
        errors.append([infos[f]["formation_error"] for f in ("follower_1", "follower_2")])
    return float(np.mean(errors))


@pytest.fixture(scope="module")
def bc_data(tmp_path_factory):
    out = tmp_path_factory.mktemp("bc")
    # random starts: the PD followers' actions vary (near the nominal start they stay within ~0.005 of hover)
    cfg = demos.DemoConfig(controller="pd", leader="pd", conditions=("random-start",), episodes=4, max_cycles=150)
    demos.record_demos(cfg, out, progress=False, log=lambda *_: None)
    env = formation_env.parallel_env("paper-2")
    features = FollowerFeatures(env.observation_layout("follower_1"))
    x, y = demos.follower_samples(out, features)
    return features, x, y


@pytest.mark.parametrize("shuffled", [False, True])
def test_bc_beats_hover_on_the_loss_and_in_closed_loop(bc_data, tmp_path, shuffled):
    """Fitted on 3 PD episodes (random starts), tested on a 4th: below half the hover policy's loss and its
    closed-loop formation error (another random start);
    with the labels shuffled across samples it is not (so the test fails on a fit that ignores the states)."""
    features, x, y = bc_data
    n_train = 3 * 2 * 150
    xt, yt, xv, yv = x[:n_train], y[:n_train], x[n_train:], y[n_train:]
    if shuffled:
        yt = yt[np.random.default_rng(0).permutation(len(yt))]
    model = bc.make_student(features, (64, 64), seed=0)
    bc.fit_policy(model.policy, xt, yt, epochs=60, batch_size=128, seed=0, log=None)
    actor = bc.numpy_actor(model)
    loss, hover = bc.imitation_loss(actor, xv, yv), float(np.mean(yv ** 2))
    path = bc.save_student(model, tmp_path / "student.zip", "paper-2", "pd", "relative", "tanh", {"test": True})
    env = formation_env.parallel_env("paper-2")
    student = _closed_loop_error(controllers.make_policies("distilled", env, str(path), leader="pd"))
    hovering = _closed_loop_error(controllers.make_policies("hover", env, leader="pd"))
    if shuffled:
        assert not (loss < 0.5 * hover and student < 0.5 * hovering), (loss, hover, student, hovering)
    else:
        assert loss < 0.5 * hover, (loss, hover)
        assert student < 0.5 * hovering, (student, hovering)


def test_fit_policy_rejects_bad_input(bc_data):
    features, x, y = bc_data
    model = bc.make_student(features, (8,), seed=0)
    before = bc.numpy_actor(model)(x[:50])
    bc.fit_policy(model.policy, x, y, epochs=1, learning_rate=0.0, log=None, standardize=True)
    np.testing.assert_allclose(bc.numpy_actor(model)(x[:50]), before, rtol=0, atol=1e-6)  # folded back exactly
    bc.fit_policy(model.policy, x, y, epochs=3, log=None, standardize=True)
    assert bc.imitation_loss(bc.numpy_actor(model), x, y) < float(np.mean(y ** 2))
    with pytest.raises(ValueError, match="features"):
        bc.fit_policy(model.policy, x, y[:-1], log=None)
    with pytest.raises(ValueError, match="returns"):
        bc.fit_policy(model.policy, x, y, returns=np.zeros(3), log=None)


def test_fit_policy_weights_the_samples_and_decays_its_learning_rate():
    """Two labels for one input: one sample in four says 1, the others 0; weighted so that the 1s carry 3/4 of the
    weight, the fit gives 0.75, not the plain mean 0.25. Unit weights and a fraction of 1 give the unweighted fit
    bit for bit; the cosine runs from 1 to the fraction."""
    import torch

    from baselines.ppo.fit import _cosine_decay

    features = FollowerFeatures(formation_env.parallel_env("paper-2").observation_layout("follower_1"))
    x = np.zeros((400, features.size), np.float32)
    y = np.zeros((400, 4), np.float32)
    y[::4] = 1.0  # one sample in four says 1, three say 0
    weights = np.where(y[:, 0] == 1.0, 1.0, 1.0 / 9.0)  # ... but weighted 1 : 3 * 1/9, so 3 : 1 for the 1s
    model = bc.make_student(features, (8,), seed=0)
    bc.fit_policy(model.policy, x, y, epochs=60, batch_size=100, learning_rate=0.01, seed=0, log=None,
                  sample_weight=weights)
    assert bc.numpy_actor(model)(x[:1])[0] == pytest.approx([0.75] * 4, abs=0.03)  # 1 * 3/4 + 0 * 1/4
    plain, ones = bc.make_student(features, (8,), seed=0), bc.make_student(features, (8,), seed=0)
    bc.fit_policy(plain.policy, x, y, epochs=2, seed=0, log=None, standardize=True)
    bc.fit_policy(ones.policy, x, y, epochs=2, seed=0, log=None, standardize=True, sample_weight=np.ones(400),
                  lr_final_fraction=1.0)
    assert all(torch.equal(a, b) for a, b in zip(plain.policy.parameters(), ones.policy.parameters(), strict=True))
    opt = torch.optim.Adam(plain.policy.parameters(), lr=1.0)
    sched = _cosine_decay(opt, 10, 0.01)
    rates = [opt.param_groups[0]["lr"]]
    for _ in range(10):
        opt.step()
        sched.step()
        rates.append(opt.param_groups[0]["lr"])
    assert rates[0] == 1.0 and rates[-1] == pytest.approx(0.01) and all(np.diff(rates) < 0)
    for bad in (np.ones(399), -np.ones(400), np.full(400, np.nan), np.zeros(400)):
        with pytest.raises(ValueError, match="sample_weight"):
            bc.fit_policy(model.policy, x, y, log=None, sample_weight=bad)
    for bad in (0.0, 1.5, float("nan")):
        with pytest.raises(ValueError, match="lr_final_fraction"):
            bc.fit_policy(model.policy, x, y, log=None, lr_final_fraction=bad)


def test_slot_error_weights_favour_the_states_near_the_slot():
    x = np.zeros((3, 27), np.float32)
    x[1, 0] = 0.1 / 0.25  # 10 cm off the slot (e_in is scaled by POS_SCALE = 0.25 m)
    x[2, :3] = 0.001 / 0.25 / np.sqrt(3)  # 1 mm: below the floor
    w = bc.slot_error_weights(x, 0.02)
    np.testing.assert_allclose(w / w[0], [1.0, 0.2, 1.0], rtol=1e-6)  # 1 / max(e, 2 cm)
    assert w.mean() == pytest.approx(1.0)
    for bad in (0.0, -0.01, 2.0, True, float("nan")):
        with pytest.raises(ValueError, match="floor"):
            bc.slot_error_weights(x, bad)
    with pytest.raises(ValueError, match="slot_error_floor"):
        dagger.DaggerConfig(agent="leader", slot_error_floor=0.02)


def test_dagger_refits_with_the_slot_error_weights_when_asked():
    """``DaggerConfig.slot_error_floor`` reaches every refit: the same run with it ends in another student."""
    features = FollowerFeatures(formation_env.parallel_env("paper-2").observation_layout("follower_1"))
    actions = []
    for floor in (None, 0.02):
        model = bc.make_student(features, (16,), seed=0)
        cfg = dagger.DaggerConfig(conditions=("nominal",), iterations=2, n_envs=1, max_cycles=10, epochs=1,
                                  min_updates=5, batch_size=16, slot_error_floor=floor)
        dagger.dagger(cfg, model, expert=_toy_expert, leader="hover", log=lambda *_: None)
        actions.append(bc.numpy_actor(model)(np.zeros((1, features.size), np.float32)))
    assert not np.array_equal(actions[0], actions[1])


def test_bc_refits_a_dagger_runs_data_and_refuses_what_it_cannot_read(tmp_path):
    """``imitate --algorithm bc --dataset RUN`` refits a DAgger run's aggregate (weighted, decayed), states the
    run's and its own time, and names what is wrong with a folder it cannot use."""
    from click.testing import CliRunner

    from baselines.imitation.commands import imitate_command

    run = tmp_path / "dagger"
    common = ["--expert", "pd", "--leader", "pd", "--net-arch", "8", "--epochs", "1"]
    res = CliRunner().invoke(imitate_command, [*common, "--iterations", "1", "--n-envs", "1", "--max-cycles", "15",
                                               "--conditions", "nominal", "--out", str(run)])
    assert res.exit_code == 0, res.output
    out = tmp_path / "refit"
    refit = [*common, "--algorithm", "bc", "--dataset", str(run), "--epochs", "5"]  # 5 Adam steps (1 is sign-like)
    res = CliRunner().invoke(imitate_command, [*refit, "--slot-error-floor", "0.02", "--lr-final-fraction", "0.1",
                                               "--out", str(out)])
    assert res.exit_code == 0, res.output
    meta = json.loads((out / "imitation.json").read_text())
    with np.load(run / "dagger_data.npz") as data:
        assert meta["samples"] == len(data["x"]) == 30  # 2 followers x 15 steps
    assert meta["slot_error_floor"] == 0.02 and meta["lr_final_fraction"] == 0.1
    assert meta["total_wall_s"] == pytest.approx(meta["dataset_wall_s"] + meta["wall_s"])
    assert "with the DAgger run" in res.output
    plain = tmp_path / "refit-plain"  # the same refit unweighted: another policy (the weights reach the fit)
    res = CliRunner().invoke(imitate_command, [*refit, "--lr-final-fraction", "0.1", "--out", str(plain)])
    assert res.exit_code == 0, res.output
    env = formation_env.parallel_env("paper-2")
    obs, _ = env.reset(seed=0)
    weighted, unweighted = (controllers.make_policies("distilled", env, str(d / "policy.zip"),
                                                      leader="pd")["follower_1"] for d in (out, plain))
    assert weighted(obs["follower_1"]).shape == (4,)
    assert not np.array_equal(weighted(obs["follower_1"]), unweighted(obs["follower_1"]))
    cases = [([], "holds neither demos.json"),
             (["--conditions", "nominal"], "a DAgger run's data is one aggregate"),
             (["--features", "relative-leader"], "its samples are 'relative' features")]
    for extra, message in cases:
        folder = tmp_path if not extra else run
        res = CliRunner().invoke(imitate_command, [*common, "--algorithm", "bc", "--dataset", str(folder), *extra,
                                                   "--out", str(tmp_path / "bad")])
        assert res.exit_code in (1, 2) and message in res.output, (extra, res.output)
    (run / "dagger_data.npz").write_bytes(b"PK\x03\x04 truncated")
    res = CliRunner().invoke(imitate_command, [*common, "--algorithm", "bc", "--dataset", str(run),
                                               "--out", str(tmp_path / "bad")])
    assert res.exit_code == 1 and "cannot read the DAgger run" in res.output, res.output
    res = CliRunner().invoke(imitate_command, [*common, "--agent", "team", "--slot-error-floor", "0.02",
                                               "--out", str(tmp_path / "bad")])
    assert res.exit_code == 2 and "--slot-error-floor weights follower samples" in res.output, res.output


# ------------------------------------------------------------------------------------------ registry, fine-tuning


def test_distilled_controller_and_train_init_from(bc_data, tmp_path):
    from baselines.ppo.train import TrainConfig, train

    features, x, y = bc_data
    model = bc.make_student(features, (32, 16), seed=1)
    bc.fit_policy(model.policy, x, y, epochs=2, log=None)
    path = bc.save_student(model, tmp_path / "student.zip", "paper-2", "pd", "relative", "tanh", {"test": True})
    env = formation_env.parallel_env("paper-2")
    policies = controllers.make_policies("distilled", env, str(path), leader="pd")
    obs, _ = env.reset(seed=0)
    expected = np.clip(bc.numpy_actor(model)(features(obs["follower_1"])), -1, 1).astype(np.float32)
    assert np.array_equal(policies["follower_1"](obs["follower_1"]), expected)
    cfg = TrainConfig(timesteps=256, n_envs=1, n_steps=128, batch_size=128, n_epochs=1, max_cycles=40,
                      checkpoint_every=100_000, eval_every=100_000, eval_episodes=1, init_from=str(path))
    logs: list[str] = []
    out = train(cfg, tmp_path / "ft", progress_bar=False, log=logs.append)
    saved = json.loads((tmp_path / "ft" / "config.json").read_text())
    assert saved["net_arch"] == [32, 16] and saved["init_from"] == str(path)
    assert any("initialised the policy from" in m for m in logs)
    from stable_baselines3 import PPO

    tuned = PPO.load(out, device="cpu")
    assert [p.shape for p in tuned.policy.parameters()] == [p.shape for p in model.policy.parameters()]
    with pytest.raises(ValueError, match="two warm starts"):
        TrainConfig(init_from=str(path), bc_samples=10)


def test_dagger_aggregates_every_iteration_and_refits(tmp_path):
    features = FollowerFeatures(formation_env.parallel_env("paper-2").observation_layout("follower_1"))
    model = bc.make_student(features, (16,), seed=0)
    cfg = dagger.DaggerConfig(conditions=("nominal",), iterations=2, n_envs=2, max_cycles=10, epochs=1, min_updates=5,
                              batch_size=16)
    history = dagger.dagger(cfg, model, expert=_toy_expert, leader="hover", log=lambda *_: None,
                            data_path=tmp_path / "data.npz")
    assert [h["beta"] for h in history] == [1.0, 0.5]
    assert [h["samples"] for h in history] == [40, 80] and history[0]["epochs"] == 2  # 3 minibatches, >= 5 steps
    with np.load(tmp_path / "data.npz") as data:
        x, y = data["x"], data["y"]
    assert x.shape == (80, features.size)
    assert np.abs(y).max() > 0 and np.all(np.abs(y) <= 0.05)  # the toy expert's labels (0.05 tanh)


def test_the_shipped_distilled_follower_survives_the_starts_its_predecessor_flipped_from():
    """The shipped ``distilled`` policy (10 DAgger iterations) behind the NMPC leader, on the two nominal evaluation
    starts from which the 2-iteration policy it replaced flipped within 33 and 40 steps (seeds 1,000,003 and
    1,000,009): 100 steps (5 s) without a termination, the followers closing in on their slots."""
    pytest.importorskip("stable_baselines3")
    pytest.importorskip("casadi")
    from baselines.rollout import run_episode

    env = formation_env.parallel_env("paper-2", max_cycles=100)
    policies = controllers.make_policies("distilled", env, leader="nmpc")
    for seed in (1_000_003, 1_000_009):
        trajectory = run_episode(env, policies, seed=seed)
        assert trajectory.termination_reason == "", (seed, trajectory.termination_reason)
        assert np.all(trajectory.formation_error[-1] < trajectory.formation_error[0]), seed



def test_the_shipped_distilled_follower_recovers_from_random_starts_its_predecessor_flipped_from():
    """The shipped ``distilled`` policy behind the NMPC leader from two random starts (yaw up to 180 deg) of the
    suite's evaluation seeds, from which the policy it replaced flipped within 12 and 11 steps (seeds 1,000,003 and
    1,000,011): 150 steps (7.5 s) without a termination, the followers closing in on their slots."""
    pytest.importorskip("stable_baselines3")
    pytest.importorskip("casadi")
    from baselines.rollout import run_episode

    env = formation_env.parallel_env("paper-2", max_cycles=150, random_start=True)
    policies = controllers.make_policies("distilled", env, leader="nmpc")
    for seed in (1_000_003, 1_000_011):
        trajectory = run_episode(env, policies, seed=seed)
        assert trajectory.termination_reason == "", (seed, trajectory.termination_reason)
        assert np.all(trajectory.formation_error[-1] < trajectory.formation_error[0]), seed

def test_the_shipped_distilled_follower_holds_a_random_path_as_closely_as_its_weighted_fit_promises():
    """The shipped ``distilled`` policy (a refit of the DAgger data weighted toward the slot) behind the NMPC leader on
    the suite's ``random-path`` episode of seed 1,000,009 (40 s): final RMS formation error (last quarter) below 0.5
    cm; it flies 0.28 cm there, the unweighted policy it replaced 1.11 cm and the paper NMPC 0.24 cm on these seeds
    on average."""
    pytest.importorskip("stable_baselines3")
    pytest.importorskip("casadi")
    from baselines.metrics import episode_metrics
    from baselines.rollout import run_episode
    from baselines.suite import select_conditions

    condition = select_conditions(["random-path"])[0]
    env = formation_env.parallel_env("paper-2", max_cycles=800, **condition.env_options)
    policies = controllers.make_policies("distilled", env, leader="nmpc")
    trajectory = run_episode(env, policies, seed=1_000_009)
    metrics = episode_metrics(trajectory, env, 1_000_009)
    assert not metrics.crashed and metrics.final_rms < 0.005, metrics.final_rms


# ------------------------------------------------------------------------------------------ the leader and the team


def _toy_leader_expert(env):
    """Leader: ``_toy_map`` of its own observation; followers: hover."""
    leader = _toy_map(env.observation_space("leader").shape[0])
    return {a: (leader if a == "leader" else controllers.HoverPolicy()) for a in env.possible_agents}


@pytest.mark.parametrize("beta", [0.0, 0.5])
def test_leader_dagger_labels_are_the_expert_leaders_actions_on_the_learners_states(beta):
    from baselines.training.features import LeaderFeatures

    venv = formation_env.vector_env("paper-2", 2, max_cycles=25)
    single = formation_env.parallel_env("paper-2", max_cycles=25)
    features = LeaderFeatures(single.observation_layout("leader"))

    def student(x):
        return 0.03 * np.tanh(x[:, :4])  # a learner unlike the expert

    ro = dagger.rollout_leader(venv, single, student, _toy_leader_expert, "pd", features, beta, seed=300_000,
                               rng=np.random.default_rng(0))
    expert = _toy_leader_expert(single)["leader"]
    assert np.array_equal(ro.steps, [25, 25]) and len(ro.y) == 2 * 25 and np.all(ro.follower == -1)
    assert np.array_equal(ro.y, np.stack([expert(o) for o in ro.obs]))  # label = expert leader(observation seen)
    assert np.array_equal(ro.x, features(ro.obs))
    mine = np.clip(student(ro.x), -1, 1).astype(np.float32)
    assert np.array_equal(ro.executed[ro.expert_acted], ro.y[ro.expert_acted])
    assert np.array_equal(ro.executed[~ro.expert_acted], mine[~ro.expert_acted])
    assert not ro.expert_acted.any() if beta == 0.0 else 0.2 < ro.expert_acted.mean() < 0.8
    # replay: the leader's executed actions and the PD followers (the `followers` spec) give the same states
    replay = formation_env.vector_env("paper-2", 2, max_cycles=25)
    pd = [controllers.make_policies("pd", single, leader="pd") for _ in range(2)]
    obs, _ = replay.reset(seed=300_000)
    for k in range(25):
        assert np.array_equal(obs["leader"].astype(np.float32), ro.obs[2 * k:2 * k + 2])
        followers = np.stack([[pd[e][f"follower_{j}"](obs["followers"][e, j - 1]) for j in (1, 2)] for e in (0, 1)])
        obs, *_ = replay.step({"leader": ro.executed[2 * k:2 * k + 2], "followers": followers})


def test_a_team_run_flies_as_distilled_team_and_its_leader_file_is_refused_as_a_follower(tmp_path):
    from click.testing import CliRunner

    from baselines.imitation.commands import imitate_command
    from baselines.imitation.team import LeaderStudentPolicy
    from baselines.training.features import LeaderFeatures

    out = tmp_path / "team"
    args = ["--expert", "pd", "--agent", "team", "--followers", "pd", "--iterations", "1", "--n-envs", "1",
            "--max-cycles", "15", "--epochs", "1", "--conditions", "nominal", "--net-arch", "8", "--out", str(out)]
    res = CliRunner().invoke(imitate_command, args)
    assert res.exit_code == 0, res.output
    assert json.loads((out / "team.json").read_text()) == {"followers": "pd", "follower_policy": None}
    env = formation_env.parallel_env("paper-2")
    policies = controllers.make_policies("distilled-team", env, str(out), leader="nmpc")  # own leader: not nmpc
    assert isinstance(policies["leader"], LeaderStudentPolicy)
    from stable_baselines3 import PPO

    model = PPO.load(out / "leader_policy.zip", device="cpu")
    obs, _ = env.reset(seed=3)
    x = LeaderFeatures(env.observation_layout("leader"))(obs["leader"])
    expected = np.clip(bc.numpy_actor(model)(x), -1, 1).astype(np.float32)
    assert np.array_equal(policies["leader"](obs["leader"]), expected)
    pd = controllers.make_policies("pd", env, leader="pd")
    assert np.array_equal(policies["follower_1"](obs["follower_1"]), pd["follower_1"](obs["follower_1"]))
    with pytest.raises(ValueError, match="leader policy, not a follower policy"):
        controllers.make_policies("distilled", env, str(out / "leader_policy.zip"), leader="pd")
    with pytest.raises(FileNotFoundError, match="leader_policy.zip"):
        controllers.make_policies("distilled-team", env, str(tmp_path), leader="pd")
    team_json = (out / "team.json").read_text()
    (out / "team.json").write_text("{not json")
    with pytest.raises(ValueError, match="team.json is not a team file"):
        controllers.make_policies("distilled-team", env, str(out), leader="pd")
    (out / "team.json").write_text(team_json)
    (out / "leader_policy.zip").write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(ValueError, match="leader_policy.zip is not a complete saved policy"):
        controllers.make_policies("distilled-team", env, str(out), leader="pd")


@pytest.mark.parametrize("args, message", [
    (["--agent", "team", "--algorithm", "bc"], "is distilled with --algorithm dagger"),
    (["--agent", "follower", "--followers", "pd"], "--followers is for --agent leader|team"),
    (["--agent", "leader", "--followers", "nosuch"], "unknown controller 'nosuch'"),
    (["--agent", "team", "--followers", "distilled:/no/such/policy.zip"], "no PPO policy at /no/such/policy.zip"),
    (["--agent", "team", "--features", "relative-leader"], "--features is the follower student's input"),
])
def test_imitate_rejects_a_team_it_cannot_build(tmp_path, args, message):
    from click.testing import CliRunner

    from baselines.imitation.commands import imitate_command

    res = CliRunner().invoke(imitate_command, [*args, "--expert", "pd", "--out", str(tmp_path / "run")])
    assert res.exit_code == 2 and message in res.output, res.output


def test_the_shipped_distilled_team_flies_the_formation_and_tracks_the_reference():
    """The shipped ``distilled-team`` (the NMPC leader distilled, beside the distilled followers) on two nominal
    evaluation starts: 200 steps (10 s) without a termination, every follower closing in on its slot, and the learned
    leader tracking eq. 19's reference velocity over the last 5 s within 1 cm/s."""
    pytest.importorskip("stable_baselines3")
    from baselines.imitation.team import LeaderStudentPolicy
    from baselines.rollout import run_episode

    env = formation_env.parallel_env("paper-2", max_cycles=200)
    policies = controllers.make_policies("distilled-team", env, leader="pd")
    assert isinstance(policies["leader"], LeaderStudentPolicy)
    for seed in (1_000_000, 1_000_003):
        trajectory = run_episode(env, policies, seed=seed)
        assert trajectory.termination_reason == "", (seed, trajectory.termination_reason)
        assert np.all(trajectory.formation_error[-1] < 0.5 * trajectory.formation_error[0]), seed
        assert np.max(trajectory.velocity_error[-100:, 0]) < 0.01, seed
