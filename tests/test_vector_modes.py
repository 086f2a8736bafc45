"""vector_env / follower view: the NEXT_STEP autoreset mode (same episodes as SAME_STEP), Gymnasium's observation
wrappers over the view, and rendering (a Sequence of frames, RecordVideo)."""

import sys
import types

import gymnasium
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import formation_env

NOISY = dict(range_noise_std=0.01, bearing_noise_std=0.01, message_loss=0.3, message_delay=1)
CONDITIONS = {
    "nominal": {},
    "noisy": NOISY,
    "plant": dict(airframe_spread=0.2, wind_gust_std=0.3, motor_lag=0.05, reference_path="random", random_start=True,
                  **NOISY),
    "failure": dict(failure_follower=1, failure_time=0.3, ground=True, **NOISY),
}


def _action_tables(e_count, m, n, seed):
    """Per formation, the actions of its n first transitions: (n, M + 1, 4), some large enough to crash."""
    rng = np.random.default_rng(seed)
    return rng.uniform(-1.0, 1.0, (e_count, n, m + 1, 4)).astype(np.float32) * rng.choice([0.05, 1.0], (e_count, n,
                                                                                                         1, 1))


def _row(tree, e):
    """Row e of every array (SAME_STEP's final_obs / final_info are compared where they are delivered)."""
    return {k: np.asarray(v[e]).tobytes() for k, v in tree.items() if not k.lstrip("_").startswith("final")}


def _same_step_transitions(venv, tables, n):
    """Per formation, its n first transitions (obs, action, reward, next obs, flags, infos) in SAME_STEP."""
    e_count = venv.num_envs
    obs, infos = venv.reset()
    current = [(_row(obs, e), _row(infos, e)) for e in range(e_count)]
    counts, out = [0] * e_count, [[] for _ in range(e_count)]
    while min(counts) < n:
        a = np.stack([tables[e, min(counts[e], n - 1)] for e in range(e_count)])
        obs, rew, term, trunc, infos = venv.step({"leader": a[:, 0], "followers": a[:, 1:]})
        for e in range(e_count):
            done = term[e] or trunc[e]
            nxt = (_row(infos["final_obs"], e), _row(infos["final_info"], e)) if done else (_row(obs, e),
                                                                                              _row(infos, e))
            out[e].append((current[e], a[e].tobytes(), _row(rew, e), nxt, bool(term[e]), bool(trunc[e])))
            counts[e] += 1
            current[e] = (_row(obs, e), _row(infos, e))
    return [t[:n] for t in out]


def _next_step_transitions(venv, tables, n):
    """The same in NEXT_STEP: the step after a done returns the reset with reward 0 and no flags, and ignores the
    formation's actions (given large here: they must not count, nor read as clipped)."""
    e_count = venv.num_envs
    obs, infos = venv.reset()
    current = [(_row(obs, e), _row(infos, e)) for e in range(e_count)]
    counts, out = [0] * e_count, [[] for _ in range(e_count)]
    pending = np.zeros(e_count, dtype=bool)
    while min(counts) < n:
        a = np.stack([tables[e, min(counts[e], n - 1)] for e in range(e_count)])
        a[pending] = 7.5  # ignored
        obs, rew, term, trunc, infos = venv.step({"leader": a[:, 0], "followers": a[:, 1:]})
        assert "final_obs" not in infos
        for e in range(e_count):
            if pending[e]:
                assert not term[e] and not trunc[e] and rew["leader"][e] == 0 and np.all(rew["followers"][e] == 0)
                assert not infos["action_clipped"][e].any() and not infos["leader_action_clipped"][e]
                assert venv.elapsed_steps[e] == 0
            else:
                out[e].append((current[e], a[e].tobytes(), _row(rew, e), (_row(obs, e), _row(infos, e)),
                               bool(term[e]), bool(trunc[e])))
                counts[e] += 1
            current[e] = (_row(obs, e), _row(infos, e))
        pending = term | trunc
    return [t[:n] for t in out]


