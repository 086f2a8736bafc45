"""The robustness suite: every controller under every named condition, on the same seeds, with one leader.

``formation-env evaluate --suite robustness [--quick] [--conditions nominal,wind] [--controllers ...] --out DIR``

A *condition* is a set of env options (``formation_env.EnvConfig``): sensing noise, broadcast loss and delay,
model mismatch, wind, actuator faults, a follower failure, random starts and another reference path. Every
condition also sets ``ground=True`` (``COMMON_OPTIONS``): a quad that reaches z = 0 has crashed (termination
"ground") instead of falling forever, so a fall is counted as the crash it is.

Every controller of the registry (``baselines.controllers``; default ``nmpc, ppo, ppo-robust, pd``) flies the
followers with the requested leader (default the NMPC) in episodes with seeds ``seed .. seed + episodes - 1``, the
same seeds in every condition: the same starts, noise and gusts for every controller. Episodes are recorded by
``baselines.rollout.run_episode`` and measured by ``baselines.evaluate.episode_metrics`` / ``summarise`` (the
definitions of ``formation-env evaluate``), never from a training reward. A default controller that cannot be built
here (the robust PPO file not trained yet, the NMPC without CasADi) is skipped with a warning, printed and written
into ``suite.md``; a controller named explicitly that cannot be built is an error.

Outputs in ``--out``: ``suite.md`` (the command, seeds, the condition table, then one row per condition and
controller), ``suite.csv`` (the same rows, every ``summarise`` figure), ``suite_episodes.csv`` (one row per
episode) and ``suite_heatmap.png`` (controllers x conditions: share of episodes reaching the formation, the final
RMS error annotated; needs matplotlib, skipped with a note without it).
"""

from __future__ import annotations

import hashlib
import json
import pickle
import shlex
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import formation_env
from baselines import controllers as registry
from baselines.aggregate import aggregate_rows, plot_profiles
from baselines.cells import Cell, run_cells
from baselines.evaluate import (
    FINAL_FRACTION,
    ControllerSpec,
    EpisodeMetrics,
    check_writable,
    leader_label,
    markdown_table,
    parse_controllers,
    parse_leaders,
    rule_text,
    summarise,
    write_csv,
)
from baselines.intervals import DEFAULT_INTERVALS, IntervalSettings, intervals_overlap
from baselines.seeds import EVAL_SEED_BASE

SUITES = ("robustness",)
DEFAULT_CONTROLLERS = "nmpc,ppo,ppo-robust,pd"
DEFAULT_LEADERS = "nmpc"
DEFAULT_EPISODES = 20
QUICK_EPISODES = 2
QUICK_MAX_CYCLES = 300
"""``--quick``: 2 episodes of 300 steps (15 s, so the follower failure at 10 s and the thrust loss at 10 s happen,
and the last quarter the final RMS is taken over, 3.75 s, comes after them)."""
COMMON_OPTIONS: dict[str, Any] = {"ground": True}
"""Env options of every condition: a ground plane at z = 0 (reaching it is a crash)."""


@dataclass(frozen=True)
class Condition:
    """A named condition of the suite: env options (``formation_env.EnvConfig``) and what they model.

    Attributes:
        name: the name for ``--conditions``.
        options: env options of this condition (``COMMON_OPTIONS`` are added to every condition).
        summary: what is perturbed, with the values and their units.
        rationale: why these values are physically sensible for the airframe (``QuadrotorParams``: 0.68 kg, hover
            thrust m g = 6.67 N, v_max = 0.1 m/s).
    """

    name: str
    options: dict[str, Any] = field(default_factory=dict)
    summary: str = ""
    rationale: str = ""

    @property
    def env_options(self) -> dict[str, Any]:
        """``COMMON_OPTIONS`` plus this condition's options."""
        return {**COMMON_OPTIONS, **self.options}


