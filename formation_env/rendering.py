"""Rendering of the leader-follower formation: a top-down (XY) matplotlib view and video export.

Matplotlib is an optional dependency (``pip install formation-env[render]``). It is imported lazily, so
``import formation_env`` and ``render_mode=None`` work without it.

The renderer is stateless with respect to the simulation: it is fed arrays every frame
(:meth:`FormationRenderer.render`) and only keeps bounded per-agent position trails. :func:`draw_formation` turns a
formation's true states into one frame (the single definition of what is drawn, used by ``parallel_env.render`` and
by the batched envs); :class:`BatchRenderer` does it for the formations of a ``vector_env``, one renderer each.
"""

from __future__ import annotations

import importlib.util
import os
from collections import deque
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium.error import DependencyNotInstalled

__all__ = ["RENDER_MODES", "BatchRenderer", "FormationFrames", "FormationRenderer", "draw_formation", "record_episode",
           "save_video"]

#: Render modes accepted by :class:`FormationRenderer` (``None`` is also accepted: draw nothing).
RENDER_MODES: tuple[str, ...] = ("human", "rgb_array")

_INSTALL_HINT = "pip install formation-env[render]"
_NON_INTERACTIVE_BACKENDS = frozenset({"agg", "cairo", "pdf", "pgf", "ps", "svg", "template"})

_LEADER_COLOUR = "tab:red"
_FOLLOWER_COLOUR = "tab:blue"
_SLOT_COLOUR = "tab:gray"
_LINK_OK_COLOUR = "tab:green"
_LINK_LOST_COLOUR = "tab:orange"
_DPI = 100


def _import_matplotlib() -> Any:
    """Import and return the ``matplotlib`` module, or raise a :class:`DependencyNotInstalled` with a hint."""
    try:
        import matplotlib
    except ImportError as exc:  # pragma: no cover - exercised only without matplotlib
        raise DependencyNotInstalled(
            f"matplotlib is required for rendering (render_mode 'human' or 'rgb_array'); {_INSTALL_HINT}"
        ) from exc
    return matplotlib


def _backend_is_interactive(backend: str) -> bool:
    """Return whether a matplotlib backend name refers to an interactive (windowed) backend."""
    name = backend.lower()
    if name.startswith("module://"):
        return "inline" in name or "ipympl" in name or "widget" in name
    return name not in _NON_INTERACTIVE_BACKENDS