@pytest.mark.parametrize("condition", sorted(CONDITIONS))
@pytest.mark.parametrize("copy", [True, False])
def test_next_step_flies_the_same_episodes_as_same_step(condition, copy):
    e_count, m, n = 4, 2, 40
    kw = dict(max_cycles=9, seed=11, copy=copy, **CONDITIONS[condition])
    tables = _action_tables(e_count, m, n, seed=5)
    same = _same_step_transitions(formation_env.vector_env("paper-2", e_count, **kw), tables, n)
    venv = formation_env.vector_env("paper-2", e_count, autoreset_mode="next_step", **kw)
    nxt = _next_step_transitions(venv, tables, n)
    ends = sum(t[4] or t[5] for ts in same for t in ts)
    crashes = sum(t[4] for ts in same for t in ts)
    assert ends >= 4 * e_count and crashes >= 1  # many autoresets, and crashes as well as time limits
    for e in range(e_count):
        for i, (a, b) in enumerate(zip(same[e], nxt[e], strict=True)):
            assert a == b, (condition, e, i)


def test_same_step_autoreset_reports_the_team_of_the_new_episode():
    venv = formation_env.vector_env("paper-2", 2, max_cycles=4, seed=0, failure_follower=1, failure_time=0.1)
    venv.reset()
    hover = {"leader": np.zeros((2, 4)), "followers": np.zeros((2, 2, 4))}
    for _ in range(4):
        *_, trunc, infos = venv.step(hover)
    assert trunc.all()
    assert not infos["final_info"]["active"][:, 0].any()  # the ended episodes: follower_1 had failed
    assert infos["active"].all() and not infos["failed"].any()  # the rows of the new episodes: all in the team


def test_next_step_metadata_and_the_final_state_stays_until_the_next_step():
    venv = formation_env.vector_env("paper-2", 2, max_cycles=3, seed=0, autoreset_mode="next_step")
    assert venv.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    assert formation_env.vector_env("paper-2", 2).metadata["autoreset_mode"] is AutoresetMode.SAME_STEP
    assert type(venv).metadata["autoreset_mode"] is AutoresetMode.SAME_STEP  # the class default is untouched
    venv.reset()
    zero = {"leader": np.zeros((2, 4), np.float32), "followers": np.zeros((2, 2, 4), np.float32)}
    for _ in range(3):
        obs, _, _, trunc, _ = venv.step(zero)
    assert trunc.all() and venv.elapsed_steps.tolist() == [3, 3]  # the final state, not yet reset
    final = venv.true_states()
    obs2, rew, term, trunc, _ = venv.step(zero)
    assert not trunc.any() and not term.any() and venv.elapsed_steps.tolist() == [0, 0]
    assert not np.array_equal(final, venv.true_states())
    for mode in ("next_step", "NextStep", AutoresetMode.NEXT_STEP):
        assert formation_env.vector_env("paper-2", 1, autoreset_mode=mode).autoreset_mode is AutoresetMode.NEXT_STEP
    for bad in ("disabled", AutoresetMode.DISABLED, "nextstep", 1):
        with pytest.raises(ValueError, match="autoreset_mode"):
            formation_env.vector_env("paper-2", 1, autoreset_mode=bad)


def test_next_step_reset_clears_a_pending_autoreset():
    venv = formation_env.vector_env("paper-2", 2, max_cycles=2, seed=0, autoreset_mode="next_step")
    zero = {"leader": np.zeros((2, 4), np.float32), "followers": np.zeros((2, 2, 4), np.float32)}
    venv.reset()
    venv.step(zero)
    *_, trunc, _ = venv.step(zero)
    assert trunc.all()
    venv.reset(seed=0)
    _, rew, _, _, _ = venv.step(zero)  # a real step of the new episodes, not an autoreset
    assert venv.elapsed_steps.tolist() == [1, 1] and np.all(rew["leader"] != 0)


