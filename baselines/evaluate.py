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
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

import formation_env
from baselines import controllers
from baselines.rollout import FORMATION_THRESHOLD, Trajectory, run_episode
from formation_env.rewards import input_error

FINAL_FRACTION = 0.25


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


def fly(env: Any, policies: dict[str, Any], seeds: Sequence[int], progress: Callable[[int], None] | None = None
        ) -> tuple[list[Trajectory], list[EpisodeMetrics]]:
    """Fly ``policies`` in ``env`` once per seed (``run_episode``) and measure each episode (``episode_metrics``)."""
    trajs, metrics = [], []
    for s in seeds:
        traj = run_episode(env, policies, seed=s, progress=progress)
        trajs.append(traj)
        metrics.append(episode_metrics(traj, env, s))
    return trajs, metrics


@dataclass
class EpisodeMetrics:
    """The measured figures of one episode (see the module docstring)."""

    seed: int
    steps: int
    crashed: bool
    termination_reason: str
    reached: bool
    time_to_formation: float
    final_rms: float
    mean_error: float
    connected: float
    speed_violations: float
    peak_speed: float
    peak_speed_time: float
    effort: float
    follower_compute_ms: float
    leader_compute_ms: float
    leader_velocity_error: float = float("nan")
    leader_velocity_error_final: float = float("nan")


def episode_metrics(traj: Trajectory, env: Any, seed: int, final_fraction: float = FINAL_FRACTION
                    ) -> EpisodeMetrics:
    """Measure one recorded episode of ``env`` (the env that flew it, for the agents' parameters)."""
    base = getattr(env, "unwrapped", env)
    followers = base.possible_agents[1:]
    steps = traj.actions.shape[0]
    ttf = traj.time_to_formation(FORMATION_THRESHOLD)
    crashed = bool(traj.termination_reason)
    final_seconds = final_fraction * base.max_cycles * base.scenario.delta
    v_max = np.array([base.agent_params(a).v_max for a in followers])
    effort = []
    for j, agent in enumerate(followers, start=1):
        u = base.action_to_input(agent, traj.actions[:, j].astype(np.float64))
        effort.append(np.sum(input_error(u, base.agent_params(agent)) ** 2, axis=-1))
    team = traj.team()  # followers in the team (a failed follower is left out from its failure on)
    speed = np.where(team, traj.speed[:, 1:], np.nan)
    return EpisodeMetrics(
        seed=seed,
        steps=steps,
        crashed=crashed,
        termination_reason=traj.termination_reason,
        reached=bool(np.isfinite(ttf)) and not crashed,
        time_to_formation=float(ttf),
        final_rms=float("nan") if crashed else traj.final_rms_error(final_seconds),
        mean_error=float(np.mean(traj.formation_error[team])),
        connected=float(np.mean((traj.connected | ~team).all(axis=1))),
        speed_violations=float(np.sum((speed[1:] > v_max) & team[1:]) / max(1, np.sum(team[1:]))),
        peak_speed=float(np.nanmax(speed)),
        peak_speed_time=float(traj.t[np.nanargmax(np.nanmax(speed, axis=1))]),
        effort=float(np.mean(np.asarray(effort).T[team[1:]])),
        follower_compute_ms=float(np.nanmean(traj.compute_time[:, 1:]) * 1e3),
        leader_compute_ms=float(np.mean(traj.compute_time[:, 0]) * 1e3),
        leader_velocity_error=float(np.mean(traj.velocity_error[1:, 0])),
        leader_velocity_error_final=float(np.mean(traj.velocity_error[1:, 0][traj.t[1:] >= traj.t[-1] - final_seconds
                                                                               ])),
    )


def _nanmean(values: Sequence[float]) -> float:
    finite = [v for v in values if np.isfinite(v)]
    return float(np.mean(finite)) if finite else float("nan")


