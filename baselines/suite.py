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

import csv
import shlex
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import formation_env
from baselines import controllers as registry
from baselines.evaluate import (
    FINAL_FRACTION,
    ControllerSpec,
    EpisodeMetrics,
    check_writable,
    fly,
    leader_label,
    make_policies,
    markdown_table,
    parse_controllers,
    parse_leaders,
    summarise,
)
from baselines.rollout import FORMATION_THRESHOLD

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
    seed: int = 0,
    max_cycles: int | None = None,
    leaders: str | Sequence[str] | None = DEFAULT_LEADERS,
    quick: bool = False,
    out: str | Path | None = "suite",
    nmpc_kwargs: dict | None = None,
    plots: bool = True,
    progress: bool = False,
    log: Callable[[str], None] | None = print,
    command: str | None = None,
) -> SuiteResult:
    """Fly every controller under every condition of ``suite`` on the same seeds; write ``suite.md``,
    ``suite.csv``, ``suite_episodes.csv`` and ``suite_heatmap.png`` into ``out`` (unless ``out`` is None).

    Args:
        suite: the suite name (``SUITES``).
        controllers: follower controllers of the registry (``"nmpc,ppo:PATH,pd"`` or a list); None = the default
            ``nmpc,ppo,ppo-robust,pd``, of which those that cannot be built here are skipped with a warning.
        conditions: condition names (``"nominal,wind"`` or a list); None = all of the suite.
        scenario: built-in scenario name.
        episodes: episodes per condition and controller (seeds ``seed .. seed + episodes - 1``); None: 20, or 2
            with ``quick``.
        max_cycles: episode length [steps]; None: the scenario's (800 = 40 s), or 300 with ``quick``.
        leaders: the leader(s) every controller flies with (default the NMPC).
        quick: the ``--quick`` size (see ``QUICK_EPISODES``, ``QUICK_MAX_CYCLES``); said in ``suite.md``.
        nmpc_kwargs: passed to ``baselines.nmpc.make_policies`` wherever the NMPC flies.
        progress: one tqdm bar over every step of every condition, controller and episode.
        command: the command line for the ``suite.md`` header (default: rebuilt from the arguments).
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
    if out is not None:
        check_writable(Path(out))  # before flying a single episode
    seeds = [seed + i for i in range(episodes)]
    runs = [(leader, spec) for i, leader in enumerate(leader_list) for spec in specs
            if i == 0 or not spec.entry.own_leader]
    envs = {c.name: formation_env.parallel_env(scenario, max_cycles=max_cycles, **c.env_options) for c in chosen}
    bar = None
    if progress:
        from tqdm import tqdm

        total = sum(env.max_cycles for env in envs.values()) * len(runs) * episodes
        bar = tqdm(total=total, unit="step", desc=f"suite {suite}")
    rows: list[dict] = []
    all_metrics: dict[tuple[str, str, str], list[EpisodeMetrics]] = {}
    interrupted = False
    try:
        for condition in chosen:
            env = envs[condition.name]
            for leader, spec in runs:
                policies = make_policies(env, spec, leader, nmpc_kwargs)
                metrics = []
                for s in seeds:
                    _, (m,) = fly(env, policies, [s], progress=bar.update if bar is not None else None)
                    metrics.append(m)
                    if bar is not None:  # an episode that ended early: its remaining steps count as done
                        bar.update(env.max_cycles - m.steps)
                key = (condition.name, spec.label, leader_label(spec, leader))
                while key in all_metrics:  # the same controller named twice
                    key = (key[0], key[1] + "'", key[2])
                all_metrics[key] = metrics
                row = {"condition": key[0], "controller": key[1], "leader": key[2], **summarise(metrics)}
                rows.append(row)
                if log is not None:
                    _log_row(log, row, bar)
            env.close()
    except KeyboardInterrupt:  # keep the rows that are complete, say that the table is partial
        interrupted = True
        if log is not None:
            log(f"suite interrupted: {len(rows)} of {len(chosen) * len(runs)} rows complete")
    finally:
        if bar is not None:
            bar.close()
    seconds = time.perf_counter() - started
    files: dict[str, Path] = {}
    if out is not None and rows:
        header = suite_header(suite, chosen, specs, leader_list, scenario, episodes, seed, max_cycles, quick,
                              skipped, command or _command(suite, controllers, conditions, scenario, episodes, seed,
                                                           max_cycles, leaders, quick, out), seconds)
        if interrupted:
            header += (f"\n\n**Interrupted**: {len(rows)} of {len(chosen) * len(runs)} rows (condition x controller) "
                       "complete; the table below is partial.")
        try:
            files = write_suite(Path(out), rows, all_metrics, header, plots=plots, log=log)
        except OSError as exc:  # keep the results: print the table, then say what failed
            if log is not None:
                log(suite_table(rows))
            raise OSError(f"could not write the suite results to {out} ({exc}); the table is printed above") from exc
    return SuiteResult(rows, all_metrics, skipped, files, seconds, interrupted)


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
                 quick: bool, skipped: dict[str, str], command: str, seconds: float) -> str:
    """The ``suite.md`` header: command, size, seeds, controllers, skipped controllers and the condition table."""
    steps = formation_env.parallel_env(scenario, max_cycles=max_cycles).max_cycles
    delta = formation_env.parallel_env(scenario).scenario.delta
    lines = [f"# Robustness suite `{suite}`", "", f"Command: `{command}`", ""]
    size = (f"Scenario `{scenario}`, {episodes} episodes per condition and controller (seeds "
            f"{seed}..{seed + episodes - 1}, the same in every condition), {steps} steps ({steps * delta:g} s) "
            f"per episode; leader(s): {', '.join(leaders)}; followers: {', '.join(s.label for s in specs)}. "
            f"Wall time {seconds:.0f} s.")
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
    ("reached_pct", "reached formation [%]", "{:.0f}"),
    ("time_to_formation_s", "time to formation [s]", "{:.2f}"),
    ("final_rms_cm", "final RMS error [cm]", "{:.2f}"),
    ("crashes", "crashes", "{:d}"),
    ("connected_pct", "connected [% steps]", "{:.1f}"),
    ("speed_violation_pct", "speed violations [% steps]", "{:.2f}"),
    ("follower_compute_ms", "follower compute [ms/step]", "{:.4f}"),
    ("leader_compute_ms", "leader compute [ms/step]", "{:.4f}"),
]


def suite_table(rows: Sequence[dict]) -> str:
    """The rows as a Markdown table (columns ``SUITE_COLUMNS``; ``-`` for an undefined figure)."""
    return markdown_table(rows, SUITE_COLUMNS)


def _legend() -> str:
    return (f"Reached: every follower in the team within {FORMATION_THRESHOLD * 100:.0f} cm of its slot from some "
            "time on until the end of the episode (share of episodes); time to formation: mean over the episodes "
            f"that reach it. Final RMS: formation error over the followers and the last {FINAL_FRACTION:.0%} of the "
            "episode, mean over the episodes without a crash. Crashes: episodes that ended before the time limit "
            "(flip, collision, ground). Connected: share of steps with every follower inside the leader's sensing "
            "radius. Speed violations: share of follower steps with ||v|| > v_max (eq. 3). Compute: wall time per "
            "policy call on this machine (mean). `-`: no episode to average over. Definitions: "
            "`baselines.evaluate`.")


def write_suite(out: Path, rows: Sequence[dict], metrics: dict[tuple[str, str, str], list[EpisodeMetrics]],
                header: str, plots: bool = True, log: Callable[[str], None] | None = print) -> dict[str, Path]:
    """Write ``suite.md``, ``suite.csv``, ``suite_episodes.csv`` and (if ``plots`` and matplotlib imports) the heat
    map into ``out``; a missing matplotlib is noted in ``suite.md`` and logged, not an error."""
    out.mkdir(parents=True, exist_ok=True)
    files = {"suite_md": out / "suite.md", "suite_csv": out / "suite.csv", "episodes_csv": out / "suite_episodes.csv"}
    note = ""
    if plots:
        try:
            files["heatmap_png"] = plot_heatmap(rows, out / "suite_heatmap.png")
        except ImportError as exc:
            note = f"\n\nNo heat map: matplotlib does not import ({exc})."
            if log is not None:
                log(f"WARNING: no heat map written, matplotlib does not import ({exc})")
    picture = "\n\n![heat map](suite_heatmap.png)" if "heatmap_png" in files else ""
    files["suite_md"].write_text(header + "\n\n" + suite_table(rows) + "\n\n" + _legend() + picture + note + "\n")
    with files["suite_csv"].open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0].keys()))
        writer.writeheader()
        writer.writerows(rows)
    with files["episodes_csv"].open("w", newline="") as fh:
        fields = ["condition", "controller", "leader", *EpisodeMetrics.__dataclass_fields__]
        writer = csv.DictWriter(fh, fieldnames=fields)
        writer.writeheader()
        for (condition, label, leader), items in metrics.items():
            for m in items:
                writer.writerow({"condition": condition, "controller": label, "leader": leader, **asdict(m)})
    return files


def heatmap_grid(rows: Sequence[dict], leader: str
                 ) -> tuple[list[str], list[str], np.ndarray, np.ndarray, np.ndarray]:
    """``(controllers, conditions, reached % (n_ctrl, n_cond), final RMS cm, crashes)`` of one leader's rows (NaN:
    no row)."""
    picked = [r for r in rows if r["leader"] == leader]
    ctrls = list(dict.fromkeys(r["controller"] for r in picked))
    conds = list(dict.fromkeys(r["condition"] for r in picked))
    reached = np.full((len(ctrls), len(conds)), np.nan)
    rms, crashes = np.full_like(reached, np.nan), np.full_like(reached, np.nan)
    for r in picked:
        i, j = ctrls.index(r["controller"]), conds.index(r["condition"])
        reached[i, j], rms[i, j], crashes[i, j] = r["reached_pct"], r["final_rms_cm"], r["crashes"]
    return ctrls, conds, reached, rms, crashes


def plot_heatmap(rows: Sequence[dict], path: Path) -> Path:
    """Controllers x conditions, one panel per leader: colour = episodes reaching the formation [%], text = that
    share, the final RMS error [cm] (``-`` when every episode crashed) and the crashed episodes, if any."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    leaders = list(dict.fromkeys(r["leader"] for r in rows))
    grids = [heatmap_grid(rows, leader) for leader in leaders]
    width = max(6.0, 1.1 * max(len(g[1]) for g in grids) + 2.5)
    fig, axes = plt.subplots(len(leaders), 1, figsize=(width, sum(0.7 * len(g[0]) + 1.6 for g in grids)),
                             squeeze=False)
    image = None
    for ax, leader, (ctrls, conds, reached, rms, crashes) in zip(axes[:, 0], leaders, grids):
        image = ax.imshow(np.ma.masked_invalid(reached), cmap="RdYlGn", vmin=0, vmax=100, aspect="auto")
        for i in range(len(ctrls)):
            for j in range(len(conds)):
                if np.isnan(reached[i, j]):
                    continue
                text = f"{reached[i, j]:.0f} %\n" + (f"{rms[i, j]:.2f} cm" if np.isfinite(rms[i, j]) else "-")
                if crashes[i, j] > 0:
                    text += f"\n{crashes[i, j]:.0f} crashed"
                ax.text(j, i, text, ha="center", va="center", fontsize=7.5)
        ax.set_xticks(range(len(conds)), conds, rotation=35, ha="right")
        ax.set_yticks(range(len(ctrls)), ctrls)
        ax.set_title(f"Episodes reaching the formation (colour; text: %, final RMS error, crashes); leader: {leader}",
                     fontsize=9)
    fig.colorbar(image, ax=axes[:, 0].tolist(), label="reached formation [% episodes]", shrink=0.8)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path