ROBUSTNESS_CONDITIONS: tuple[Condition, ...] = (
    Condition("nominal", {}, "the paper's conditions (eq. 19 path, displaced start, ideal sensing and broadcast)",
              "reference row"),
    Condition("noise", {"range_noise_std": 0.02, "bearing_noise_std": 0.02},
              "white Gaussian range noise 2 cm and bearing noise 0.02 rad (1.1 deg) on every measurement (eq. 6)",
              "relative sensing on board (camera / UWB class) is good to a few cm at 1 m; 0.02 rad is 2 cm "
              "across at the 1 m slot distance"),
    Condition("loss", {"message_loss": 0.3}, "each follower misses 30 % of the leader's broadcasts (eq. 8)",
              "a congested or shadowed radio link"),
    Condition("delay", {"message_delay": 5}, "the broadcast arrives 5 control steps (0.25 s) late",
              "a multi-hop or heavily buffered link; 0.25 s is 2.5 cm of leader travel at v_max"),
    Condition("mass", {"mass_scale": 1.2}, "every quad 20 % heavier than the controllers' model (0.82 kg)",
              "a 136 g payload or a larger battery on a 0.68 kg airframe; hover needs 8.0 N of the 26.7 N maximum"),
    Condition("mass-followers", {"mass_scale": 1.2, "airframe_leader": False},
              "the followers 20 % heavier than the model, the leader nominal",
              "the same payload on the followers only: under mass the NMPC leader itself sinks (it has no integral "
              "action), and then every follower controller crashes with it"),
    Condition("airframe", {"airframe_spread": 0.1},
              "per episode and quad: mass, inertia, thrust and torque gains each x U[0.9, 1.1]",
              "build-to-build spread of frames, motors and batteries (+-10 %)"),
    Condition("wind", {"wind_force": (0.15, 0.0, 0.0), "wind_gust_std": 0.1, "wind_gust_tau": 2.0},
              "a steady 0.15 N force along +x plus Ornstein-Uhlenbeck gusts of 0.1 N std per axis (tau 2 s)",
              "drag 0.5 rho C_d A v^2 with C_d A ~ 0.05 m^2 in a 2.5 m/s breeze is ~0.19 N (3 % of the weight); "
              "+-1 m/s gusts change it by ~0.15 N"),
    Condition("motor-lag", {"motor_lag": 0.05}, "first-order lag of 50 ms between commanded and applied input",
              "a sluggish motor / ESC (RotorS' Hummingbird: 12.5 ms up, 25 ms down); one control period"),
    Condition("thrust-loss", {"thrust_loss": 0.2, "thrust_loss_follower": 1, "thrust_loss_time": 10.0},
              "follower 1 loses 20 % of its thrust and torque from t = 10 s",
              "a chipped propeller or a weak motor; the follower can still hover (26.7 N max x 0.8 >> 6.67 N)"),
    Condition("failure", {"failure_follower": 1, "failure_time": 10.0},
              "follower 1's motors stop at t = 10 s: it falls and leaves the team; the others keep the formation",
              "a dead battery or motor; the figures are over the followers still in the team"),
    Condition("random-start", {"random_start": True},
              "random starts (formation_env.RandomStart defaults): yaw up to 180 deg, tilt up to 20 deg, speed up to "
              "0.3 m/s, followers displaced up to 0.5 m from their slots, the leader at 2 m (not 1 m)",
              "a hand launch or a start from a previous manoeuvre, not the paper's level start at rest"),
    Condition("random-path", {"reference_path": "random"},
              "a random smooth horizontal reference velocity per episode (formation_env.paths.RandomSmoothPath, "
              "speed at most 0.8 v_max) instead of eq. 19",
              "leader paths beyond the one the paper (and the training) flew"),
)
SUITE_CONDITIONS: dict[str, tuple[Condition, ...]] = {"robustness": ROBUSTNESS_CONDITIONS}


def condition_names(suite: str = "robustness") -> list[str]:
    """The condition names of ``suite``, in table order."""
    return [c.name for c in suite_conditions(suite)]


def suite_conditions(suite: str = "robustness") -> tuple[Condition, ...]:
    """The conditions of ``suite``; ``ValueError`` listing the suites if there is no such suite."""
    if suite not in SUITE_CONDITIONS:
        raise ValueError(f"unknown suite {suite!r}; valid: {', '.join(SUITE_CONDITIONS)}")
    return SUITE_CONDITIONS[suite]


def select_conditions(text: str | Sequence[str] | None, suite: str = "robustness") -> list[Condition]:
    """``"nominal,wind"`` (or a list; None = all) -> the named conditions of ``suite``, in the order given.

    Raises ``ValueError`` naming unknown or repeated conditions and listing the valid ones, and naming the env options
    a condition needs that this ``formation_env`` does not have.
    """
    available = {c.name: c for c in suite_conditions(suite)}
    if text is None:
        chosen = list(available)
    else:
        chosen = [t.strip() for t in (text.split(",") if isinstance(text, str) else text) if t.strip()]
        if not chosen:
            raise ValueError(f"no conditions given; valid: {', '.join(available)}")
    unknown = [c for c in chosen if c not in available]
    if unknown:
        raise ValueError(f"unknown condition(s) {unknown} in suite {suite!r}; valid: {', '.join(available)}")
    repeated = sorted({c for c in chosen if chosen.count(c) > 1})
    if repeated:
        raise ValueError(f"condition(s) {repeated} named more than once")
    conditions = [available[c] for c in chosen]
    valid_options = set(formation_env.EnvConfig.option_names())
    for condition in conditions:
        missing = sorted(set(condition.env_options) - valid_options)
        if missing:
            raise ValueError(f"condition {condition.name!r} needs env option(s) {missing}, which this formation_env "
                             f"({formation_env.__file__}) does not have")
    return conditions