def summarise(metrics: Sequence[EpisodeMetrics]) -> dict[str, float]:
    """Aggregate episode metrics into one table row (numbers only)."""
    n = len(metrics)
    rms = [m.final_rms for m in metrics if not m.crashed]
    return {
        "episodes": n,
        "crashes": sum(m.crashed for m in metrics),
        "reached_pct": 100.0 * sum(m.reached for m in metrics) / n,
        "time_to_formation_s": _nanmean([m.time_to_formation for m in metrics if m.reached]),
        "final_rms_cm": 100.0 * _nanmean(rms),
        "final_rms_cm_std": 100.0 * float(np.std(rms)) if rms else float("nan"),
        "connected_pct": 100.0 * float(np.mean([m.connected for m in metrics])),
        "speed_violation_pct": 100.0 * float(np.mean([m.speed_violations for m in metrics])),
        "peak_speed": float(np.max([m.peak_speed for m in metrics])),
        "effort": float(np.mean([m.effort for m in metrics])),
        "follower_compute_ms": float(np.mean([m.follower_compute_ms for m in metrics])),
        "leader_compute_ms": float(np.mean([m.leader_compute_ms for m in metrics])),
        "leader_velocity_error": float(np.mean([m.leader_velocity_error for m in metrics])),
    }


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
    seed: int = 0,
    out: str | Path | None = "evaluation",
    max_cycles: int | None = None,
    leaders: str | Sequence[str] | None = None,
    env_options: dict | None = None,
    nmpc_kwargs: dict | None = None,
    plots: bool = True,
    progress: bool = False,
    log: Callable[[str], None] | None = print,
) -> EvaluationResult:
    """Fly every controller with every leader on the same seeds; write ``table.md``, ``table.csv``,
    ``episodes.csv`` and the plots into ``out`` (unless ``out`` is None).

    Args:
        controllers: follower controllers, ``"nmpc,ppo:PATH,pd"`` or a list.
        scenario: scenario name or ``Scenario``.
        episodes: episodes per controller and leader (seeds ``seed .. seed + episodes - 1``).
        max_cycles: episode length (default: the scenario's, 800 steps = 40 s).
        leaders: ``"nmpc,pd"`` etc. (the registry's leading controllers); default both when the NMPC imports,
            else ``pd``.
        env_options: options of ``formation_env.parallel_env`` (noise, message loss ...).
        nmpc_kwargs: passed to ``baselines.nmpc.make_policies``.
    """
    specs = parse_controllers(controllers)
    leader_list = parse_leaders(leaders)
    check_available(specs, leader_list)
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if out is not None:
        check_writable(Path(out))  # before flying a single episode
    seeds = [seed + i for i in range(episodes)]
    # a controller that flies its own leader flies once, not once per requested leader
    runs = [(leader, spec) for i, leader in enumerate(leader_list) for spec in specs
            if i == 0 or not spec.entry.own_leader]
    rows: list[dict] = []
    all_metrics: dict[tuple[str, str], list[EpisodeMetrics]] = {}
    all_trajs: dict[tuple[str, str], list[Trajectory]] = {}
    bar = None
    if progress:
        from tqdm import tqdm

        n_steps = formation_env.parallel_env(scenario, max_cycles=max_cycles, **(env_options or {})).max_cycles
        bar = tqdm(total=len(runs) * episodes * n_steps, unit="step", desc="evaluate")
    for leader, spec in runs:
        env = formation_env.parallel_env(scenario, max_cycles=max_cycles, **(env_options or {}))
        policies = make_policies(env, spec, leader, nmpc_kwargs)
        trajs, metrics = fly(env, policies, seeds, progress=bar.update if bar is not None else None)
        lead = leader_label(spec, leader)
        key = (spec.label, lead)
        while key in all_trajs:  # the same controller named twice
            key = (key[0] + "'", lead)
        all_trajs[key], all_metrics[key] = trajs, metrics
        row = {"controller": key[0], "leader": lead, **summarise(metrics)}
        rows.append(row)
        if log is not None:
            log(f"{key[0]:>12s} | leader {lead:4s} | reached {row['reached_pct']:5.1f} % | "
                f"final RMS {row['final_rms_cm']:6.2f} cm | ttf {row['time_to_formation_s']:5.2f} s | "
                f"compute {row['follower_compute_ms']:.3f} ms")
        env.close()
    if bar is not None:
        bar.close()
    files: dict[str, Path] = {}
    if out is not None:
        try:
            files = write_outputs(Path(out), rows, all_metrics, all_trajs, plots=plots,
                                  header=_header(scenario, episodes, seed, max_cycles, env_options))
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
    ("crashes", "crashes", "{:d}"),
    ("reached_pct", "reached formation [%]", "{:.0f}"),
    ("time_to_formation_s", "time to formation [s]", "{:.2f}"),
    ("final_rms_cm", "final RMS error [cm]", "{:.2f}"),
    ("connected_pct", "connected [% steps]", "{:.1f}"),
    ("speed_violation_pct", "speed violations [% steps]", "{:.2f}"),
    ("peak_speed", "peak follower speed [m/s]", "{:.3f}"),
    ("effort", "control effort", "{:.2e}"),
    ("follower_compute_ms", "follower compute [ms/step]", "{:.4f}"),
    ("leader_compute_ms", "leader compute [ms/step]", "{:.4f}"),
    ("leader_velocity_error", "leader e_vL [m/s]", "{:.4f}"),
]


