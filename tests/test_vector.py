"""formation_env.vector_env: shapes, SAME_STEP autoreset, bit-identity with parallel_env, bad input, follower view."""

import gc
import pickle
import weakref

import gymnasium
import numpy as np
import pytest

import formation_env
from formation_env.termination import TERMINATION_REASONS

NOISY = dict(range_noise_std=0.01, bearing_noise_std=0.01, message_loss=0.3, message_delay=1)


def random_actions(rng, e, m, scale):
    return {"leader": rng.uniform(-scale, scale, (e, 4)).astype(np.float32),
            "followers": rng.uniform(-scale, scale, (e, m, 4)).astype(np.float32)}


def test_shapes_dtypes_and_spaces():
    venv = formation_env.vector_env("paper-5", 4, seed=0)
    obs, infos = venv.reset()
    n_l = venv.observation_layout("leader").size
    n_f = venv.observation_layout("followers").size
    assert obs["leader"].shape == (4, n_l) and obs["followers"].shape == (4, 5, n_f)
    assert obs["leader"].dtype == obs["followers"].dtype == np.float32
    assert venv.observation_space.contains(obs)
    obs, rewards, terminated, truncated, infos = venv.step(random_actions(np.random.default_rng(0), 4, 5, 0.05))
    assert rewards["leader"].shape == (4,) and rewards["followers"].shape == (4, 5)
    assert terminated.dtype == truncated.dtype == bool and terminated.shape == truncated.shape == (4,)
    assert infos["formation_error"].shape == (4, 5) and infos["leader_formation_error"].shape == (4,)
    assert infos["termination_reason"].dtype.kind == "i"
    assert all(isinstance(v, np.ndarray) and v.dtype.kind in "fiub" for v in infos.values())  # every info numeric
    assert venv.metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.SAME_STEP


def _compare_step(ref_out, vec_out, e, m):
    obs, rew, term, trunc, info = ref_out
    v_obs, v_rew, v_term, v_trunc, v_info = vec_out
    assert obs["leader"].tobytes() == v_obs["leader"][e].tobytes()
    assert np.stack([obs[f"follower_{i}"] for i in range(1, m + 1)]).tobytes() == v_obs["followers"][e].tobytes()
    assert np.float64(rew["leader"]) == v_rew["leader"][e]
    assert np.array([rew[f"follower_{i}"] for i in range(1, m + 1)]).tobytes() == v_rew["followers"][e].tobytes()
    assert term["leader"] == v_term[e] and trunc["leader"] == v_trunc[e]
    assert [info[f"follower_{i}"]["formation_error"] for i in range(1, m + 1)] == v_info["formation_error"][e].tolist()
    assert info["leader"]["termination_reason"] == v_info["termination_reason"][e]


def test_formation_e_flies_like_parallel_env_seeded_s_plus_e_across_autoresets():
    e_count, m, seed = 3, 5, 40
    kw = dict(max_cycles=25, **NOISY)
    venv = formation_env.vector_env("paper-5", e_count, seed=seed, **kw)
    refs = [formation_env.parallel_env("paper-5", **kw) for _ in range(e_count)]
    v_obs, v_info = venv.reset()
    for e, ref in enumerate(refs):
        obs, info = ref.reset(seed=seed + e)
        assert obs["leader"].tobytes() == v_obs["leader"][e].tobytes()
        assert info["follower_3"]["message_age"] == v_info["message_age"][e, 2]
    rng = np.random.default_rng(0)
    resets = [0] * e_count
    saw_termination = saw_truncation = False
    gentle = np.array([0.02, 0.3, 0.3])[:, None]  # formation 0 flies gently to its time limits, the others crash
    for _ in range(80):
        actions = random_actions(rng, e_count, m, 1.0)
        actions = {"leader": actions["leader"] * gentle, "followers": actions["followers"] * gentle[:, :, None]}
        out = venv.step(actions)
        for e, ref in enumerate(refs):
            ref_out = ref.step({"leader": actions["leader"][e],
                                **{f"follower_{i}": actions["followers"][e, i - 1] for i in range(1, m + 1)}})
            if ref.agents:
                _compare_step(ref_out, out, e, m)
                continue
            # the formation ended: the step's values are in final_obs / final_info, the rows hold the next episode
            assert out[4]["_final_obs"][e]
            final = (out[4]["final_obs"], out[1], out[2], out[3], out[4]["final_info"])
            _compare_step(ref_out, final, e, m)
            saw_termination |= bool(ref_out[2]["leader"])
            saw_truncation |= bool(ref_out[3]["leader"])
            obs, info = ref.reset()
            resets[e] += 1
            assert obs["leader"].tobytes() == out[0]["leader"][e].tobytes()
            followers = np.stack([obs[f"follower_{i}"] for i in range(1, m + 1)])
            assert followers.tobytes() == out[0]["followers"][e].tobytes()
            assert out[4]["termination_reason"][e] == 0 and out[4]["formation_error"][e].tolist() == [
                info[f"follower_{i}"]["formation_error"] for i in range(1, m + 1)]
        assert np.array_equal(venv.true_states()[0], refs[0].true_states())
    assert min(resets) >= 1 and saw_termination and saw_truncation  # autoresets after a time limit and a crash


