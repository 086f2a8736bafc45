"""Tests for :mod:`formation_env.rendering` (headless: matplotlib's Agg backend)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from formation_env.rendering import FormationRenderer, save_video

pytest.importorskip("matplotlib")
# formation_env.rendering imports matplotlib lazily, so this still takes effect before pyplot is first imported.
os.environ.setdefault("MPLBACKEND", "Agg")

M = 3
SIZE = (320, 240)


def _state(shift: float = 0.0) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    leader = np.array([shift, 0.5 * shift, 2.0])
    offsets = np.array([[-2.0, 1.5, 0.0], [-2.0, -1.5, 0.0], [-4.0, 0.0, 0.2]])
    slots = leader + offsets
    positions = np.vstack([leader, slots + np.array([0.3, -0.2, 0.0])])
    connected = np.array([True, True, False])
    return positions, slots, 0.05 * shift, connected


@pytest.fixture
def rgb_renderer():
    renderer = FormationRenderer("rgb_array", sensing_radius=3.0, n_followers=M, trail_length=10, size_px=SIZE)
    yield renderer
    renderer.close()


def test_rgb_frame_dtype_shape_not_blank(rgb_renderer: FormationRenderer) -> None:
    frame = rgb_renderer.render(*_state())
    assert isinstance(frame, np.ndarray)
    assert frame.dtype == np.uint8
    assert frame.shape == (SIZE[1], SIZE[0], 3)
    assert frame.var() > 0
    # The three drawing colours of leader / followers / links appear, not just black and white.
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 20


def test_rgb_frame_changes_with_positions(rgb_renderer: FormationRenderer) -> None:
    a = rgb_renderer.render(*_state(0.0))
    rgb_renderer.reset()
    b = rgb_renderer.render(*_state(0.0))
    np.testing.assert_array_equal(a, b)  # same input, cleared trails: same picture
    positions, slots, t, connected = _state(0.0)
    positions = positions.copy()
    positions[2, :2] += [1.0, -1.0]
    c = rgb_renderer.render(positions, slots, t, connected)
    assert not np.array_equal(b, c)


def test_rgb_frame_changes_with_connectivity(rgb_renderer: FormationRenderer) -> None:
    positions, slots, t, connected = _state()
    a = rgb_renderer.render(positions, slots, t, connected)
    rgb_renderer.reset()
    b = rgb_renderer.render(positions, slots, t, ~connected)
    assert not np.array_equal(a, b)


def test_figure_is_reused(rgb_renderer: FormationRenderer) -> None:
    rgb_renderer.render(*_state(0.0))
    fig = rgb_renderer._fig
    for k in range(5):
        rgb_renderer.render(*_state(float(k)))
    assert rgb_renderer._fig is fig


def test_trails_bounded_and_reset(rgb_renderer: FormationRenderer) -> None:
    for k in range(25):
        rgb_renderer.render(*_state(float(k)))
    trails = rgb_renderer.trails
    assert len(trails) == M + 1
    assert all(trail.shape == (10, 3) for trail in trails)
    # The newest positions are kept.
    np.testing.assert_allclose(trails[0][-1], _state(24.0)[0][0])
    np.testing.assert_allclose(trails[0][0], _state(15.0)[0][0])
    rgb_renderer.reset()
    assert all(trail.shape == (0, 3) for trail in rgb_renderer.trails)


def test_none_mode_returns_none_and_records_trails() -> None:
    renderer = FormationRenderer(None, sensing_radius=3.0, n_followers=M, trail_length=4)
    assert renderer.render(*_state()) is None
    assert renderer.trails[1].shape == (1, 3)
    renderer.close()


def test_human_mode_headless_returns_none(monkeypatch: pytest.MonkeyPatch) -> None:
    import matplotlib.pyplot as plt

    monkeypatch.setenv("MPLBACKEND", "Agg")
    plt.switch_backend("Agg")
    renderer = FormationRenderer("human", sensing_radius=3.0, n_followers=M, size_px=SIZE)
    n_figs = len(plt.get_fignums())
    for k in range(3):
        assert renderer.render(*_state(float(k))) is None
    assert len(plt.get_fignums()) == n_figs + 1  # one figure, reused
    renderer.close()
    assert len(plt.get_fignums()) == n_figs


def test_bad_inputs() -> None:
    with pytest.raises(ValueError, match="render_mode"):
        FormationRenderer("ansi", sensing_radius=3.0, n_followers=M)
    with pytest.raises(ValueError, match="sensing_radius"):
        FormationRenderer("rgb_array", sensing_radius=-1.0, n_followers=M)
    renderer = FormationRenderer("rgb_array", sensing_radius=3.0, n_followers=M, size_px=SIZE)
    positions, slots, t, connected = _state()
    with pytest.raises(ValueError, match="positions"):
        renderer.render(positions[:2], slots, t, connected)
    with pytest.raises(ValueError, match="slot_positions"):
        renderer.render(positions, slots[:, :2], t, connected)
    with pytest.raises(ValueError, match="connected"):
        renderer.render(positions, slots, t, connected[:2])
    bad = positions.copy()
    bad[1, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        renderer.render(bad, slots, t, connected)
    assert all(trail.shape == (0, 3) for trail in renderer.trails)  # nothing recorded on bad input
    renderer.close()


def _frames(n: int) -> list[np.ndarray]:
    renderer = FormationRenderer("rgb_array", sensing_radius=3.0, n_followers=M, size_px=SIZE)
    frames = [renderer.render(*_state(float(k))) for k in range(n)]
    renderer.close()
    return frames  # type: ignore[return-value]


def test_save_gif_roundtrip(tmp_path: Path) -> None:
    from PIL import Image, ImageSequence

    frames = _frames(6)
    out = save_video(frames, tmp_path / "sub" / "episode.gif", fps=10)
    assert out == tmp_path / "sub" / "episode.gif"
    assert out.is_file()
    with Image.open(out) as gif:
        assert gif.format == "GIF"
        assert gif.size == SIZE
        read = [np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(gif)]
        assert gif.info.get("duration") == 100
    assert len(read) == len(frames)
    assert read[0].shape == frames[0].shape
    # Palette quantisation is lossy, but the picture must be close to what was rendered.
    assert np.abs(read[0].astype(int) - frames[0].astype(int)).mean() < 10


def test_save_video_bad_suffix(tmp_path: Path) -> None:
    frames = _frames(1)
    with pytest.raises(ValueError, match=r"\.avi"):
        save_video(frames, tmp_path / "episode.avi")
    with pytest.raises(ValueError, match="suffix"):
        save_video(frames, tmp_path / "episode")


def test_save_video_empty_and_bad_frames(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="empty"):
        save_video([], tmp_path / "episode.gif")
    frames = _frames(2)
    with pytest.raises(ValueError, match="shape"):
        save_video([frames[0], frames[1][:-1]], tmp_path / "episode.gif")
    with pytest.raises(ValueError, match="dtype"):
        save_video([frames[0].astype(np.float32)], tmp_path / "episode.gif")


def test_save_mp4(tmp_path: Path) -> None:
    import importlib.util

    from gymnasium.error import DependencyNotInstalled

    frames = _frames(4)
    if importlib.util.find_spec("imageio_ffmpeg") is None:
        with pytest.raises(DependencyNotInstalled, match="imageio-ffmpeg"):
            save_video(frames, tmp_path / "episode.mp4")
        return
    import imageio.v2 as imageio_v2

    out = save_video(frames, tmp_path / "episode.mp4", fps=10)
    reader = imageio_v2.get_reader(out, format="FFMPEG")
    try:
        read = list(reader.iter_data())  # not list(reader): the FFMPEG reader reports len() == inf
    finally:
        reader.close()
    assert len(read) == len(frames)
    assert read[0].shape == frames[0].shape


@pytest.mark.slow  # a wall-clock bound: it failed at 113 ms under a load average of 5 on 2 cores
def test_rgb_frame_speed() -> None:
    """The default 640x480 frame renders in well under 100 ms (target ~20-30 ms; loose bound for CI noise)."""
    import time

    renderer = FormationRenderer("rgb_array", sensing_radius=6.0, n_followers=5)
    rng = np.random.default_rng(0)
    offsets = rng.normal(size=(5, 3)) * 3
    renderer.render(np.vstack([np.zeros(3), offsets]), offsets, 0.0, np.ones(5, bool))
    n = 20
    t0 = time.perf_counter()
    for k in range(n):
        leader = np.array([0.1 * k, 0.0, 2.0])
        renderer.render(np.vstack([leader, leader + offsets]), leader + offsets, 0.05 * k, np.ones(5, bool))
    per_frame = (time.perf_counter() - t0) / n
    renderer.close()
    assert per_frame < 0.1


def test_record_episode_one_call(tmp_path):
    import formation_env
    from baselines.pd import make_pd_policies
    from formation_env.rendering import record_episode

    env = formation_env.parallel_env("paper-2", max_cycles=12, render_mode="rgb_array")
    path = record_episode(env, make_pd_policies(env), tmp_path / "ep.gif", seed=0, every=3)
    from PIL import Image

    with Image.open(path) as gif:
        assert gif.n_frames == 5  # reset frame + steps 3, 6, 9, 12
    with pytest.raises(ValueError, match="rgb_array"):
        record_episode(formation_env.parallel_env("paper-2"), {}, tmp_path / "x.gif")
