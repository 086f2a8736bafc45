"""Compare follower controllers on the same seeds and initial conditions: a table (Markdown + CSV) and plots.

``formation-env evaluate --controllers nmpc,ppo:PATH,pd --scenario paper-2 --episodes 20 --seed 0 --out DIR``

Every controller (the follower policy, a name of the controller registry ``baselines.controllers``: ``nmpc``,
``pd``, ``hover``, ``ppo`` = the shipped policy, ``ppo:PATH`` = a saved policy or a training run folder,
``ppo-robust`` = the shipped robust policy, or any controller registered there) flies with every requested leader
(``--leaders nmpc,pd``, the registry's controllers that can lead) on episodes with seeds
``seed .. seed + episodes - 1``: the same initial conditions for everyone. Episodes are recorded with
``baselines.rollout.run_episode`` and measured from the env's infos, never from a training reward.

Table columns (one row per controller and leader), over the episodes:

* ``reached``: share of episodes in which the team reaches the formation, i.e. every follower's formation error
  ||chi_hat - chi|| is below 5 cm from some time on until the end of the episode (``Trajectory.time_to_formation``);
* ``time to formation``: mean over the episodes that reach it [s];
* ``final RMS``: RMS formation error over the followers and the last quarter of the episode (the last 10 s of the
  default 40 s), mean over the episodes that did not crash [cm];
* ``connected``: share of steps with every follower inside the leader's sensing radius;
* ``speed violations``: share of follower steps with ||v|| > v_max (eq. 3);
* ``peak speed``: the largest follower speed ||v|| of any step of any episode [m/s] (v_max = 0.1 m/s); the
  per-episode peak and its time [s] are in ``episodes.csv`` (``peak_speed``, ``peak_speed_time``);
* ``effort``: mean over follower steps of ||e_u||^2, e_u = (u - u_hover) / u_scale (the input term of the reward);
* ``compute``: wall time of one follower policy call [ms] (mean), and of the leader's;
* ``crashes``: episodes that terminated (flip, collision) before the time limit;
* ``leader e_vL``: the leader's tracking error ||v_hat_L - v_L|| of eq. 9 against eq. 19's reference, mean over the
  steps [m/s] (the last column: it matters for a learned leader, ``rllib:DIR``; ``episodes.csv`` also has its mean
  over the last quarter, ``leader_velocity_error_final``).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import formation_env
from baselines import controllers
from baselines.intervals import (
    DEFAULT_INTERVALS,
    IntervalSettings,
    format_interval,
    rate_interval,
    scaled,
    two_level_bootstrap,
)
from baselines.metrics import (  # noqa: F401  (re-exported: the episode metrics' public home was this module)
    CSV_EPISODE_FIELDS,
    FINAL_FRACTION,
    EpisodeMetrics,
    episode_metrics,
    finite_mean,
    median_or_nan,
)
from baselines.rollout import FORMATION_THRESHOLD, HOLD_SECONDS, Trajectory
from baselines.seeds import EVAL_SEED_BASE, check_disjoint, expand_seed_set


@dataclass
class ControllerSpec:
    """A follower controller named on the command line: ``kind`` a name of the controller registry
    (``baselines.controllers``: nmpc, pd, hover, ppo, ppo-robust ...), ``path`` for one that takes a path (ppo)."""

    kind: str
    path: str | None = None

    @property
    def entry(self) -> controllers.Controller:
        """The registry entry of ``kind``."""
        return controllers.get(self.kind)

    @property
    def label(self) -> str:
        return self.entry.label(self.path)

    def members(self) -> tuple[tuple[str, str | None, str], ...]:
        """``(kind, path, train_seed)`` per training run: several for a seed set (``path`` a glob such as
        ``runs/nominal/*``, or a folder with a ``seeds.json`` manifest: ``baselines.seeds.expand_seed_set``), else
        one with ``train_seed`` ``""``."""
        runs = expand_seed_set(self.path) if self.path is not None else None
        if runs is None:
            return ((self.kind, self.path, ""),)
        return tuple((self.kind, str(path), label) for path, label in runs)

    def check_training_seeds(self, eval_seeds: Sequence[int]) -> None:
        """``ValueError`` if an evaluation seed is among the training env seeds of one of the members
        (``baselines.seeds.check_disjoint``, from the policy's saved training settings)."""
        for _kind, path, train_seed in self.members():
            config = self.entry.training_config(path)
            check_disjoint(f"{self.label}" + (f" (training seed {train_seed})" if train_seed else ""), config,
                           eval_seeds)

    @classmethod
    def parse(cls, text: str) -> ControllerSpec:
        kind, _, path = text.strip().partition(":")
        kind, path = kind.strip(), path.strip()
        try:
            entry = controllers.get(kind)
        except ValueError:
            raise ValueError(f"unknown controller {text.strip()!r}; valid: {controllers.valid_names()}") from None
        if path and entry.path == "none":
            raise ValueError(f"controller {kind!r} takes no path (got {text.strip()!r})")
        if not path and entry.path == "required":
            raise ValueError(f"controller {kind!r} needs a path: {kind}:PATH (got {text.strip()!r})")
        return cls(kind, path or None)


def parse_controllers(text: str | Sequence[str]) -> list[ControllerSpec]:
    """``"nmpc,ppo:runs/x,pd"`` (or a list of such names) -> specs."""
    items = text.split(",") if isinstance(text, str) else list(text)
    specs = [ControllerSpec.parse(t) for t in items if t.strip()]
    if not specs:
        raise ValueError("no controllers given")
    return specs


def parse_leaders(leaders: str | Sequence[str] | None) -> list[str]:
    """``"nmpc,pd"`` (or a list) -> leader names, each checked against the registry's leading controllers;
    ``None``: nmpc and pd when the NMPC imports, else pd."""
    if leaders is None:
        return ["nmpc", "pd"] if nmpc_available() else ["pd"]
    names = [s.strip() for s in (leaders.split(",") if isinstance(leaders, str) else leaders) if s.strip()]
    if not names:
        raise ValueError(f"no leaders given; valid: {', '.join(controllers.leader_names())}")
    for name in names:
        controllers.get_leader(name)  # raises "unknown leader ..., valid: ..."
    return names


def check_available(specs: Sequence[ControllerSpec], leaders: Sequence[str]) -> None:
    """``RuntimeError`` naming the first controller or leader that cannot be built here, and why."""
    for what, entry in [*(("leader", controllers.get(n)) for n in leaders), *(("controller", s.entry) for s in specs)]:
        problem = entry.problem()
        if problem is not None:
            raise RuntimeError(f"{what} {entry.name!r} cannot be built here: {problem}")


def nmpc_available() -> bool:
    """Whether ``baselines.nmpc.make_policies`` imports (casadi and the NMPC package present)."""
    return controllers.get("nmpc").problem() is None


def make_policies(env: Any, controller: ControllerSpec, leader: str, nmpc_kwargs: dict | None = None
                  ) -> dict[str, Any]:
    """Policies for every agent of ``env``: ``controller`` for the followers, ``leader`` for the leader (unless the
    controller brings its own, ``Controller.own_leader``)."""
    kwargs = {"nmpc": nmpc_kwargs} if nmpc_kwargs else None
    return controllers.make_policies(controller.kind, env, controller.path, leader, kwargs)


def leader_label(controller: ControllerSpec, leader: str) -> str:
    """The leader column of a row: ``leader``, or the controller's label if it flies its own leader."""
    return controller.label if controller.entry.own_leader else leader


INTERVAL_FIGURES = ("reached_pct", "lost_pct", "never_pct", "crashed_pct", "time_to_formation_s", "final_rms_cm",
                    "connected_pct", "speed_violation_pct", "effort", "follower_compute_ms", "leader_compute_ms",
                    "leader_velocity_error")
"""The figures of ``summarise`` that carry ``<figure>_lo`` / ``<figure>_hi`` columns."""
SEED_SPREAD_FIGURES = ("reached_pct", "final_rms_cm", "time_to_formation_s")
"""Figures whose spread over training seeds a seed-set row reports (``<figure>_seed_min`` / ``_seed_max``)."""


def _strata(metrics: Sequence[EpisodeMetrics]) -> dict[str, list[EpisodeMetrics]]:
    groups: dict[str, list[EpisodeMetrics]] = {}
    for m in metrics:
        groups.setdefault(m.train_seed, []).append(m)
    return groups


def _pooled(metrics: Sequence[EpisodeMetrics], key: str) -> np.ndarray:
    arrays = [m.compute_steps.get(key, np.empty(0)) for m in metrics]
    return np.concatenate(arrays) if arrays else np.empty(0)


def _figures(metrics: Sequence[EpisodeMetrics], settings: IntervalSettings, with_intervals: bool
             ) -> dict[str, Any]:
    """The figures of one set of episodes, with their intervals (stratified by ``train_seed``)."""
    groups = list(_strata(metrics).values())
    rows: dict[str, Any] = {}

    def rate(name: str, pick: Callable[[EpisodeMetrics], bool]) -> None:
        est = rate_interval([[pick(m) for m in g] for g in groups], settings) if with_intervals else \
            (float(np.mean([pick(m) for m in metrics])), math.nan, math.nan)
        rows[name], rows[name + "_lo"], rows[name + "_hi"] = scaled(est, 100.0)

    def mean(name: str, pick: Callable[[EpisodeMetrics], float], factor: float = 1.0,
             keep: Callable[[EpisodeMetrics], bool] = lambda m: True, statistic: Callable = np.mean) -> None:
        strata = [[pick(m) for m in g if keep(m)] for g in groups]
        if with_intervals:
            est = two_level_bootstrap(strata, statistic, settings)
        else:
            values = np.array([v for s in strata for v in s], dtype=np.float64)
            values = values[np.isfinite(values)]
            est = (float(statistic(values)) if values.size else math.nan, math.nan, math.nan)
        rows[name], rows[name + "_lo"], rows[name + "_hi"] = scaled(est, factor)

    rate("reached_pct", lambda m: m.reached)
    rate("lost_pct", lambda m: m.outcome == "lost")
    rate("never_pct", lambda m: m.outcome == "never")
    rate("crashed_pct", lambda m: m.crashed)
    mean("time_to_formation_s", lambda m: m.time_to_formation, keep=lambda m: m.reached)
    mean("final_rms_cm", lambda m: m.final_rms, 100.0, keep=lambda m: not m.crashed)
    mean("connected_pct", lambda m: m.connected, 100.0)
    mean("speed_violation_pct", lambda m: m.speed_violations, 100.0)
    mean("effort", lambda m: m.effort)
    mean("leader_velocity_error", lambda m: m.leader_velocity_error)
    # compute: the median over the episodes' medians, with its bootstrap interval; p99 over the pooled steps
    mean("follower_compute_ms", lambda m: m.follower_compute_ms, statistic=np.median)
    mean("leader_compute_ms", lambda m: m.leader_compute_ms, statistic=np.median)
    return rows


def summarise(metrics: Sequence[EpisodeMetrics], settings: IntervalSettings | None = DEFAULT_INTERVALS
              ) -> dict[str, Any]:
    """Aggregate episode metrics into one table row (numbers only): every figure of ``INTERVAL_FIGURES`` with its
    95 % interval (``<figure>_lo``, ``<figure>_hi``; ``settings=None`` skips the intervals, NaN), the compute p99
    and CPU medians over the pooled steps (first calls left out), the mean first-call cost, and for a seed-set
    controller the number of training seeds and the per-seed spread of ``SEED_SPREAD_FIGURES``."""
    n = len(metrics)
    if n == 0:
        raise ValueError("summarise needs at least one episode")
    with_intervals = settings is not None
    settings = settings or DEFAULT_INTERVALS
    groups = _strata(metrics)
    rms = [m.final_rms for m in metrics if not m.crashed]

    def p99(key: str) -> float:
        values = _pooled(metrics, key)
        return float(np.percentile(values, 99)) if values.size else float("nan")

    first = [m.first_call_ms for m in metrics if np.isfinite(m.first_call_ms)]
    row: dict[str, Any] = {
        "episodes": n,
        "train_seeds": len(groups) if any(groups) else 0,
        "crashes": sum(m.crashed for m in metrics),
        **_figures(metrics, settings, with_intervals),
        "final_rms_cm_std": 100.0 * float(np.std(rms)) if rms else float("nan"),
        "peak_speed": float(np.max([m.peak_speed for m in metrics])),
        "follower_compute_p99_ms": p99("follower_wall"),
        "leader_compute_p99_ms": p99("leader_wall"),
        "follower_cpu_ms": median_or_nan(_pooled(metrics, "follower_cpu")),
        "leader_cpu_ms": median_or_nan(_pooled(metrics, "leader_cpu")),
        "first_call_ms": float(np.mean(first)) if first else float("nan"),
        **{name: finite_mean([getattr(m, name) for m in metrics]) for name in ("solver_not_ok_pct", "budget_hit_pct")},
    }
    if len(groups) > 1:
        per_seed = [_figures(g, settings, False) for g in groups.values()]
        for name in SEED_SPREAD_FIGURES:
            values = [f[name] for f in per_seed if math.isfinite(f[name])]
            row[name + "_seed_min"] = min(values) if values else float("nan")
            row[name + "_seed_max"] = max(values) if values else float("nan")
    row.update(settings.columns() if with_intervals else {})
    return row


@dataclass
class EvaluationResult:
    """Rows (``controller``, ``leader`` and the ``summarise`` figures), episodes, trajectories and written files."""

    rows: list[dict]
    episodes: dict[tuple[str, str], list[EpisodeMetrics]]
    trajectories: dict[tuple[str, str], list[Trajectory]]
    files: dict[str, Path]


def evaluate(
    controllers: str | Sequence[str] = "nmpc,ppo,pd",
    scenario: Any = "paper-2",
    episodes: int = 20,
    seed: int = EVAL_SEED_BASE,
    out: str | Path | None = "evaluation",
    max_cycles: int | None = None,
    leaders: str | Sequence[str] | None = None,
    env_options: dict | None = None,
    nmpc_kwargs: dict | None = None,
    plots: bool = True,
    progress: bool = False,
    log: Callable[[str], None] | None = print,
    workers: int = 1,
    address: str | None = None,
    intervals: IntervalSettings = DEFAULT_INTERVALS,
) -> EvaluationResult:
    """Fly every controller with every leader on the same seeds; write ``table.md``, ``table.csv``,
    ``episodes.csv`` and the plots into ``out`` (unless ``out`` is None).

    Args:
        controllers: follower controllers, ``"nmpc,ppo:PATH,pd"`` or a list; ``ppo:DIR/*`` (or a folder with a
            ``seeds.json``) is a seed set: every training run flies every seed, and the row aggregates them.
        scenario: scenario name or ``Scenario``.
        episodes: episodes per controller and leader (seeds ``seed .. seed + episodes - 1``).
        seed: the first evaluation seed (default ``baselines.seeds.EVAL_SEED_BASE``; a learned controller's
            training seeds may not be among the evaluation seeds).
        max_cycles: episode length (default: the scenario's, 800 steps = 40 s).
        leaders: ``"nmpc,pd"`` etc. (the registry's leading controllers); default both when the NMPC imports,
            else ``pd``.
        env_options: options of ``formation_env.parallel_env`` (noise, message loss ...).
        nmpc_kwargs: passed to ``baselines.nmpc.make_policies``.
        plots: write the two plots (skipped with a warning when matplotlib does not import).
        workers: processes the episodes of controllers without a batched form are spread over (1: this
            process); ``address``: a Ray cluster instead (``baselines.cells``).
        intervals: how the intervals are computed (``baselines.intervals``).
    """
    specs = parse_controllers(controllers)
    leader_list = parse_leaders(leaders)
    check_available(specs, leader_list)
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be an int >= 1, got {episodes!r}")
    seeds = [seed + i for i in range(episodes)]
    for spec in specs:
        spec.check_training_seeds(seeds)
    if out is not None:
        check_writable(Path(out))  # before flying a single episode
    from baselines.cells import Cell, run_cells

    # a controller that flies its own leader flies once, not once per requested leader
    runs = [(leader, spec) for i, leader in enumerate(leader_list) for spec in specs
            if i == 0 or not spec.entry.own_leader]
    keys: list[tuple[str, str]] = []
    for leader, spec in runs:
        key = (spec.label, leader_label(spec, leader))
        while key in keys:  # the same controller named twice
            key = (key[0] + "'", key[1])
        keys.append(key)
    cells = [Cell(key, scenario, dict(env_options or {}), spec.members(), leader, tuple(seeds), max_cycles,
                  nmpc_kwargs) for key, (leader, spec) in zip(keys, runs)]
    bar = None
    if progress:
        from tqdm import tqdm

        n_steps = formation_env.parallel_env(scenario, max_cycles=max_cycles, **(env_options or {})).max_cycles
        bar = tqdm(total=sum(len(c.members) for c in cells) * episodes * n_steps, unit="step", desc="evaluate")
    try:
        results = run_cells(cells, workers, address, keep_trajectories=True,
                            progress=bar.update if bar is not None else None)
    finally:
        if bar is not None:
            bar.close()
    rows: list[dict] = []
    all_metrics: dict[tuple[str, str], list[EpisodeMetrics]] = {}
    all_trajs: dict[tuple[str, str], list[Trajectory]] = {}
    for key, (metrics, trajs) in zip(keys, results):
        all_trajs[key], all_metrics[key] = trajs, metrics
        row = {"controller": key[0], "leader": key[1], **summarise(metrics, intervals)}
        rows.append(row)
        if log is not None:
            log(f"{key[0]:>12s} | leader {key[1]:4s} | reached {row['reached_pct']:5.1f} % | "
                f"final RMS {row['final_rms_cm']:6.2f} cm | ttf {row['time_to_formation_s']:5.2f} s | "
                f"compute {row['follower_compute_ms']:.3f} ms")
    files: dict[str, Path] = {}
    if out is not None:
        try:
            files = write_outputs(Path(out), rows, all_metrics, all_trajs, plots=plots,
                                  header=_header(scenario, episodes, seed, max_cycles, env_options), log=log,
                                  intervals=intervals)
        except OSError as exc:  # keep the results: print the table, then say what failed
            if log is not None:
                log(markdown_table(rows))
            raise OSError(f"could not write the evaluation results to {out} ({exc}); the table is printed above"
                          ) from exc
    return EvaluationResult(rows, all_metrics, all_trajs, files)


def check_writable(out: Path) -> None:
    """Create ``out`` and write a probe file into it, or raise ``OSError`` saying that ``out`` is not writable."""
    import tempfile

    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out, prefix=".write-test-"):
            pass
    except OSError as exc:
        reason = exc.strerror or str(exc)
        raise OSError(f"output folder {str(out)!r} is not writable: {reason}") from exc


def _header(scenario: Any, episodes: int, seed: int, max_cycles: int | None, env_options: dict | None) -> str:
    name = scenario if isinstance(scenario, str) else getattr(scenario, "name", str(scenario))
    length = "" if max_cycles is None else f", max_cycles {max_cycles}"
    opts = "" if not env_options else f", options {env_options}"
    return f"Scenario `{name}`, {episodes} episodes (seeds {seed}..{seed + episodes - 1}){length}{opts}."


COLUMNS = [
    ("controller", "controller", "{}"),
    ("leader", "leader", "{}"),
    ("episodes", "episodes", "{:d}"),
    ("reached_pct", "reached and held [%]", "{:.0f}"),
    ("lost_pct", "reached, lost [%]", "{:.0f}"),
    ("never_pct", "never reached [%]", "{:.0f}"),
    ("crashed_pct", "crashed [%]", "{:.0f}"),
    ("time_to_formation_s", "time to formation [s]", "{:.2f}"),
    ("final_rms_cm", "final RMS error [cm]", "{:.2f}"),
    ("connected_pct", "connected [% steps]", "{:.1f}"),
    ("speed_violation_pct", "speed violations [% steps]", "{:.2f}"),
    ("peak_speed", "peak follower speed [m/s]", "{:.3f}"),
    ("effort", "control effort", "{:.2e}"),
    ("follower_compute_ms", "follower compute p50 [ms/step]", "{:.3f}"),
    ("follower_compute_p99_ms", "follower p99 [ms]", "{:.3f}"),
    ("follower_cpu_ms", "follower CPU p50 [ms]", "{:.3f}"),
    ("leader_compute_ms", "leader compute p50 [ms/step]", "{:.3f}"),
    ("first_call_ms", "first call [ms]", "{:.1f}"),
    ("leader_velocity_error", "leader e_vL [m/s]", "{:.4f}"),
]
"""The ``table.md`` columns: (key, title, format). A figure with ``<key>_lo`` / ``<key>_hi`` in its row is printed
with its interval, ``0.48 [0.41, 0.55]``."""


def format_cell(row: dict, key: str, fmt: str) -> str:
    """One table cell: the figure, ``[lo, hi]`` when the row has its interval, ``-`` when undefined."""
    value = row[key]
    if isinstance(value, float) and not math.isfinite(value):
        return "-"
    if fmt == "{:d}":
        return fmt.format(int(value))
    if isinstance(value, str):
        return fmt.format(value)
    if key + "_lo" in row:
        return format_interval(value, row[key + "_lo"], row[key + "_hi"], fmt)
    return fmt.format(value)


def markdown_table(rows: Sequence[dict], columns: Sequence[tuple[str, str, str]] = COLUMNS) -> str:
    """The rows as a Markdown table (``columns``: (key, title, format) each; ``-`` for an undefined figure; a figure
    with an interval as ``value [lo, hi]``)."""
    lines = ["| " + " | ".join(title for _, title, _ in columns) + " |",
             "|" + "|".join("---" for _ in columns) + "|"]
    for row in rows:
        lines.append("| " + " | ".join(format_cell(row, key, fmt) for key, _, fmt in columns) + " |")
    return "\n".join(lines)


def write_csv(path: Path, rows: Sequence[dict]) -> Path:
    """``rows`` as a CSV, the union of their keys as columns in first-seen order (a seed-set row has more)."""
    fields = list(dict.fromkeys(k for row in rows for k in row))
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)
    return path


def write_outputs(out: Path, rows: Sequence[dict], metrics: dict, trajs: dict, plots: bool = True,
                  header: str = "", log: Callable[[str], None] | None = print,
                  intervals: IntervalSettings = DEFAULT_INTERVALS) -> dict[str, Path]:
    """Write ``table.md``, ``table.csv``, ``episodes.csv`` and (optionally) the two plots into ``out``; without
    matplotlib the plots are skipped with a warning (logged and written into ``table.md``)."""
    out.mkdir(parents=True, exist_ok=True)
    files = {"table_md": out / "table.md", "table_csv": out / "table.csv", "episodes_csv": out / "episodes.csv"}
    note = ""
    if plots:
        try:
            files["trajectories_png"] = plot_trajectories(trajs, out / "trajectories.png")
            files["formation_error_png"] = plot_formation_error(trajs, out / "formation_error.png")
        except ImportError as exc:
            note = f"\n\nNo plots: matplotlib does not import ({exc}); pip install 'formation-env[render]'."
            if log is not None:
                log(f"WARNING: no plots written, matplotlib does not import ({exc})")
    text = (header + "\n\n" if header else "") + markdown_table(rows) + "\n\n" + _legend(intervals) + note + "\n"
    files["table_md"].write_text(text)
    write_csv(files["table_csv"], rows)
    write_csv(files["episodes_csv"], [{"controller": label, "leader": leader, **m.row()}
                                      for (label, leader), items in metrics.items() for m in items])
    return files


def rule_text() -> str:
    """The held-formation rule, said in every table."""
    return (f"Reached and held: every follower in the team within {FORMATION_THRESHOLD * 100:.0f} cm of its slot "
            f"without a break for at least the last {HOLD_SECONDS:g} s of the episode, no crash; reached, lost: within "
            "the band at some step, not held so; never reached: at no step. Time to formation: from when it "
            "stays in the band to the end, mean over the held episodes.")


def _legend(intervals: IntervalSettings = DEFAULT_INTERVALS) -> str:
    return (rule_text() + f" Final RMS: over the followers and the last {FINAL_FRACTION:.0%} of the episode, mean "
            "over episodes without a crash. Effort: mean ||(u - u_hover) / u_scale||^2 per follower step. Compute: "
            "median over episodes of each episode's median wall time per policy call on this machine, first call "
            "of each policy excluded (its cost in `first call`); p99 over the pooled steps; CPU: process time. "
            + intervals.describe())


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _leaders(trajs: dict) -> list[str]:
    return list(dict.fromkeys(leader for _, leader in trajs))


def plot_trajectories(trajs: dict[tuple[str, str], list[Trajectory]], path: Path) -> Path:
    """XY trajectories of the first episode of every controller, overlaid (one panel per leader)."""
    plt = _pyplot()
    leaders = _leaders(trajs)
    fig, axes = plt.subplots(len(leaders), 1, figsize=(9, 4.2 * len(leaders)), squeeze=False)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, leader in zip(axes[:, 0], leaders):
        keys = [k for k in trajs if k[1] == leader]
        for c, key in enumerate(keys):
            traj = trajs[key][0]
            color = colors[c % len(colors)]
            for j in range(traj.positions.shape[1]):
                xy = traj.positions[:, j, :2]
                ax.plot(xy[:, 0], xy[:, 1], color=color, lw=1.6 if j == 0 else 1.0, ls="-" if j else "--",
                        label=key[0] if j == 1 else None)
                ax.plot(*xy[0], "o", color=color, ms=3)
            ax.plot(traj.slots[-1, :, 0], traj.slots[-1, :, 1], "x", color=color, ms=7)
        ax.set_title(f"Trajectories, first episode (leader: {leader}; dashed = leader, x = final slots)")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_formation_error(trajs: dict[tuple[str, str], list[Trajectory]], path: Path) -> Path:
    """Formation error (mean over followers) against time: mean over episodes and the 10-90 % band."""
    plt = _pyplot()
    leaders = _leaders(trajs)
    fig, axes = plt.subplots(len(leaders), 1, figsize=(9, 3.8 * len(leaders)), squeeze=False)
    for ax, leader in zip(axes[:, 0], leaders):
        for key in [k for k in trajs if k[1] == leader]:
            runs = trajs[key]
            n = max(len(t.t) for t in runs)
            errors = np.full((len(runs), n), np.nan)
            for i, traj in enumerate(runs):
                errors[i, : len(traj.t)] = traj.formation_error.mean(axis=1)
            t = max(runs, key=lambda tr: len(tr.t)).t
            with np.errstate(all="ignore"):
                mean = np.nanmean(errors, axis=0)
                lo, hi = np.nanpercentile(errors, 10, axis=0), np.nanpercentile(errors, 90, axis=0)
            line, = ax.plot(t, mean, label=f"{key[0]} (mean)")
            ax.fill_between(t, lo, hi, color=line.get_color(), alpha=0.2)
        ax.axhline(FORMATION_THRESHOLD, color="k", ls="--", lw=0.8, label=f"{FORMATION_THRESHOLD * 100:.0f} cm")
        ax.set_yscale("log")
        ax.set_xlabel("t [s]")
        ax.set_ylabel("formation error [m]")
        ax.set_title(f"Formation error over {len(next(iter(trajs.values())))} episodes (band 10-90 %; "
                     f"leader: {leader})")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