@dataclass
class SuiteResult:
    """Rows (``condition``, ``controller``, ``leader`` and the ``summarise`` figures), per-episode metrics keyed by
    (condition, controller, leader), the controllers skipped (label -> reason), the files written, the wall time
    [s], and whether a Ctrl-C stopped the suite early (then the rows are the complete ones, and ``suite.md`` says
    that the table is partial; no file is written when no row is complete)."""

    rows: list[dict]
    episodes: dict[tuple[str, str, str], list[EpisodeMetrics]]
    skipped: dict[str, str]
    files: dict[str, Path]
    seconds: float = 0.0
    interrupted: bool = False
    aggregate: list[dict] = field(default_factory=list)


def resolve_size(quick: bool, episodes: int | None, max_cycles: int | None) -> tuple[int, int | None]:
    """``(episodes, max_cycles)``: the given values, else the ``--quick`` or the full defaults."""
    if episodes is None:
        episodes = QUICK_EPISODES if quick else DEFAULT_EPISODES
    if max_cycles is None and quick:
        max_cycles = QUICK_MAX_CYCLES
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if max_cycles is not None and max_cycles < 1:
        raise ValueError(f"max_cycles must be >= 1, got {max_cycles}")
    return episodes, max_cycles


def _usable_controllers(specs: list[ControllerSpec], explicit: bool, log: Callable[[str], None] | None
                        ) -> tuple[list[ControllerSpec], dict[str, str]]:
    """The specs that can be built here, and the skipped ones (label -> reason). A controller named explicitly
    that cannot be built is a ``RuntimeError``; a default one is skipped with a warning."""
    usable, skipped = [], {}
    for spec in specs:
        problem = spec.entry.problem()
        if problem is None:
            usable.append(spec)
        elif explicit:
            raise RuntimeError(f"controller {spec.label!r} cannot be built here: {problem}")
        else:
            skipped[spec.label] = problem
            if log is not None:
                log(f"WARNING: skipping controller {spec.label!r}: {problem}")
    if not usable:
        raise RuntimeError(f"no controller of {[s.label for s in specs]} can be built here: {skipped}")
    return usable, skipped