class FormationRenderer:
    """Draws the formation from above: trails, quadrotors, formation slots, sensing radius and links.

    One matplotlib :class:`~matplotlib.figure.Figure` is created on the first drawn frame and reused for all
    later frames (artists are updated in place). The view follows the formation: it is centred on the
    bounding box of the agents, their slots and the leader's sensing disc, with a margin, at equal aspect.

    * ``render_mode="rgb_array"``: :meth:`render` returns a ``uint8`` array of shape ``(H, W, 3)`` where
      ``(W, H) = size_px``. No pyplot window or global figure is created.
    * ``render_mode="human"``: :meth:`render` draws into a pyplot window, calls ``plt.pause(1 / fps)`` and
      returns ``None``. Without a display (matplotlib falls back to a non-interactive backend such as Agg,
      or ``MPLBACKEND=Agg``) the figure is drawn off-screen and nothing is shown or waited for.
    * ``render_mode=None``: :meth:`render` only records trails and returns ``None``.

    Args:
        render_mode: ``"human"``, ``"rgb_array"`` or ``None``.
        sensing_radius: Sensing radius ``r`` of the leader [m], drawn as a dashed circle around it.
        n_followers: Number of followers ``M`` (the formation has ``M + 1`` agents, row 0 the leader).
        trail_length: Maximum number of past positions kept (and drawn) per agent; ``0`` disables trails.
        size_px: Frame size ``(width, height)`` in pixels.
        fps: Frames per second; sets the pause in ``"human"`` mode.

    Raises:
        ValueError: On an unknown render mode or invalid sizes.
        DependencyNotInstalled: If ``render_mode`` is not ``None`` and matplotlib is not installed.
    """

    def __init__(
        self,
        render_mode: str | None,
        sensing_radius: float,
        n_followers: int,
        trail_length: int = 400,
        size_px: tuple[int, int] = (640, 480),
        fps: int = 20,
    ) -> None:
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ValueError(f"unknown render_mode {render_mode!r}; expected one of {RENDER_MODES} or None")
        if not np.isfinite(sensing_radius) or sensing_radius <= 0:
            raise ValueError(f"sensing_radius must be a positive finite number [m], got {sensing_radius!r}")
        if int(n_followers) != n_followers or n_followers < 0:
            raise ValueError(f"n_followers must be a non-negative integer, got {n_followers!r}")
        if int(trail_length) != trail_length or trail_length < 0:
            raise ValueError(f"trail_length must be a non-negative integer, got {trail_length!r}")
        width, height = size_px
        if int(width) != width or int(height) != height or width < 16 or height < 16:
            raise ValueError(f"size_px must be (width, height) in integer pixels >= 16, got {size_px!r}")
        if fps <= 0:
            raise ValueError(f"fps must be positive, got {fps!r}")

        self.render_mode = render_mode
        self.sensing_radius = float(sensing_radius)
        self.n_followers = int(n_followers)
        self.trail_length = int(trail_length)
        self.size_px = (int(width), int(height))
        self.fps = fps

        self._trails: list[deque[np.ndarray]] = [
            deque(maxlen=self.trail_length) for _ in range(self.n_followers + 1)
        ]
        self._fig: Any = None
        self._artists: dict[str, Any] = {}
        self._interactive = False
        if render_mode is not None:
            _import_matplotlib()  # fail early, at env construction, if matplotlib is missing

    # ------------------------------------------------------------------ public API

    @property
    def trails(self) -> list[np.ndarray]:
        """Per-agent trails, row 0 the leader: a list of ``M + 1`` arrays of shape ``(k, 3)``, ``k <= trail_length``."""
        return [np.array(trail, dtype=np.float64).reshape(-1, 3) for trail in self._trails]

    def reset(self) -> None:
        """Clear all trails (call at the start of every episode). The figure is kept."""
        for trail in self._trails:
            trail.clear()

    def render(
        self,
        positions: np.ndarray,
        slot_positions: np.ndarray,
        t: float,
        connected: np.ndarray,
    ) -> np.ndarray | None:
        """Record one frame of positions in the trails and draw it.

        Args:
            positions: Inertial positions [m], shape ``(M + 1, 3)``; row 0 is the leader.
            slot_positions: Desired inertial follower positions [m] (leader position + chi_hat), shape ``(M, 3)``.
            t: Simulation time [s], shown in the title.
            connected: Whether each follower is within sensing range / connected, shape ``(M,)`` bool.

        Returns:
            In ``"rgb_array"`` mode a ``uint8`` array ``(H, W, 3)``; otherwise ``None``.

        Raises:
            ValueError: If an array has the wrong shape or contains NaN / inf.
        """
        m = self.n_followers
        pos = self._check_array("positions", positions, (m + 1, 3))
        slots = self._check_array("slot_positions", slot_positions, (m, 3))
        conn = np.asarray(connected)
        if conn.shape != (m,):
            raise ValueError(f"connected must have shape ({m},), got {conn.shape}")
        conn = conn.astype(bool)

        for trail, p in zip(self._trails, pos, strict=True):
            trail.append(p.copy())

        if self.render_mode is None:
            return None
        if self._fig is None or (self._interactive and not self._figure_alive()):
            self._build_figure()
        self._update_artists(pos, slots, float(t), conn)

        if self.render_mode == "rgb_array":
            self._fig.canvas.draw()
            rgba = np.asarray(self._fig.canvas.buffer_rgba())
            return np.array(rgba[..., :3], dtype=np.uint8, copy=True)

        # human
        if self._interactive:
            import matplotlib.pyplot as plt

            self._fig.canvas.draw_idle()
            plt.pause(1.0 / self.fps)
        else:
            self._fig.canvas.draw()
        return None

    def close(self) -> None:
        """Close the figure (and its window in ``"human"`` mode). Rendering again reopens it."""
        if self._fig is None:
            return
        if self.render_mode == "human":
            import matplotlib.pyplot as plt

            plt.close(self._fig)
        self._fig = None
        self._artists = {}

    # ------------------------------------------------------------------ internals

    @staticmethod
    def _check_array(name: str, value: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
        arr = np.asarray(value, dtype=np.float64)
        if arr.shape != shape:
            raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} contains NaN or inf")
        return arr

    def _figure_alive(self) -> bool:
        import matplotlib.pyplot as plt

        return plt.fignum_exists(self._fig.number)

    def _build_figure(self) -> None:
        """Create the figure, axes and all artists once."""
        _import_matplotlib()
        from matplotlib.collections import LineCollection
        from matplotlib.lines import Line2D
        from matplotlib.patches import Circle

        width, height = self.size_px
        figsize = (width / _DPI, height / _DPI)
        if self.render_mode == "human":
            import matplotlib.pyplot as plt

            self._interactive = _backend_is_interactive(plt.get_backend())
            fig = plt.figure(figsize=figsize, dpi=_DPI)
            if self._interactive:
                plt.show(block=False)
        else:
            from matplotlib.backends.backend_agg import FigureCanvasAgg
            from matplotlib.figure import Figure

            fig = Figure(figsize=figsize, dpi=_DPI)
            FigureCanvasAgg(fig)
            self._interactive = False

        from matplotlib.ticker import MaxNLocator

        # Fixed margins in pixels (left, bottom, right, top) leave room for tick labels at any frame size.
        left, bottom, right, top = 62 / width, 44 / height, 1 - 12 / width, 1 - 30 / height
        ax = fig.add_axes((left, bottom, right - left, top - bottom))
        # Axis labels and title are figure texts at fixed places: matplotlib's automatic placement of
        # ax.set_xlabel / set_title measures all tick labels every frame and costs more than the rest of the frame.
        centre_x, centre_y = 0.5 * (left + right), 0.5 * (bottom + top)
        fig.text(centre_x, 4 / height, "x [m]", ha="center", va="bottom")
        fig.text(4 / width, centre_y, "y [m]", ha="left", va="center", rotation="vertical")
        for axis in (ax.xaxis, ax.yaxis):
            axis.set_major_locator(MaxNLocator(nbins=6, steps=[1, 2, 2.5, 5, 10]))
        ax.grid(True, alpha=0.3)
        # Limits are computed to match the axes' pixel aspect ratio, so "equal" never has to adjust anything.
        ax.set_aspect("equal", adjustable="datalim")

        m = self.n_followers
        artists: dict[str, Any] = {}
        artists["trails"] = [
            ax.plot([], [], "-", lw=1.0, alpha=0.6, color=_LEADER_COLOUR if i == 0 else _FOLLOWER_COLOUR)[0]
            for i in range(m + 1)
        ]
        artists["sensing"] = Circle(
            (0.0, 0.0), self.sensing_radius, fill=False, ls="--", lw=1.0, ec=_LEADER_COLOUR, alpha=0.7
        )
        ax.add_patch(artists["sensing"])
        artists["links"] = LineCollection(np.zeros((m, 2, 2)), linewidths=1.2, zorder=2)
        ax.add_collection(artists["links"])
        artists["slots"] = ax.plot([], [], "o", ms=11, mfc="none", mec=_SLOT_COLOUR, mew=1.5, zorder=3)[0]
        artists["followers"] = ax.plot([], [], "o", ms=11, color=_FOLLOWER_COLOUR, zorder=4)[0]
        artists["leader"] = ax.plot([], [], "^", ms=13, color=_LEADER_COLOUR, zorder=5)[0]
        artists["labels"] = [
            ax.text(0.0, 0.0, str(j + 1), color="white", fontsize=7, ha="center", va="center", zorder=6)
            for j in range(m)
        ]
        handles = [
            Line2D([], [], ls="none", marker="^", ms=9, color=_LEADER_COLOUR, label="leader"),
            Line2D([], [], ls="none", marker="o", ms=8, color=_FOLLOWER_COLOUR, label="follower"),
            Line2D([], [], ls="none", marker="o", ms=8, mfc="none", mec=_SLOT_COLOUR, mew=1.5, label="slot"),
            Line2D([], [], color=_LINK_OK_COLOUR, label="connected"),
            Line2D([], [], color=_LINK_LOST_COLOUR, ls=":", label="disconnected"),
            Line2D([], [], color=_LEADER_COLOUR, ls="--", label=f"sensing r={self.sensing_radius:g} m"),
        ]
        # The legend never changes: rasterise it once and paste it as a figure image (a live legend
        # would be re-laid-out on every frame, about a quarter of the frame time).
        legend = _legend_bitmap(handles)
        bbox = ax.get_position()
        fig.figimage(
            legend,
            xo=int(bbox.x1 * width) - legend.shape[1] - 4,
            yo=int(bbox.y1 * height) - legend.shape[0] - 4,
            origin="upper",
            zorder=10,
        )
        artists["title"] = fig.text(centre_x, 1 - 5 / height, "", ha="center", va="top", fontsize=11)
        self._fig = fig
        self._ax = ax
        self._artists = artists

    def _update_artists(self, pos: np.ndarray, slots: np.ndarray, t: float, conn: np.ndarray) -> None:
        a = self._artists
        for line, trail in zip(a["trails"], self._trails, strict=True):
            if trail:
                xy = np.array(trail)
                line.set_data(xy[:, 0], xy[:, 1])
            else:
                line.set_data([], [])
        leader = pos[0, :2]
        followers = pos[1:, :2]
        a["leader"].set_data([leader[0]], [leader[1]])
        a["followers"].set_data(followers[:, 0], followers[:, 1])
        a["slots"].set_data(slots[:, 0], slots[:, 1])
        for label, p in zip(a["labels"], followers, strict=True):
            label.set_position((p[0], p[1]))
        a["sensing"].set_center((leader[0], leader[1]))
        segments = np.stack([np.broadcast_to(leader, followers.shape), followers], axis=1)
        a["links"].set_segments(segments)
        a["links"].set_color([_LINK_OK_COLOUR if c else _LINK_LOST_COLOUR for c in conn])
        a["links"].set_linestyle(["-" if c else ":" for c in conn])
        n_conn = int(conn.sum())
        a["title"].set_text(f"t = {t:7.2f} s    connected {n_conn}/{self.n_followers}")
        self._set_view(pos[:, :2], slots[:, :2], leader)

    def _set_view(self, agents: np.ndarray, slots: np.ndarray, leader: np.ndarray) -> None:
        """Fit the view around agents, slots and the sensing disc, with a margin and equal aspect."""
        r = self.sensing_radius
        pts = np.concatenate([agents, slots, leader[None, :] - r, leader[None, :] + r], axis=0)
        lo = pts.min(axis=0)
        hi = pts.max(axis=0)
        centre = 0.5 * (lo + hi)
        half = 0.5 * (hi - lo)
        half += max(0.5, 0.1 * float(half.max()))
        # Match the axes' pixel aspect ratio (height / width) so the data aspect is exactly 1.
        bbox = self._ax.get_position()
        width, height = self.size_px
        ratio = (bbox.height * height) / (bbox.width * width)
        if half[1] < half[0] * ratio:
            half[1] = half[0] * ratio
        else:
            half[0] = half[1] / ratio
        self._ax.set_xlim(centre[0] - half[0], centre[0] + half[0])
        self._ax.set_ylim(centre[1] - half[1], centre[1] + half[1])