def test_final_obs_only_in_steps_that_end_a_formation():
    venv = formation_env.vector_env("paper-2", 2, max_cycles=3, seed=1)
    venv.reset()
    hover = {"leader": np.zeros((2, 4)), "followers": np.zeros((2, 2, 4))}
    for _ in range(2):
        *_, infos = venv.step(hover)
        assert "final_obs" not in infos
    obs, _, terminated, truncated, infos = venv.step(hover)
    assert truncated.all() and not terminated.any() and infos["_final_obs"].all()
    assert not np.array_equal(infos["final_obs"]["leader"], obs["leader"])  # obs is the next episode's first
    assert np.array_equal(venv.elapsed_steps, [0, 0])
    *_, infos = venv.step(hover)
    venv.world.states[1, 1, 10] = np.nan  # formation 1 only ends (non-finite) in the next step
    _, rewards, terminated, _, infos = venv.step(hover)
    assert terminated.tolist() == [False, True] and infos["_final_obs"].tolist() == [False, True]
    assert np.all(infos["final_obs"]["followers"][0] == 0) and np.any(infos["final_obs"]["followers"][1] != 0)
    assert infos["final_info"]["termination_reason"].tolist() == [0, 3] and infos["termination_reason"][1] == 0
    assert rewards["leader"][1] == -1000.0  # the crash penalty


def test_seeds_constructor_reset_and_list():
    a = formation_env.vector_env("paper-2", 3, seed=7)
    b = formation_env.vector_env("paper-2", 3)
    c = formation_env.vector_env("paper-2", 3)
    oa, _ = a.reset()
    ob, _ = b.reset(seed=7)
    oc, _ = c.reset(seed=[7, 8, 9])
    assert oa["followers"].tobytes() == ob["followers"].tobytes() == oc["followers"].tobytes()
    with pytest.raises(ValueError, match="seed"):
        c.reset(seed=[1, 2])
    with pytest.raises(ValueError, match="num_envs"):
        formation_env.vector_env("paper-2", 0)


def _snapshot(venv):
    w = venv.world
    return pickle.dumps((w.states, w.k, w.history, w.head, w.received, w.age,
                         [r.bit_generator.state for r in w.rngs], w.leader_obs, w.follower_obs))


@pytest.mark.parametrize("mutate, match", [
    (lambda a: a["followers"].__setitem__((1, 0, 2), np.nan), "formation 1, follower_1.*not finite"),
    (lambda a: a["leader"].__setitem__((0, 0), np.inf), "formation 0, leader.*not finite"),
    (lambda a: a.update(followers=np.zeros((2, 2, 3))), "followers.*shape"),
    (lambda a: a.update(leader=np.zeros((4,))), "leader.*shape"),
    (lambda a: a.update(leader=np.full((2, 4), "x")), "leader.*dtype"),
    (lambda a: a.pop("leader"), "exactly the keys"),
    (lambda a: a.update(extra=np.zeros(1)), "exactly the keys"),
])
def test_bad_actions_raise_and_leave_the_world_unchanged(mutate, match):
    venv = formation_env.vector_env("paper-2", 2, seed=0, message_loss=0.3, range_noise_std=0.01)
    venv.reset()
    before = _snapshot(venv)
    actions = {"leader": np.zeros((2, 4)), "followers": np.zeros((2, 2, 4))}
    mutate(actions)
    with pytest.raises(ValueError, match=match):
        venv.step(actions)
    assert _snapshot(venv) == before
    venv.step({"leader": np.zeros((2, 4)), "followers": np.zeros((2, 2, 4))})  # still usable