def run_suite(
    suite: str = "robustness",
    controllers: str | Sequence[str] | None = None,
    conditions: str | Sequence[str] | None = None,
    scenario: str = "paper-2",
    episodes: int | None = None,
    seed: int = EVAL_SEED_BASE,
    max_cycles: int | None = None,
    leaders: str | Sequence[str] | None = DEFAULT_LEADERS,
    quick: bool = False,
    out: str | Path | None = "suite",
    nmpc_kwargs: dict | None = None,
    plots: bool = True,
    progress: bool = False,
    log: Callable[[str], None] | None = print,
    command: str | None = None,
    workers: int = 1,
    address: str | None = None,
    resume: bool = False,
    intervals: IntervalSettings = DEFAULT_INTERVALS,
) -> SuiteResult:
    """Fly every controller under every condition of ``suite`` on the same seeds; write ``suite.md``,
    ``suite.csv``, ``suite_episodes.csv``, ``suite_aggregate.csv``, ``suite_heatmap.png`` and ``suite_profile.png``
    into ``out`` (unless ``out`` is None).

    Args:
        suite: the suite name (``SUITES``).
        controllers: follower controllers of the registry (``"nmpc,ppo:PATH,pd"`` or a list; ``ppo:DIR/*`` a seed
            set); None = the default ``nmpc,ppo,ppo-robust,pd``, of which those that cannot be built here are
            skipped with a warning.
        conditions: condition names (``"nominal,wind"`` or a list); None = all of the suite.
        scenario: built-in scenario name.
        episodes: episodes per condition and controller (seeds ``seed .. seed + episodes - 1``); None: 20, or 2
            with ``quick``.
        seed: the first evaluation seed (default ``baselines.seeds.EVAL_SEED_BASE``).
        max_cycles: episode length [steps]; None: the scenario's (800 = 40 s), or 300 with ``quick``.
        leaders: the leader(s) every controller flies with (default the NMPC).
        quick: the ``--quick`` size (see ``QUICK_EPISODES``, ``QUICK_MAX_CYCLES``); said in ``suite.md``.
        nmpc_kwargs: passed to ``baselines.nmpc.make_policies`` wherever the NMPC flies.
        progress: one tqdm bar over every step of every condition, controller and episode.
        command: the command line for the ``suite.md`` header (default: rebuilt from the arguments).
        workers: processes the cells without a batched form are spread over (``baselines.cells``); ``address``: a
            Ray cluster instead.
        resume: keep the finished cells of an earlier run with the same settings in ``out/cells`` and fly only the
            others (every finished cell is saved there as it completes, so an interrupted run can resume).
        intervals: how the intervals are computed (``baselines.intervals``).
    """
    started = time.perf_counter()
    chosen = select_conditions(conditions, suite)
    explicit = controllers is not None
    specs = parse_controllers(DEFAULT_CONTROLLERS if controllers is None else controllers)
    leader_list = parse_leaders(leaders)
    for name in leader_list:
        problem = registry.get(name).problem()
        if problem is not None:
            raise RuntimeError(f"leader {name!r} cannot be built here: {problem}")
    specs, skipped = _usable_controllers(specs, explicit, log)
    episodes, max_cycles = resolve_size(quick, episodes, max_cycles)
    seeds = tuple(seed + i for i in range(episodes))
    for spec in specs:
        spec.check_training_seeds(seeds)
    if resume and out is None:
        raise ValueError("resume needs an output folder (out)")
    if out is not None:
        check_writable(Path(out))  # before flying a single episode
    runs = [(leader, spec) for i, leader in enumerate(leader_list) for spec in specs
            if i == 0 or not spec.entry.own_leader]
    cells: list[Cell] = []
    for condition in chosen:
        for leader, spec in runs:
            key = (condition.name, spec.label, leader_label(spec, leader))
            while key in [c.key for c in cells]:  # the same controller named twice
                key = (key[0], key[1] + "'", key[2])
            cells.append(Cell(key, scenario, condition.env_options, spec.members(), leader, seeds, max_cycles,
                              nmpc_kwargs))
    store = CellStore(Path(out) / "cells", resume) if out is not None else None
    finished: dict[int, list[EpisodeMetrics]] = {}
    if store is not None:
        for i, cell in enumerate(cells):
            kept = store.load(cell, log)
            if kept is not None:
                finished[i] = kept
        if finished and log is not None:
            log(f"resume: {len(finished)} of {len(cells)} cells kept from {store.folder}")
    pending = [i for i in range(len(cells)) if i not in finished]
    bar = None
    if progress:
        from tqdm import tqdm

        total = sum(cells[i].steps() * len(cells[i].members) * episodes for i in pending)
        bar = tqdm(total=total, unit="step", desc=f"suite {suite}")

    def on_cell(index: int, metrics: list[EpisodeMetrics], _trajs: list) -> None:
        cell = cells[pending[index]]
        finished[pending[index]] = metrics
        if store is not None:
            store.save(cell, metrics)
        if log is not None:
            _log_row(log, {"condition": cell.key[0], "controller": cell.key[1], "leader": cell.key[2],
                           **summarise(metrics, None)}, bar)

    interrupted = False
    try:
        run_cells([cells[i] for i in pending], workers, address, on_cell=on_cell,
                  progress=bar.update if bar is not None else None)
    except KeyboardInterrupt:  # keep the cells that are complete, say that the table is partial
        interrupted = True
        if log is not None:
            log(f"suite interrupted: {len(finished)} of {len(cells)} rows complete" +
                (f"; resume with --resume (the finished cells are in {store.folder})" if store is not None else ""))
    finally:
        if bar is not None:
            bar.close()
    seconds = time.perf_counter() - started
    rows: list[dict] = []
    all_metrics: dict[tuple[str, str, str], list[EpisodeMetrics]] = {}
    for i, cell in enumerate(cells):
        if i in finished:
            all_metrics[cell.key] = finished[i]
            rows.append({"condition": cell.key[0], "controller": cell.key[1], "leader": cell.key[2],
                         **summarise(finished[i], intervals)})
    aggregate = aggregate_rows(all_metrics, intervals) if rows else []
    files: dict[str, Path] = {}
    if out is not None and rows:
        header = suite_header(suite, chosen, specs, leader_list, scenario, episodes, seed, max_cycles, quick,
                              skipped, command or _command(suite, controllers, conditions, scenario, episodes, seed,
                                                           max_cycles, leaders, quick, out), seconds, workers,
                              address, len(cells) - len(pending))
        if interrupted:
            header += (f"\n\n**Interrupted**: {len(rows)} of {len(cells)} rows (condition x controller) "
                       "complete; the table below is partial.")
        try:
            files = write_suite(Path(out), rows, all_metrics, header, plots=plots, log=log, aggregate=aggregate,
                                intervals=intervals)
        except OSError as exc:  # keep the results: print the table, then say what failed
            if log is not None:
                log(suite_table(rows))
            raise OSError(f"could not write the suite results to {out} ({exc}); the table is printed above") from exc
    return SuiteResult(rows, all_metrics, skipped, files, seconds, interrupted, aggregate)