def draw_formation(renderer: FormationRenderer, states: np.ndarray, chi_hat_FL: np.ndarray, sensing_radius: float,
                   t: float) -> np.ndarray | None:
    """One frame of a formation from its true states: positions (non-finite ones drawn at 0, all clipped to the
    state bounds), the slots ``p_L - chi_hat_FL`` and the links within the sensing radius.

    Args:
        renderer: the formation's renderer (its trails grow by this frame).
        states: true states (M + 1, 13) [SI], row 0 the leader.
        chi_hat_FL: desired offsets (M, 3) [m].
        sensing_radius: the leader's sensing radius r [m].
        t: simulated time [s] (the title).

    Returns:
        ``renderer.render(...)``: a uint8 (H, W, 3) frame in ``rgb_array`` mode, else None.
    """
    from formation_env.termination import STATE_BOUNDS

    positions = np.clip(np.nan_to_num(states[:, 0:3], nan=0.0), -STATE_BOUNDS[:3], STATE_BOUNDS[:3])
    slots = positions[0] - chi_hat_FL
    dist = np.linalg.norm(positions[1:] - positions[0], axis=1)
    return renderer.render(positions, slots, t, dist <= sensing_radius)


class FormationFrames(Sequence):
    """The frames of one ``render()`` of a batched env, drawn when first read (a ``Sequence`` of uint8 (H, W, 3)).

    Item i is the frame of formation ``i // repeat``, drawn from the states of the ``render()`` call (a snapshot),
    once: the ``repeat`` items of one formation (the follower slots of the follower view) are the same array.
    Reading only item 0 (``RecordVideo(..., record_first_only=True)``) draws one formation.
    """

    def __init__(self, draw: Callable[[int], np.ndarray], n_formations: int, repeat: int = 1) -> None:
        self._draw, self._n, self._repeat = draw, int(n_formations), int(repeat)
        self._frames: dict[int, np.ndarray] = {}

    def __len__(self) -> int:
        return self._n * self._repeat

    def __getitem__(self, index: int | slice) -> np.ndarray | list[np.ndarray]:
        if isinstance(index, slice):
            return [self[i] for i in range(*index.indices(len(self)))]
        i = int(index) + len(self) if int(index) < 0 else int(index)
        if not 0 <= i < len(self):
            raise IndexError(f"frame index {index} out of range for {len(self)} frames")
        b = i // self._repeat
        if b not in self._frames:
            self._frames[b] = self._draw(b)
        return self._frames[b]