def test_step_before_reset_and_clipping_flag():
    venv = formation_env.vector_env("paper-2", 2)
    with pytest.raises(RuntimeError, match="before reset"):
        venv.step({"leader": np.zeros((2, 4)), "followers": np.zeros((2, 2, 4))})
    venv.reset(seed=0)
    followers = np.zeros((2, 2, 4))
    followers[1, 0, 0] = 3.0
    *_, infos = venv.step({"leader": np.zeros((2, 4)), "followers": followers})
    assert infos["action_clipped"].tolist() == [[False, False], [True, False]]


def test_follower_view_is_a_gymnasium_vector_env_matching_the_vector_env():
    fv = formation_env.follower_vector_env("paper-5", 3, max_cycles=10, seed=2)
    ref = formation_env.vector_env("paper-5", 3, max_cycles=10, seed=2)
    assert isinstance(fv, gymnasium.vector.VectorEnv) and fv.num_envs == 15
    obs, infos = fv.reset()
    r_obs, _ = ref.reset()
    assert obs.shape == (15, fv.single_observation_space.shape[0]) and fv.observation_space.contains(obs)
    assert obs.tobytes() == r_obs["followers"].tobytes()
    rng = np.random.default_rng(3)
    for k in range(12):
        a = rng.uniform(-0.05, 0.05, (15, 4)).astype(np.float32)
        obs, rew, term, trunc, infos = fv.step(a)
        r = ref.step({"leader": np.zeros((3, 4)), "followers": a.reshape(3, 5, 4)})
        assert obs.tobytes() == r[0]["followers"].tobytes() and rew.tobytes() == r[1]["followers"].tobytes()
        assert np.array_equal(term, np.repeat(r[2], 5)) and np.array_equal(trunc, np.repeat(r[3], 5))
        assert all(v.shape[0] == 15 for key, v in infos.items() if key != "final_info")
        assert ("final_obs" in infos) == (k == 9) == trunc.all()  # the time limit of 10 steps, all together
        if k == 9:
            assert infos["final_obs"].tobytes() == r[4]["final_obs"]["followers"].tobytes()
            assert infos["_final_obs"].shape == (15,) and infos["final_info"]["formation_error"].shape == (15,)
    with pytest.raises(ValueError, match="shape"):
        fv.step(np.zeros((3, 4)))


def test_termination_names_exported():
    assert formation_env.TERMINATION_REASONS == TERMINATION_REASONS
    assert [formation_env.termination_name(c) for c in range(6)] == ["", "flipped", "collision", "non_finite_state",
                                                                    "state_out_of_bounds", "disconnected"]
    with pytest.raises(ValueError, match="unknown termination code"):
        formation_env.termination_name(9)


def test_env_instances_are_freed():
    refs = []
    for _ in range(20):
        env = formation_env.parallel_env("paper-2")
        env.reset(seed=0)
        env.observation_space("follower_1")
        env.action_space("leader")
        refs.append(weakref.ref(env))
        del env
    gc.collect()
    assert sum(r() is not None for r in refs) == 0