def test_normalize_observation_over_the_next_step_view_runs_on_the_same_episodes():
    e_count, m = 3, 2
    kw = dict(max_cycles=6, seed=4, **NOISY)
    base = formation_env.follower_vector_env("paper-2", e_count, autoreset_mode="next_step", **kw)
    assert base.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    env = gymnasium.wrappers.vector.NormalizeObservation(base)
    obs, _ = env.reset()
    rms = env.obs_rms
    raw_obs, _ = formation_env.follower_vector_env("paper-2", e_count, autoreset_mode="next_step", **kw).reset()
    assert rms.count > 1 and np.allclose(obs, (raw_obs - rms.mean) / np.sqrt(rms.var + env.epsilon), atol=1e-5)
    # the episodes under the wrapper: the view's, which are SAME_STEP's (above); here, against a second unwrapped
    # NEXT_STEP view and the SAME_STEP view's transitions, step by step
    ref = formation_env.follower_vector_env("paper-2", e_count, autoreset_mode="next_step", **kw)
    same = formation_env.follower_vector_env("paper-2", e_count, **kw)
    ref.reset()
    same_obs, _ = same.reset()
    rng = np.random.default_rng(0)
    pending = np.zeros(e_count * m, dtype=bool)
    for _ in range(20):
        a = rng.uniform(-0.05, 0.05, (e_count * m, 4)).astype(np.float32)
        obs, rew, term, trunc, info = env.step(a)
        r_obs, r_rew, r_term, r_trunc, _ = ref.step(a)
        assert np.allclose(obs, (r_obs - env.obs_rms.mean) / np.sqrt(env.obs_rms.var + env.epsilon), atol=1e-5)
        assert rew.tobytes() == r_rew.tobytes() and np.array_equal(term, r_term) and np.array_equal(trunc, r_trunc)
        if pending.any():  # the autoreset step: the obs SAME_STEP returned with the done
            assert pending.all() and np.all(r_rew == 0) and r_obs.tobytes() == same_obs.tobytes()
        else:
            s_obs, s_rew, s_term, s_trunc, s_info = same.step(a)
            assert s_rew.tobytes() == r_rew.tobytes() and np.array_equal(s_term | s_trunc, r_term | r_trunc)
            delivered = s_info["final_obs"] if (s_term | s_trunc).any() else s_obs
            assert delivered.tobytes() == r_obs.tobytes()
            same_obs = s_obs
        pending = r_term | r_trunc
    assert env.obs_rms.count > 20


def test_observation_wrappers_accept_the_next_step_view_and_refuse_same_step():
    kw = dict(max_cycles=4, seed=1)
    view = formation_env.follower_vector_env("paper-2", 2, autoreset_mode="next_step", **kw)
    n = view.single_observation_space.shape[0]
    wrapped = gymnasium.wrappers.vector.FlattenObservation(
        gymnasium.wrappers.vector.DtypeObservation(
            gymnasium.wrappers.vector.TransformObservation(view, lambda o: 2.0 * o, view.observation_space),
            np.float64))
    obs, _ = wrapped.reset()
    raw, _ = formation_env.follower_vector_env("paper-2", 2, autoreset_mode="next_step", **kw).reset()
    assert obs.dtype == np.float64 and obs.shape == (4, n) and np.array_equal(obs, 2.0 * raw.astype(np.float64))
    for _ in range(6):
        obs, *_ = wrapped.step(np.zeros((4, 4), np.float32))
        assert obs.shape == (4, n)
    same = formation_env.follower_vector_env("paper-2", 2, **kw)
    with pytest.raises((AssertionError, ValueError)):  # Gymnasium's own check (1.2: assert, 1.4: ValueError)
        gymnasium.wrappers.vector.NormalizeObservation(same)


def test_cleanrl_style_loop_over_the_next_step_view():
    """The loop CleanRL's ppo_continuous_action.py runs: wrappers, then obs/reward/done buffers per step, the
    episode statistics from RecordEpisodeStatistics."""
    view = formation_env.follower_vector_env("paper-2", 2, max_cycles=5, seed=0, autoreset_mode="next_step")
    envs = gymnasium.wrappers.vector.RecordEpisodeStatistics(view)
    envs = gymnasium.wrappers.vector.ClipAction(envs)
    envs = gymnasium.wrappers.vector.NormalizeObservation(envs)
    envs = gymnasium.wrappers.vector.NormalizeReward(envs, gamma=0.99)
    obs, _ = envs.reset(seed=0)
    rng = np.random.default_rng(0)
    lengths = []
    for _ in range(18):
        actions = rng.uniform(-0.05, 0.05, (4, 4))
        actions[0, 1] = 3.0  # clipped by ClipAction to the box
        obs, reward, term, trunc, infos = envs.step(actions)
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(reward))
        if "episode" in infos:
            lengths += infos["episode"]["l"][infos["_episode"]].tolist()
    assert lengths and set(lengths) == {5}  # every episode 5 steps: the autoreset step is not counted


# ------------------------------------------------------------------ rendering


