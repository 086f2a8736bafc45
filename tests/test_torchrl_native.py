"""The native batched TorchRL env (``formation_env.torchrl.FormationTorchRLEnv``): specs, identity with ``vector_env``
bit for bit (autoresets included), the global state, seeding, ``"_reset"`` autoresets, a collector run, bad input,
and that ``import formation_env`` loads no torch."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import formation_env

torch = pytest.importorskip("torch")
pytest.importorskip("torchrl")

from tensordict import TensorDict  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

from formation_env.torchrl import DEFAULT_INFOS, INFO_KEYS, FormationTorchRLEnv  # noqa: E402

E, M, SEED = 6, 2, 11


def _actions(steps: int, num_envs: int = E, m: int = M, scale: float = 1.0, seed: int = 1) -> list[dict]:
    rng = np.random.default_rng(seed)
    return [{"leader": rng.uniform(-scale, scale, (num_envs, 4)).astype(np.float32),
             "followers": rng.uniform(-scale, scale, (num_envs, m, 4)).astype(np.float32)} for _ in range(steps)]


def _replay(actions: list[dict]):
    """A TorchRL policy that writes ``actions[t]`` at step t."""
    it = iter(actions)

    def policy(td):
        a = next(it)
        td.set(("leader", "action"), torch.from_numpy(a["leader"]).unsqueeze(1))
        td.set(("follower", "action"), torch.from_numpy(a["followers"]))
        return td

    return policy


def _rollout(env: FormationTorchRLEnv, actions: list[dict]):
    return env.rollout(len(actions), policy=_replay(actions), break_when_any_done=False)


def test_import_formation_env_loads_no_torch():
    code = ("import sys, formation_env; v = formation_env.vector_env('paper-2', 2, seed=0); v.reset(); "
            "assert 'torch' not in sys.modules and 'torchrl' not in sys.modules, sorted(m for m in sys.modules "
            "if m.startswith('torch'))")
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize("infos", [DEFAULT_INFOS, "all", ()])
def test_check_env_specs(infos):
    check_env_specs(FormationTorchRLEnv("paper-2", 3, seed=0, infos=infos))


def test_specs_are_those_of_the_pettingzoo_wrapper():
    """Every key of ``PettingZooWrapper(parallel_env, return_state=True)``, with its class, dtype, bounds and shape
    (the batch dimension in front), and no other key (infos="all" adds only ``active``)."""
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper

    with pytest.warns(UserWarning, match="PettingZoo"):  # its tested-version note
        ref = PettingZooWrapper(formation_env.parallel_env("paper-2"), return_state=True)
    env = FormationTorchRLEnv("paper-2", 4, infos="all")
    for name in ("full_observation_spec", "full_action_spec", "full_reward_spec", "full_done_spec"):
        mine, theirs = getattr(env, name), getattr(ref, name)
        keys = set(theirs.keys(True, True))
        assert set(mine.keys(True, True)) - keys <= {("leader", "info", "active"), ("follower", "info", "active")}
        for key in keys:
            a, b = mine[key], theirs[key]
            assert type(a) is type(b), (key, type(a), type(b))
            assert a.dtype == b.dtype and a.shape == (4, *b.shape), (key, a.shape, b.shape)
            if hasattr(b, "space") and hasattr(b.space, "low"):
                assert torch.equal(a.space.low[0], b.space.low) and torch.equal(a.space.high[0], b.space.high), key
    assert env.group_map == ref.group_map


def test_rollout_equals_vector_env_bit_for_bit():
    """Same seeds, same actions (full-range: many episodes end): observations (the terminal ones in ``next`` where
    a formation ended, the next episode's first at the root of the following step), rewards, flags and infos."""
    actions = _actions(150)
    venv = formation_env.vector_env("paper-2", E, seed=SEED)
    obs0, infos0 = venv.reset()
    data = _rollout(FormationTorchRLEnv("paper-2", E, seed=SEED, infos="all"), actions)
    assert np.array_equal(data["leader", "observation"][:, 0, 0].numpy(), obs0["leader"])
    assert np.array_equal(data["follower", "info", "formation_error"][:, 0].numpy(),
                          infos0["formation_error"].astype(np.float32))
    ended = 0
    for t, a in enumerate(actions):
        obs, rewards, terminated, truncated, infos = venv.step(a)
        done = terminated | truncated
        ended += int(done.sum())
        final = {k: v.copy() for k, v in obs.items()}
        step_infos = dict(infos)
        if done.any():
            for k in final:
                final[k][done] = infos["final_obs"][k][done]
            step_infos = {k: np.where(done.reshape(-1, *[1] * (v.ndim - 1)), infos["final_info"][k], v)
                          for k, v in infos.items() if k in infos["final_info"]}
        nxt = data["next"][:, t]
        assert np.array_equal(nxt["leader", "observation"][:, 0].numpy(), final["leader"]), t
        assert np.array_equal(nxt["follower", "observation"].numpy(), final["followers"]), t
        assert np.array_equal(nxt["leader", "reward"][:, 0, 0].numpy(), rewards["leader"].astype(np.float32)), t
        assert np.array_equal(nxt["follower", "reward"][..., 0].numpy(), rewards["followers"].astype(np.float32)), t
        for key, flag in (("done", done), ("terminated", terminated), ("truncated", truncated)):
            assert np.array_equal(nxt[key][:, 0].numpy(), flag), (t, key)
            assert np.array_equal(nxt["follower", key][..., 0].numpy(), np.repeat(flag[:, None], M, 1)), (t, key)
            assert np.array_equal(nxt["leader", key][:, 0, 0].numpy(), flag), (t, key)
        for name in ("formation_error", "slot_error", "speed", "message_age", "action_clipped", "connected"):
            assert np.array_equal(nxt["follower", "info", name].numpy(), step_infos[name].astype(np.float32)), name
        assert np.array_equal(nxt["leader", "info", "formation_error"][:, 0].numpy(),
                              step_infos["leader_formation_error"].astype(np.float32))
        assert np.array_equal(nxt["leader", "info", "termination_reason"][:, 0].numpy(),
                              step_infos["termination_reason"].astype(np.float32))
        if t + 1 < len(actions):  # after the "_reset" autoreset: the next episodes' first observations
            assert np.array_equal(data["leader", "observation"][:, t + 1, 0].numpy(), obs["leader"]), t
            assert np.array_equal(data["follower", "observation"][:, t + 1].numpy(), obs["followers"]), t
            assert not data["done"][:, t + 1].any()
    assert ended >= E  # every formation ended at least once


def test_state_and_infos_equal_parallel_env():
    """The global state and the leader's infos of each formation's first episode equal ``parallel_env``'s (seeded
    SEED + e, same actions) at every step, the terminal one included."""
    actions = _actions(40, scale=0.6, seed=3)
    data = _rollout(FormationTorchRLEnv("paper-2", E, seed=SEED, infos="all"), actions)
    checked = 0
    for e in range(E):
        env = formation_env.parallel_env("paper-2")
        env.reset(seed=SEED + e)
        assert np.array_equal(data["state"][e, 0].numpy(), env.state())
        for t, a in enumerate(actions):
            step = {"leader": a["leader"][e], **{f"follower_{i + 1}": a["followers"][e, i] for i in range(M)}}
            _, _, _, _, infos = env.step(step)
            assert np.array_equal(data["next", "state"][e, t].numpy(), env.state(), equal_nan=True), (e, t)
            for name in INFO_KEYS[:-1]:
                assert data["next", "leader", "info", name][e, t, 0].item() == np.float32(infos["leader"][name]), \
                    (e, t, name)
            checked += 1
            if not env.agents:
                break
    assert checked > E


def test_seeding():
    actions = _actions(30)
    a = _rollout(FormationTorchRLEnv("paper-2", E, seed=SEED), actions)
    env = FormationTorchRLEnv("paper-2", E)
    assert env.set_seed(SEED) != SEED  # TorchRL's convention: the next seed to use
    b = _rollout(env, actions)
    c = _rollout(FormationTorchRLEnv("paper-2", E, seed=SEED + 100), actions)
    assert (a == b).all()
    assert not torch.equal(a["follower", "observation"], c["follower", "observation"])
    with pytest.raises(ValueError, match="seed"):
        env.set_seed(-1)


def test_partial_reset_restarts_only_the_masked_formations():
    env = FormationTorchRLEnv("paper-2", E, seed=SEED)
    td = _rollout(env, _actions(10, scale=0.0))[:, -1]["next"].clone()  # hovering: no episode ends
    assert np.array_equal(env.world.k, np.full(E, 10))
    mask = torch.zeros(E, 1, dtype=torch.bool)
    mask[[1, 4]] = True
    before = td.clone()
    td.set("_reset", mask)
    out = env.reset(td)
    assert (out["state"][[1, 4], -1] == 0).all()
    keep = [0, 2, 3, 5]
    assert torch.equal(out["follower", "observation"][keep], before["follower", "observation"][keep])
    assert not torch.equal(out["follower", "observation"][[1, 4]], before["follower", "observation"][[1, 4]])
    # the world restarted them: a step from here continues formations 0, 2, 3, 5 and starts 1, 4 afresh
    assert np.array_equal(env.world.k, np.where(mask[:, 0].numpy(), 0, 10))


def test_collector_with_a_multi_agent_policy():
    """A MAPPO-style collection: TorchRL's SyncDataCollector with a shared-parameter MultiAgentMLP actor per group
    over the env's own specs; frames and shapes as TorchRL's batched multi-agent envs give them."""
    from tensordict.nn import TensorDictModule, TensorDictSequential
    try:
        from torchrl.collectors import Collector  # torchrl >= 0.13 (SyncDataCollector before)
    except ImportError:
        from torchrl.collectors import SyncDataCollector as Collector
    from torchrl.modules import MultiAgentMLP

    env = FormationTorchRLEnv("paper-2", 4, seed=0)
    modules = []
    for group, n in (("leader", 1), ("follower", M)):
        dim = env.observation_spec[group, "observation"].shape[-1]
        net = torch.nn.Sequential(MultiAgentMLP(dim, 4, n_agents=n, centralised=False, share_params=True, depth=1,
                                                num_cells=16), torch.nn.Tanh())
        modules.append(TensorDictModule(net, in_keys=[(group, "observation")], out_keys=[(group, "action")]))
    collector = Collector(env, TensorDictSequential(*modules), frames_per_batch=4 * 20, total_frames=160)
    batches = list(collector)
    collector.shutdown()
    assert len(batches) == 2
    for batch in batches:
        assert batch.batch_size == (4, 20)
        assert batch["next", "follower", "reward"].shape == (4, 20, M, 1)
        assert batch["next", "state"].shape == (4, 20, (M + 1) * 13 + 4)
        assert torch.isfinite(batch["follower", "action"]).all() and (batch["follower", "action"].abs() <= 1).all()


def test_bad_input():
    with pytest.raises(ValueError, match="unknown info"):
        FormationTorchRLEnv("paper-2", 2, infos=("formation_error", "nope"))
    with pytest.raises(TypeError, match="no_such_option"):  # EnvConfig's check of the options
        FormationTorchRLEnv("paper-2", 2, no_such_option=1)
    env = FormationTorchRLEnv("paper-2", 2, seed=0)
    td = env.rand_action(env.reset())
    td["follower", "action"][1, 0, 2] = float("nan")
    with pytest.raises(ValueError, match="formation 1, follower_1"):
        env.step(td)
    td = env.rand_action(env.reset())
    td.set("_step", torch.tensor([True, False]))
    with pytest.raises(ValueError, match="partial"):
        env._step(td)


def test_conditions_are_options():
    """A suite condition's options reach the world (the true plant: wind), and change the flight."""
    actions = _actions(20, num_envs=2, scale=0.05)
    nominal = _rollout(FormationTorchRLEnv("paper-2", 2, seed=0), actions)
    windy_env = FormationTorchRLEnv("paper-2", 2, seed=0, wind_force=(0.5, 0.0, 0.0))
    assert windy_env.world.plant.wind
    windy = _rollout(windy_env, actions)
    assert not torch.equal(nominal["next", "state"], windy["next", "state"])
    assert isinstance(windy, TensorDict)