def test_render_accepts_and_ignores_a_mode_argument():
    env = formation_env.parallel_env("paper-2", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render("human")  # the env's own mode wins
    assert frame.dtype == np.uint8 and frame.ndim == 3
    env.close()
    assert TERMINATION_REASONS[0] == ""


def test_observation_bounds_are_finite_where_known_and_hold_under_noise_and_loss():
    env = formation_env.parallel_env("paper-5", max_cycles=40, range_noise_std=0.5, message_loss=0.9,
                                     message_delay=2)
    r = env.scenario.sensing_radius
    for agent in ("leader", "follower_1"):
        space, layout = env.observation_space(agent), env.observation_layout(agent)
        for name, sl in layout.slices.items():
            if name.startswith(("d_", "beta", "visible", "message_age", "chi_hat", "v_hat", "w_v_hat", "q", "w_q")):
                assert np.all(np.isfinite(space.low[sl])) and np.all(np.isfinite(space.high[sl])), (agent, name)
            if name.startswith("d_"):
                assert space.low[sl].tolist() == [0.0] and space.high[sl].tolist() == [np.float32(r)]
            if name == "message_age":
                assert space.high[sl].tolist() == [42.0]  # max_cycles + delay
    obs, _ = env.reset(seed=0)
    saw_clamped = False
    while env.agents:
        for agent, o in obs.items():
            assert env.observation_space(agent).contains(o), agent
        saw_clamped |= bool(np.any(env.observation_layout("leader").get(obs["leader"], "d_LF1") == np.float32(r)))
        obs, *_ = env.step({a: np.zeros(4, np.float32) for a in env.agents})
    assert saw_clamped  # noise pushed a reading past r: it reads r, inside the space
    venv = formation_env.vector_env("paper-5", 3, seed=0, range_noise_std=0.5)
    v_obs, _ = venv.reset()
    assert venv.observation_space.contains(v_obs)


def test_follower_view_works_with_gymnasium_vector_wrappers():
    fv = formation_env.follower_vector_env("paper-2", 4, max_cycles=5, seed=0)
    env = gymnasium.wrappers.vector.RecordEpisodeStatistics(fv)
    env.reset()
    for _ in range(5):
        *_, info = env.step(np.zeros((8, 4), np.float32))
    assert info["episode"]["l"].tolist() == [5] * 8 and np.all(info["episode"]["r"] < 0)


def test_parallel_env_termination_reason_is_an_int_that_reads_as_its_name():
    import json

    from formation_env import dynamics as dyn
    from formation_env.termination import TerminationCode

    env = formation_env.parallel_env("paper-2")
    states = np.tile(dyn.hover_state(), (3, 1))
    states[1, dyn.POS] = [0, 0.35, 0]  # closing at 2 m/s: closer than collision_distance after one step
    states[1, dyn.VEL] = [0, -2.0, 0]
    states[2, dyn.POS] = [0, -1, 0]
    env.reset(seed=0, options={"initial_states": states})
    *_, infos = env.step({a: np.zeros(4, np.float32) for a in env.agents})
    code = infos["leader"]["termination_reason"]
    assert isinstance(code, int) and isinstance(code, TerminationCode) and code == 2 and code.name == "collision"
    assert f"{code}" == "collision" and f"{code:d}" == "2" and f"{code:10s}" == "collision "
    assert str(code) == "collision" and code != "collision" and "collision" not in {code} and 2 in {code}
    assert json.dumps(code) == "2" and np.asarray([code]).dtype.kind == "i"
    obs, infos = env.reset(seed=0)
    assert infos["leader"]["termination_reason"] == 0 and not infos["leader"]["termination_reason"]


def _outputs_bytes(out):
    """Every array of a step's outputs (obs, rewards, flags, infos incl. final_obs / final_info) as bytes, by key."""
    obs, rewards, terminated, truncated, infos = out
    flat = {f"obs/{k}": v for k, v in obs.items()} | {f"rew/{k}": v for k, v in rewards.items()}
    flat |= {"terminated": terminated, "truncated": truncated}
    for key, value in infos.items():
        if isinstance(value, dict):
            flat |= {f"{key}/{k}": v for k, v in value.items()}
        else:
            flat[key] = value
    return {key: (np.asarray(v).dtype.str, np.asarray(v).tobytes()) for key, v in flat.items()}


@pytest.mark.parametrize("options", [NOISY, dict(failure_follower=1, failure_time=0.5, wind_force=(0.1, 0.0, 0.0))])
def test_copy_false_flies_bit_for_bit_like_copy_true_and_reuses_its_buffers(options):
    kw = dict(max_cycles=20, seed=3, **options)
    fresh = formation_env.vector_env("paper-2", 3, **kw)
    reused = formation_env.vector_env("paper-2", 3, copy=False, **kw)
    first_fresh, first_reused = fresh.reset(), reused.reset()
    assert [np.asarray(v).tobytes() for v in first_fresh[1].values()] == [
        np.asarray(v).tobytes() for v in first_reused[1].values()]
    kept = first_fresh[0]["followers"].copy()
    rng = np.random.default_rng(1)
    ended = 0
    previous = None
    for _ in range(45):
        actions = random_actions(rng, 3, 2, 0.4)
        out_fresh, out_reused = fresh.step(actions), reused.step(actions)
        assert _outputs_bytes(out_fresh) == _outputs_bytes(out_reused)
        ended += int(out_fresh[2].sum() + out_fresh[3].sum())
        if previous is not None:  # copy=False hands out the same buffers every step
            assert out_reused[0]["followers"] is previous[0]["followers"]
            assert out_reused[1]["leader"] is previous[1]["leader"] and out_reused[2] is previous[2]
            assert out_reused[4]["formation_error"] is previous[4]["formation_error"]
        previous = out_reused
    assert ended >= 3  # autoresets (time limit and crashes) were compared
    assert first_fresh[0]["followers"].tobytes() == kept.tobytes()  # copy=True arrays keep their values


def test_copy_false_bad_actions_leave_the_last_outputs_unchanged():
    venv = formation_env.vector_env("paper-2", 2, seed=0, copy=False)
    venv.reset()
    followers = np.zeros((2, 2, 4))
    followers[0, 1, 0] = 2.0
    _, rewards, _, _, infos = venv.step({"leader": np.zeros((2, 4)), "followers": followers})
    before = (_snapshot(venv), infos["action_clipped"].tobytes(), rewards["followers"].tobytes())
    followers[1, 1, 3] = np.nan
    with pytest.raises(ValueError, match="formation 1, follower_2.*not finite"):
        venv.step({"leader": np.zeros((2, 4)), "followers": followers})
    assert (_snapshot(venv), infos["action_clipped"].tobytes(), rewards["followers"].tobytes()) == before
    assert infos["action_clipped"].tolist() == [[False, True], [False, False]]


def test_actions_of_any_real_dtype_and_layout_fly_alike():
    runs = []
    for leader_dtype, follower_dtype, contiguous in ((np.float64, np.float64, True), (np.int64, np.float32, True),
                                                     (np.float32, np.float32, False)):
        venv = formation_env.vector_env("paper-2", 2, seed=5)
        venv.reset()
        followers = np.full((2, 4, 2), 0.5, dtype=follower_dtype).transpose(0, 2, 1)  # (2, 2, 4), not contiguous
        if contiguous:
            followers = np.ascontiguousarray(followers)
        assert followers.flags.c_contiguous == contiguous
        leader = np.ones((2, 4), dtype=leader_dtype)
        runs.append(_outputs_bytes(venv.step({"leader": leader, "followers": followers})))
    assert runs[0] == runs[1] == runs[2]


@pytest.mark.parametrize("copy", [True, False])
def test_action_clipped_after_an_autoreset_belongs_to_the_new_episode(copy):
    """The step that ends a formation clipped its actions (final_info says so); the returned rows are the first of
    the next episode, in which nothing was clipped yet, in both buffer modes."""
    venv = formation_env.vector_env("paper-2", 2, max_cycles=2, seed=3, copy=copy)
    venv.reset()
    inside = {"leader": np.zeros((2, 4)), "followers": np.zeros((2, 2, 4))}
    outside = {"leader": np.full((2, 4), 0.0), "followers": np.zeros((2, 2, 4))}
    outside["leader"][:, 0] = 1.5  # formation 0's and 1's leaders beyond the box
    outside["followers"][1, 0, 3] = -2.0  # and formation 1's follower_1
    *_, infos = venv.step(inside)
    assert not infos["leader_action_clipped"].any()
    _, _, _, truncated, infos = venv.step(outside)
    assert truncated.all()
    assert infos["final_info"]["leader_action_clipped"].tolist() == [True, True]
    assert infos["final_info"]["action_clipped"].tolist() == [[False, False], [True, False]]
    assert infos["leader_action_clipped"].tolist() == [False, False]
    assert infos["action_clipped"].tolist() == [[False, False], [False, False]]