class CellStore:
    """The finished cells of a suite run, one pickle each in ``folder`` (``out/cells``), for ``--resume``.

    A cell's file holds its settings (``Cell`` without the label) and its ``EpisodeMetrics``; ``load`` returns them
    only when the settings are the same as the cell asked for, and skips (with a warning) a file that does not
    load. Without ``resume`` the folder is emptied first: a new run never mixes with an old one.
    """

    def __init__(self, folder: Path, resume: bool) -> None:
        self.folder = folder
        self.resume = resume
        if folder.exists() and not resume:
            for old in folder.glob("*.pkl"):
                old.unlink()
        folder.mkdir(parents=True, exist_ok=True)

    @staticmethod
    def settings(cell: Cell) -> dict[str, Any]:
        """What a kept cell must share with the one asked for."""
        return {"key": list(cell.key), "scenario": cell.scenario, "env_options": repr(sorted(cell.env_options.items())),
                "members": [list(m) for m in cell.members], "leader": cell.leader, "seeds": list(cell.seeds),
                "max_cycles": cell.max_cycles, "nmpc_kwargs": repr(cell.nmpc_kwargs)}

    def path(self, cell: Cell) -> Path:
        digest = hashlib.sha256(json.dumps(self.settings(cell), sort_keys=True).encode()).hexdigest()[:16]
        name = "__".join(cell.key)
        safe = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in name)
        return self.folder / f"{safe}__{digest}.pkl"

    def save(self, cell: Cell, metrics: list[EpisodeMetrics]) -> None:
        from baselines.ppo.policy import write_atomic

        write_atomic(self.path(cell), pickle.dumps({"settings": self.settings(cell), "metrics": metrics}))

    def load(self, cell: Cell, log: Callable[[str], None] | None = None) -> list[EpisodeMetrics] | None:
        path = self.path(cell)
        if not self.resume or not path.exists():
            return None
        try:
            data = pickle.loads(path.read_bytes())
            ok = data["settings"] == self.settings(cell) and len(data["metrics"]) == len(cell.seeds) * len(
                cell.members) and all(isinstance(m, EpisodeMetrics) for m in data["metrics"])
        except Exception as exc:  # noqa: BLE001 - a corrupt file of any kind is flown again
            ok, data = False, None
            if log is not None:
                log(f"WARNING: resume: cell file {path} does not load ({type(exc).__name__}: {exc}); flying it again")
        return data["metrics"] if ok else None


def _log_row(log: Callable[[str], None], row: dict, bar: Any) -> None:
    text = (f"{row['condition']:>12s} | {row['controller']:>12s} | leader {row['leader']:4s} | reached "
            f"{row['reached_pct']:5.1f} % | final RMS {row['final_rms_cm']:6.2f} cm | crashes {row['crashes']}")
    if bar is None:
        log(text)
    else:
        with bar.external_write_mode():  # the line above the bar, not through it
            log(text)


def _command(suite: str, controllers: Any, conditions: Any, scenario: str, episodes: int, seed: int,
             max_cycles: int | None, leaders: Any, quick: bool, out: Any) -> str:
    def joined(value: Any) -> str:
        return value if isinstance(value, str) else ",".join(value)

    parts = ["formation-env", "evaluate", "--suite", suite]
    if quick:
        parts.append("--quick")
    if controllers is not None:
        parts += ["--controllers", joined(controllers)]
    if conditions is not None:
        parts += ["--conditions", joined(conditions)]
    parts += ["--scenario", scenario, "--episodes", str(episodes), "--seed", str(seed)]
    if max_cycles is not None:
        parts += ["--max-cycles", str(max_cycles)]
    if leaders is not None:
        parts += ["--leaders", joined(leaders)]
    if out is not None:
        parts += ["--out", str(out)]
    return shlex.join(parts)


def _format_options(options: dict[str, Any]) -> str:
    return ", ".join(f"`{k}={v!r}`" for k, v in options.items()) or "-"