def test_render_returns_a_frame_sequence_drawn_on_read():
    pytest.importorskip("matplotlib")
    venv = formation_env.vector_env("paper-2", 3, max_cycles=5, seed=0, render_mode="rgb_array")
    assert "rgb_array" in venv.metadata["render_modes"] and venv.metadata["render_fps"] > 0
    with pytest.raises(RuntimeError, match="reset"):
        venv.render()
    venv.reset()
    frames = venv.render()
    assert len(frames) == 3 and venv._renderer._renderers == {}  # nothing drawn yet
    frame = frames[0]
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert list(venv._renderer._renderers) == [0] and frames[0] is frame  # drawn once
    # formation 0 drawn like parallel_env's render of the same state
    env = formation_env.parallel_env("paper-2", max_cycles=5, render_mode="rgb_array")
    env.reset(seed=0)
    assert np.array_equal(env.render(), frame)
    frames_view = venv.follower_view().render()
    assert len(frames_view) == 6 and frames_view[2] is frames_view[3] and frames_view[-1] is frames_view[5]
    assert not np.array_equal(frames_view[0], frames_view[2])  # other formations, other starts
    with pytest.raises(IndexError):
        frames_view[6]
    assert formation_env.vector_env("paper-2", 1).render() is None  # no render mode: a warning, no frames
    with pytest.raises(ValueError, match="render_mode"):
        formation_env.vector_env("paper-2", 1, render_mode="human")
    venv.close()


def test_render_frames_follow_the_episode_of_each_formation():
    pytest.importorskip("matplotlib")
    venv = formation_env.vector_env("paper-2", 2, max_cycles=3, seed=0, render_mode="rgb_array",
                                    autoreset_mode="next_step")
    env = formation_env.parallel_env("paper-2", max_cycles=3, render_mode="rgb_array")
    venv.reset()
    obs, _ = env.reset(seed=0)
    assert np.array_equal(venv.render()[0], env.render())
    zero = {"leader": np.zeros((2, 4), np.float32), "followers": np.zeros((2, 2, 4), np.float32)}
    for _ in range(3):
        venv.step(zero)
        env.step({a: np.zeros(4, np.float32) for a in env.agents})
        assert np.array_equal(venv.render()[0], env.render())  # the last one: the episode's final frame
    venv.step(zero)  # the autoreset step
    env.reset()
    frame = venv.render()[0]
    assert np.array_equal(frame, env.render())  # trails restarted, as parallel_env's at reset


def test_record_video_over_the_view_captures_formation_frames(tmp_path, monkeypatch):
    """gymnasium.wrappers.vector.RecordVideo over the follower view, with moviepy replaced by a recorder of the
    frames it is handed (the real encoder: the next test, where moviepy is installed)."""
    pytest.importorskip("matplotlib")
    clips = []

    class Clip:
        def __init__(self, frames, fps):
            clips.append((np.array(frames), fps))

        def write_videofile(self, path, **kwargs):
            open(path, "wb").close()

    fake = types.ModuleType("moviepy")
    video, io, seq = (types.ModuleType(f"moviepy.{p}") for p in ("video", "video.io", "video.io.ImageSequenceClip"))
    seq.ImageSequenceClip = Clip
    for name, mod in (("moviepy", fake), ("moviepy.video", video), ("moviepy.video.io", io),
                      ("moviepy.video.io.ImageSequenceClip", seq)):
        monkeypatch.setitem(sys.modules, name, mod)
    view = formation_env.follower_vector_env("paper-2", 2, max_cycles=4, seed=0, render_mode="rgb_array",
                                             autoreset_mode="next_step")
    env = gymnasium.wrappers.vector.RecordVideo(view, str(tmp_path), record_first_only=True,
                                                episode_trigger=lambda ep: ep == 0)
    env.reset(seed=0)
    for _ in range(6):
        env.step(np.zeros((4, 4), np.float32))
    env.close()
    assert len(clips) == 1
    frames, fps = clips[0]
    assert frames.shape[0] == 5 and frames.dtype == np.uint8 and fps == view.metadata["render_fps"]  # reset + 4
    ref = formation_env.parallel_env("paper-2", max_cycles=4, render_mode="rgb_array")
    ref.reset(seed=0)
    expected = [ref.render()]
    while ref.agents:
        ref.step({a: np.zeros(4, np.float32) for a in ref.agents})
        expected.append(ref.render())
    assert np.array_equal(frames, np.stack(expected))  # formation 0's episode, its final frame included


def test_record_video_writes_a_video(tmp_path):
    pytest.importorskip("moviepy")
    pytest.importorskip("matplotlib")
    view = formation_env.follower_vector_env("paper-2", 2, max_cycles=4, seed=0, render_mode="rgb_array",
                                             autoreset_mode="next_step")
    env = gymnasium.wrappers.vector.RecordVideo(view, str(tmp_path), record_first_only=True,
                                                episode_trigger=lambda ep: ep == 0)
    env.reset(seed=0)
    for _ in range(6):
        env.step(np.zeros((4, 4), np.float32))
    env.close()
    videos = list(tmp_path.glob("*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 1000