def markdown_table(rows: Sequence[dict], columns: Sequence[tuple[str, str, str]] = COLUMNS) -> str:
    """The rows as a Markdown table (``columns``: (key, title, format) each; ``-`` for an undefined figure)."""
    lines = ["| " + " | ".join(title for _, title, _ in columns) + " |",
             "|" + "|".join("---" for _ in columns) + "|"]
    for row in rows:
        cells = []
        for key, _, fmt in columns:
            value = row[key]
            if isinstance(value, float) and not math.isfinite(value):
                cells.append("-")
            else:
                cells.append(fmt.format(int(value) if fmt == "{:d}" else value))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_outputs(out: Path, rows: Sequence[dict], metrics: dict, trajs: dict, plots: bool = True,
                  header: str = "") -> dict[str, Path]:
    """Write ``table.md``, ``table.csv``, ``episodes.csv`` and (optionally) the two plots into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    files = {"table_md": out / "table.md", "table_csv": out / "table.csv", "episodes_csv": out / "episodes.csv"}
    text = (header + "\n\n" if header else "") + markdown_table(rows) + "\n\n" + _legend() + "\n"
    files["table_md"].write_text(text)
    with files["table_csv"].open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0].keys()))
        writer.writeheader()
        writer.writerows(rows)
    with files["episodes_csv"].open("w", newline="") as fh:
        fields = ["controller", "leader", *EpisodeMetrics.__dataclass_fields__]
        writer = csv.DictWriter(fh, fieldnames=fields)
        writer.writeheader()
        for (label, leader), items in metrics.items():
            for m in items:
                writer.writerow({"controller": label, "leader": leader, **asdict(m)})
    if plots:
        files["trajectories_png"] = plot_trajectories(trajs, out / "trajectories.png")
        files["formation_error_png"] = plot_formation_error(trajs, out / "formation_error.png")
    return files


def _legend() -> str:
    return (f"Reached: every follower's formation error below {FORMATION_THRESHOLD * 100:.0f} cm from some time on "
            "until the end of the episode; time to formation: mean over the episodes that reach it. Final RMS: "
            f"over the followers and the last {FINAL_FRACTION:.0%} of the episode, mean over episodes without a "
            "crash. Effort: mean ||(u - u_hover) / u_scale||^2 per follower step. Compute: wall time per policy "
            "call on this machine.")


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