def suite_header(suite: str, conditions: Sequence[Condition], specs: Sequence[ControllerSpec],
                 leaders: Sequence[str], scenario: str, episodes: int, seed: int, max_cycles: int | None,
                 quick: bool, skipped: dict[str, str], command: str, seconds: float, workers: int = 1,
                 address: str | None = None, kept: int = 0) -> str:
    """The ``suite.md`` header: command, size, seeds, controllers, how it ran, skipped controllers and the condition
    table."""
    steps = formation_env.parallel_env(scenario, max_cycles=max_cycles).max_cycles
    delta = formation_env.parallel_env(scenario).scenario.delta
    lines = [f"# Robustness suite `{suite}`", "", f"Command: `{command}`", ""]
    where = f"on the Ray cluster {address!r}" if address is not None else f"{workers} worker process(es)"
    size = (f"Scenario `{scenario}`, {episodes} episodes per condition and controller (seeds "
            f"{seed}..{seed + episodes - 1}, the same in every condition), {steps} steps ({steps * delta:g} s) "
            f"per episode; leader(s): {', '.join(leaders)}; followers: {', '.join(s.label for s in specs)}. "
            f"Wall time {seconds:.0f} s, {where}" + (f", {kept} cells kept from an earlier run (--resume)" if kept
                                                      else "") + ".")
    lines.append(size)
    if quick:
        lines += ["", f"**Quick size (`--quick`)**: {episodes} episodes of {steps} steps instead of "
                      f"{DEFAULT_EPISODES} of the scenario's length; a smoke test of the suite, not the measured "
                      "table."]
    for label, reason in skipped.items():
        lines += ["", f"**Skipped controller `{label}`**: {reason}."]
    lines += ["", f"Every condition also sets {_format_options(COMMON_OPTIONS)}: a quad reaching z = 0 has crashed.",
              "", "| condition | env options | what | why these values |", "|---|---|---|---|"]
    for c in conditions:
        lines.append(f"| {c.name} | {_format_options(c.options)} | {c.summary} | {c.rationale} |")
    return "\n".join(lines)


SUITE_COLUMNS = [
    ("condition", "condition", "{}"),
    ("controller", "followers", "{}"),
    ("leader", "leader", "{}"),
    ("episodes", "episodes", "{:d}"),
    ("reached_pct", "reached and held [%]", "{:.0f}"),
    ("lost_pct", "reached, lost [%]", "{:.0f}"),
    ("crashed_pct", "crashed [%]", "{:.0f}"),
    ("time_to_formation_s", "time to formation [s]", "{:.2f}"),
    ("final_rms_cm", "final RMS error [cm]", "{:.2f}"),
    ("speed_violation_pct", "speed violations [% steps]", "{:.2f}"),
    ("follower_compute_ms", "follower compute p50 [ms]", "{:.3f}"),
    ("follower_compute_p99_ms", "follower p99 [ms]", "{:.3f}"),
    ("leader_compute_ms", "leader compute p50 [ms]", "{:.3f}"),
    ("budget_hit_pct", "over budget [% calls]", "{:.1f}"),
]


def suite_table(rows: Sequence[dict]) -> str:
    """The rows as a Markdown table (columns ``SUITE_COLUMNS``; ``-`` for an undefined figure)."""
    return markdown_table(rows, SUITE_COLUMNS)


def _legend(intervals: IntervalSettings = DEFAULT_INTERVALS) -> str:
    return (rule_text() + f" Final RMS: formation error over the followers and the last {FINAL_FRACTION:.0%} of the "
            "episode, mean over the episodes without a crash. Crashed: episodes that ended before the time limit "
            "(flip, collision, ground). Speed violations: share of follower steps with ||v|| > v_max (eq. 3). "
            "Compute: median over the episodes of each episode's median wall time per policy call on this machine "
            "(first call of each policy excluded); p99 over the pooled steps. Over budget: share of the NMPC's calls "
            "(leader and followers) that stopped at or ended over its real-time budget of one control period of CPU "
            "time (`SolverOptions.budget`; `-` for a controller without one). `-`: no episode to average over. "
            "Every column of `suite.csv` (connected share, never reached, effort, CPU time, first-call cost, "
            "per-seed spread of a seed set) has its definition in `baselines.evaluate`. " + intervals.describe())