class BatchRenderer:
    """``rgb_array`` frames of the B formations of a batched world, one :class:`FormationRenderer` per formation
    (created when that formation is first drawn; each holds one matplotlib figure).

    A formation's trails restart when its step counter is below the one of its previous frame (a new episode).

    Args:
        n_formations: B.
        sensing_radius: the leader's sensing radius r [m].
        chi_hat_FL: desired offsets (M, 3) [m].
        delta: control period [s] (time = k * delta).
        fps: frames per second (recorded in the renderers).
    """

    def __init__(self, n_formations: int, sensing_radius: float, chi_hat_FL: np.ndarray, delta: float,
                 fps: int = 20) -> None:
        _import_matplotlib()
        self.n_formations = int(n_formations)
        self.sensing_radius = float(sensing_radius)
        self.chi_hat_FL = np.asarray(chi_hat_FL, dtype=np.float64)
        self.delta, self.fps = float(delta), fps
        self._renderers: dict[int, FormationRenderer] = {}
        self._last_k = np.full(self.n_formations, -1, dtype=np.int64)

    def frames(self, states: np.ndarray, k: np.ndarray, repeat: int = 1) -> FormationFrames:
        """The frames of the states (B, M + 1, 13) at steps k (B,) (both copied now), each drawn when read."""
        states, k = np.array(states, dtype=np.float64), np.array(k, dtype=np.int64)
        return FormationFrames(lambda b: self._draw(b, states[b], int(k[b])), self.n_formations, repeat)

    def _draw(self, b: int, states: np.ndarray, k: int) -> np.ndarray:
        renderer = self._renderers.get(b)
        if renderer is None:
            renderer = self._renderers[b] = FormationRenderer("rgb_array", self.sensing_radius, len(self.chi_hat_FL),
                                                              fps=self.fps)
        if k < self._last_k[b]:
            renderer.reset()
        self._last_k[b] = k
        return draw_formation(renderer, states, self.chi_hat_FL, self.sensing_radius, k * self.delta)

    def close(self) -> None:
        """Close every figure (drawing again reopens them)."""
        for renderer in self._renderers.values():
            renderer.close()
        self._renderers.clear()
        self._last_k[:] = -1