def time_shares(metrics: dict[tuple[str, str, str], list[EpisodeMetrics]]) -> dict[str, dict[str, float]]:
    """Share of the flying time (worker-seconds, ``EpisodeMetrics.wall_s``) per controller and per condition."""
    total = sum(m.wall_s for items in metrics.values() for m in items if np.isfinite(m.wall_s)) or float("nan")
    shares: dict[str, dict[str, float]] = {"controller": {}, "condition": {}}
    for (condition, controller, _), items in metrics.items():
        seconds = sum(m.wall_s for m in items if np.isfinite(m.wall_s))
        shares["controller"][controller] = shares["controller"].get(controller, 0.0) + seconds / total
        shares["condition"][condition] = shares["condition"].get(condition, 0.0) + seconds / total
    return shares


def _shares_text(metrics: dict[tuple[str, str, str], list[EpisodeMetrics]]) -> str:
    shares = time_shares(metrics)
    total = sum(m.wall_s for items in metrics.values() for m in items if np.isfinite(m.wall_s))
    parts = []
    for kind in ("controller", "condition"):
        ranked = sorted(shares[kind].items(), key=lambda kv: -kv[1])
        parts.append(f"per {kind}: " + ", ".join(f"{k} {v:.0%}" for k, v in ranked))
    return (f"Flying time {total:.0f} worker-seconds (episodes as flown, in whichever process); share "
            + "; ".join(parts) + ".")


def write_suite(out: Path, rows: Sequence[dict], metrics: dict[tuple[str, str, str], list[EpisodeMetrics]],
                header: str, plots: bool = True, log: Callable[[str], None] | None = print,
                aggregate: Sequence[dict] = (), intervals: IntervalSettings = DEFAULT_INTERVALS) -> dict[str, Path]:
    """Write ``suite.md``, ``suite.csv``, ``suite_episodes.csv``, ``suite_aggregate.csv`` and (if ``plots`` and
    matplotlib imports) the heat map and the performance profiles into ``out``; a missing matplotlib is noted in
    ``suite.md`` and logged, not an error."""
    from baselines.aggregate import aggregate_markdown

    out.mkdir(parents=True, exist_ok=True)
    files = {"suite_md": out / "suite.md", "suite_csv": out / "suite.csv", "episodes_csv": out / "suite_episodes.csv"}
    note = ""
    if plots:
        try:
            files["heatmap_png"] = plot_heatmap(rows, out / "suite_heatmap.png")
            if aggregate:
                files["profile_png"] = plot_profiles(metrics, out / "suite_profile.png", intervals)
        except ImportError as exc:
            note = f"\n\nNo plots: matplotlib does not import ({exc})."
            if log is not None:
                log(f"WARNING: no plots written, matplotlib does not import ({exc})")
    picture = "\n\n![heat map](suite_heatmap.png)" if "heatmap_png" in files else ""
    text = header + "\n\n" + suite_table(rows) + "\n\n" + _legend(intervals) + picture + note
    if aggregate:
        files["aggregate_csv"] = write_csv(out / "suite_aggregate.csv",
                                           [{**r, **intervals.columns()} for r in aggregate])
        text += ("\n\n## Across the conditions\n\n" + aggregate_markdown(aggregate) + "\n\nScore: "
                 "`baselines.aggregate.normalised_score` (1 = the paper NMPC's nominal final error 0.5 cm, 0 = 1 m "
                 "or a crash, log-scaled between). IQM: interquartile mean of the episodes scores over every "
                 "condition; intervals by the bootstrap stratified by condition (and training seed).")
        if "profile_png" in files:
            text += "\n\n![performance profiles](suite_profile.png)"
    text += "\n\n" + _shares_text(metrics) + "\n"
    files["suite_md"].write_text(text)
    write_csv(files["suite_csv"], rows)
    write_csv(files["episodes_csv"], [{"condition": c, "controller": label, "leader": leader, **m.row()}
                                      for (c, label, leader), items in metrics.items() for m in items])
    return files


def heatmap_grid(rows: Sequence[dict], leader: str, key: str = "reached_pct"
                 ) -> tuple[list[str], list[str], dict[str, np.ndarray]]:
    """``(controllers, conditions, grids)`` of one leader's rows: ``grids[name]`` (n_ctrl, n_cond) for ``key`` and
    its ``_lo`` / ``_hi``, ``final_rms_cm`` (with ``_lo`` / ``_hi``), ``crashes`` and ``episodes`` (NaN: no row)."""
    picked = [r for r in rows if r["leader"] == leader]
    ctrls = list(dict.fromkeys(r["controller"] for r in picked))
    conds = list(dict.fromkeys(r["condition"] for r in picked))
    names = [key, key + "_lo", key + "_hi", "final_rms_cm", "final_rms_cm_lo", "final_rms_cm_hi", "crashes",
             "episodes"]
    grids = {n: np.full((len(ctrls), len(conds)), np.nan) for n in names}
    for r in picked:
        i, j = ctrls.index(r["controller"]), conds.index(r["condition"])
        for n in names:
            grids[n][i, j] = r.get(n, np.nan)
    return ctrls, conds, grids