def _legend_bitmap(handles: list[Any]) -> np.ndarray:
    """Render a legend for ``handles`` off-screen and return it cropped, as an RGBA ``uint8`` array."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(3.0, 3.0), dpi=_DPI)
    canvas = FigureCanvasAgg(fig)
    fig.patch.set_alpha(0.0)
    legend = fig.legend(handles=handles, loc="upper left", fontsize=7, framealpha=0.8)
    canvas.draw()
    extent = legend.get_window_extent()
    rgba = np.asarray(canvas.buffer_rgba())
    rows = rgba.shape[0]
    top = max(0, int(np.floor(rows - extent.y1)))
    bottom = min(rows, int(np.ceil(rows - extent.y0)) + 1)
    left = max(0, int(np.floor(extent.x0)))
    right = min(rgba.shape[1], int(np.ceil(extent.x1)) + 1)
    return np.array(rgba[top:bottom, left:right], copy=True)


def save_video(frames: Sequence[np.ndarray], path: str | os.PathLike[str], fps: int = 20) -> Path:
    """Write rendered frames to a GIF or MP4 file, chosen by the suffix of ``path``.

    * ``.gif``: written with Pillow (a dependency of matplotlib), looping forever. GIF delays are stored in
      1/100 s, so the played rate is ``100 / round(100 / fps)``. Pillow merges consecutive *identical* frames
      into one longer frame.
    * ``.mp4``: H.264 via imageio with the ``imageio-ffmpeg`` plugin (``pip install imageio-ffmpeg``).
      Frame sizes not divisible by 16 are resized by imageio.

    Args:
        frames: Sequence of ``uint8`` arrays of identical shape ``(H, W, 3)`` (or ``(H, W, 4)``), e.g. from
            ``env.render()`` in ``"rgb_array"`` mode.
        path: Output file; parent directories are created.
        fps: Frames per second.

    Returns:
        The output path as a :class:`~pathlib.Path`.

    Raises:
        ValueError: If ``frames`` is empty, frames have different shapes, a wrong dtype or shape, ``fps`` is not
            positive, or the suffix is neither ``.gif`` nor ``.mp4``.
        DependencyNotInstalled: If the writer's library (Pillow, or imageio / imageio-ffmpeg) is missing.
    """
    out = Path(path)
    suffix = out.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise ValueError(f"unsupported video suffix {out.suffix!r} in {str(out)!r}; use '.gif' or '.mp4'")
    if fps <= 0:
        raise ValueError(f"fps must be positive, got {fps!r}")
    if len(frames) == 0:
        raise ValueError("frames is empty: nothing to write")
    arrays = [np.asarray(f) for f in frames]
    first = arrays[0]
    if first.ndim != 3 or first.shape[2] not in (3, 4):
        raise ValueError(f"frames must have shape (H, W, 3) or (H, W, 4), got {first.shape}")
    for i, arr in enumerate(arrays):
        if arr.dtype != np.uint8:
            raise ValueError(f"frame {i} has dtype {arr.dtype}, expected uint8")
        if arr.shape != first.shape:
            raise ValueError(f"frame {i} has shape {arr.shape}, expected {first.shape} like frame 0")
    arrays = [np.ascontiguousarray(a[..., :3]) for a in arrays]
    out.parent.mkdir(parents=True, exist_ok=True)

    if suffix == ".gif":
        try:
            from PIL import Image
        except ImportError as exc:  # pragma: no cover - Pillow ships with matplotlib
            raise DependencyNotInstalled(f"Pillow is required to write GIF files; {_INSTALL_HINT}") from exc
        images = [Image.fromarray(a) for a in arrays]
        images[0].save(
            out,
            format="GIF",
            save_all=True,
            append_images=images[1:],
            duration=max(10, round(1000 / fps)),
            loop=0,
        )
        return out

    if importlib.util.find_spec("imageio") is None or importlib.util.find_spec("imageio_ffmpeg") is None:
        raise DependencyNotInstalled(
            f"writing {suffix} needs imageio and imageio-ffmpeg: pip install imageio imageio-ffmpeg "
            "(or save a '.gif' instead)"
        )
    import imageio.v2 as imageio_v2

    with imageio_v2.get_writer(out, format="FFMPEG", mode="I", fps=fps, codec="libx264") as writer:
        for a in arrays:
            writer.append_data(a)
    return out


def record_episode(
    env: Any,
    policies: Any,
    path: str | os.PathLike[str],
    seed: int | None = None,
    every: int = 1,
    fps: int | None = None,
) -> Path:
    """Fly one episode and save it as a GIF / MP4 in one call.

    Args:
        env: a formation ``parallel_env`` created with ``render_mode="rgb_array"``.
        policies: ``{agent: callable(obs) -> action}`` (each fed only its own observation), or one callable
            ``observations -> actions`` over the whole dict.
        path: output file; ``.gif`` or ``.mp4``.
        seed: passed to ``env.reset``.
        every: keep every ``every``-th frame (the frame rate is divided accordingly unless ``fps`` is given).
        fps: frames per second of the video (default: ``render_fps / every``, i.e. real time).
    """
    if getattr(env, "render_mode", None) != "rgb_array":
        raise ValueError("record_episode needs an env made with render_mode='rgb_array'")
    if int(every) < 1:
        raise ValueError(f"every must be >= 1, got {every!r}")
    observations, _ = env.reset(seed=seed)
    frames = [env.render()]
    step = 0
    while env.agents:
        if callable(policies):
            actions = policies(observations)
        else:
            actions = {agent: policies[agent](observations[agent]) for agent in env.agents}
        observations, *_ = env.step(actions)
        step += 1
        if step % every == 0:
            frames.append(env.render())
    rate = fps if fps is not None else max(1, round(env.metadata["render_fps"] / every))
    return save_video(frames, path, fps=rate)