def best_overlap(lo: np.ndarray, hi: np.ndarray, estimate: np.ndarray, higher_is_better: bool) -> np.ndarray:
    """Per column (condition): True where a controller's interval overlaps the best controller's (its difference
    from the best is not resolved at this sample size)."""
    out = np.zeros(estimate.shape, dtype=bool)
    for j in range(estimate.shape[1]):
        column = estimate[:, j]
        if not np.isfinite(column).any():
            continue
        best = int(np.nanargmax(column) if higher_is_better else np.nanargmin(column))
        for i in range(estimate.shape[0]):
            out[i, j] = np.isfinite(column[i]) and intervals_overlap((lo[i, j], hi[i, j]), (lo[best, j], hi[best, j]))
    return out


def plot_heatmap(rows: Sequence[dict], path: Path) -> Path:
    """Controllers x conditions, per leader two panels: the episodes reached and held [%] and the final RMS error
    [cm] (log colour), each cell with its 95 % interval and the number of episodes; a cell whose interval overlaps
    the best controller's of that condition is framed (not resolved from the best); text colour follows the cell's
    brightness so it stays readable."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    leaders = list(dict.fromkeys(r["leader"] for r in rows))
    grids = [heatmap_grid(rows, leader) for leader in leaders]
    width = max(7.0, 1.25 * max(len(g[1]) for g in grids) + 2.5)
    heights = [h for g in grids for h in (0.75 * len(g[0]) + 1.4,) * 2]
    fig, axes = plt.subplots(len(heights), 1, figsize=(width, sum(heights)), squeeze=False,
                             gridspec_kw={"height_ratios": heights})
    for k, (leader, (ctrls, conds, g)) in enumerate(zip(leaders, grids)):
        panels = [("reached_pct", "RdYlGn", plt.Normalize(0, 100), True, "{:.0f} %", "reached and held [% episodes]"),
                  ("final_rms_cm", "RdYlGn_r", LogNorm(0.2, 200), False, "{:.2g} cm", "final RMS error [cm]")]
        for p, (name, cmap, norm, higher, fmt, label) in enumerate(panels):
            ax = axes[2 * k + p, 0]
            values = np.where(np.isfinite(g[name]), g[name], np.nan)
            shown = np.clip(values, 0.2, 200) if name == "final_rms_cm" else values
            image = ax.imshow(np.ma.masked_invalid(shown), cmap=cmap, norm=norm, aspect="auto")
            resolved = ~best_overlap(g[name + "_lo"], g[name + "_hi"], values, higher)
            colours = plt.get_cmap(cmap)(norm(np.nan_to_num(shown, nan=norm.vmin if name != "final_rms_cm" else 200)))
            for i in range(len(ctrls)):
                for j in range(len(conds)):
                    n = g["episodes"][i, j]
                    if np.isnan(n):
                        continue
                    if np.isfinite(values[i, j]):
                        text = fmt.format(values[i, j]) + f"\n[{fmt.format(g[name + '_lo'][i, j])}, " \
                            f"{fmt.format(g[name + '_hi'][i, j])}]".replace(" %", "").replace(" cm", "")
                    else:
                        text = "-"
                    text += f"\nn={n:.0f}" + (f", {g['crashes'][i, j]:.0f} crashed" if g["crashes"][i, j] else "")
                    r, gg, b, _ = colours[i, j]
                    dark = np.isfinite(values[i, j]) and 0.299 * r + 0.587 * gg + 0.114 * b < 0.5  # "-": white cell
                    ax.text(j, i, text, ha="center", va="center", fontsize=6.5, color="white" if dark else "black")
                    if not resolved[i, j] and np.isfinite(values[i, j]):
                        ax.add_patch(plt.Rectangle((j - 0.48, i - 0.48), 0.96, 0.96, fill=False, lw=1.6, ec="black"))
            ax.set_xticks(range(len(conds)), conds, rotation=35, ha="right", fontsize=8)
            ax.set_yticks(range(len(ctrls)), ctrls, fontsize=8)
            ax.set_title(f"{label}, leader {leader}: value [95 % interval], n episodes; framed = interval overlaps the "
                         "best controller's (not resolved)", fontsize=8)
            fig.colorbar(image, ax=ax, label=label, shrink=0.9)
    fig.tight_layout()
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path
