"""``formation-env paper``: the paper's section 5 with the NMPC policies, in one command.

Runs paper-2 and paper-5 (40 s each, seed 0) with ``baselines.nmpc.make_policies``, writes PNG figures matching
figs. 2-6 and prints a table: time to formation (every follower's error below ``FORMATION_THRESHOLD`` = 5 cm
from then on), final formation RMS error (last 10 s), mean / min / max solve time per controller beside the
paper's ACADO figures, and the real-time factor of the whole closed loop (simulated time / wall time).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import click
import numpy as np

import formation_env
from baselines import plots
from baselines.cli_options import check_scenario, solver_choice
from baselines.rollout import FORMATION_THRESHOLD, Trajectory, run_episode

# The paper's ACADO solve times [ms] (mean, min, max), section 5, Intel i7-8750H.
PAPER_TIMES_MS = {
    ("paper-2", "leader"): (4.0, 3.5, 13.0),
    ("paper-2", "follower"): (2.2, 1.7, 7.3),
    ("paper-5", "leader"): (11.0, 9.0, 21.0),
    ("paper-5", "follower"): (2.2, 1.6, 4.0),
}


def solve_times_ms(traj: Trajectory, role: str) -> np.ndarray:
    """Solve times [ms] of the leader, or of all followers pooled, from the policies' ``last_stats``."""
    agents = ["leader"] if role == "leader" else traj.agents[1:]
    times = [s["solve_time"] for a in agents for s in traj.stats.get(a, []) if "solve_time" in s]
    return 1e3 * np.asarray(times)


def run_scenario(scenario: str, seed: int, solver: str, max_cycles: int | None) -> tuple[Trajectory, float]:
    from tqdm import tqdm

    from baselines.nmpc import make_policies

    env = formation_env.parallel_env(scenario, max_cycles=max_cycles)
    policies = make_policies(env, solver=solver)
    with tqdm(total=env.max_cycles, desc=f"NMPC {scenario}", unit="step", file=sys.stderr) as bar:
        start = time.perf_counter()
        traj = run_episode(env, policies, seed=seed, progress=bar.update)
        wall = time.perf_counter() - start
    return traj, wall


def write_figures(scenario: str, traj: Trajectory, out: Path) -> list[Path]:
    m = len(traj.agents) - 1
    if m == 2:
        return [
            plots.plot_xy(traj, out / "fig2_paper-2_xy.png", "Fig. 2: formation trajectory in the XY plane (paper-2)"),
            plots.plot_follower_errors(traj, out / "fig3_paper-2_bearing_error.png",
                                       "Fig. 3: bearing error (paper-2)"),
            plots.plot_velocity_errors(traj, out / "fig4_paper-2_velocity_error.png",
                                       "Fig. 4: formation velocity error (paper-2)"),
        ]
    return [
        plots.plot_xy(traj, out / f"fig5_{scenario}_xy.png", f"Fig. 5: formation trajectory ({scenario})"),
        plots.plot_leader_errors(traj, out / f"fig6_{scenario}_leader_errors.png",
                                 f"Fig. 6: leader bearing-error norm and velocity error ({scenario})"),
        plots.plot_follower_errors(traj, out / f"{scenario}_follower_errors.png", f"Followers ({scenario})"),
        plots.plot_velocity_errors(traj, out / f"{scenario}_velocity_error.png", f"Velocity error ({scenario})"),
    ]


def table(results: dict[str, tuple[Trajectory, float]]) -> str:
    """Markdown table of the figures of section 5, ours beside the paper's."""
    rows = [
        "| scenario | time to formation [s] | final RMS error [cm] | controller | solve mean / min / max [ms] "
        "| paper (ACADO) [ms] | steps not ok | extra iterations / IPOPT steps | real-time factor |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for scenario, (traj, wall) in results.items():
        ttf = traj.time_to_formation()
        ttf_text = f"{ttf:.2f}" if np.isfinite(ttf) else "not reached"
        rtf = traj.t[-1] / wall
        for role in ("leader", "follower"):
            ms = solve_times_ms(traj, role)
            ours = f"{ms.mean():.2f} / {ms.min():.2f} / {ms.max():.2f}" if ms.size else "n/a"
            paper = " / ".join(f"{v:g}" for v in PAPER_TIMES_MS[(scenario, role)])
            agents = ["leader"] if role == "leader" else traj.agents[1:]
            stats = [s for a in agents for s in traj.stats.get(a, [])]
            not_ok = sum(s.get("status") != "ok" for s in stats)  # fallbacks and degraded steps
            sqp = sum(s.get("rung") == "sqp" for s in stats)
            ipopt = sum(s.get("rung") == "ipopt" for s in stats)
            rows.append(f"| {scenario} | {ttf_text} | {100 * traj.final_rms_error():.2f} | {role} | {ours} | "
                        f"{paper} | {not_ok} | {sqp} / {ipopt} | {rtf:.1f}x |")
    return "\n".join(rows)


@click.command("paper")
@click.option("--out", default="out/paper", show_default=True, type=click.Path(file_okay=False, path_type=Path))
@click.option("--seed", default=0, show_default=True, type=int)
@click.option("--solver", default="fast", show_default=True, type=solver_choice,
              help="NMPC solver: fast (default), ipopt, rti (compiled SQP-RTI, no fallback) or auto (= fast).")
@click.option("--max-cycles", default=None, type=click.IntRange(min=1),
              help="Episode length in steps (default 800 = 40 s).")
@click.option("--scenario", "scenarios", multiple=True, default=("paper-2", "paper-5"), show_default=True,
              callback=check_scenario)
@click.option("--also-seeds", default="", show_default=False, metavar="LIST",
              help="Also fly these seeds (e.g. 9001,9002,9003) and print how the headline figures (time to "
                   "formation, final RMS error) vary over them and --seed (figures and timing table: --seed only).")
def paper_command(out: Path, seed: int, solver: str, max_cycles: int | None, scenarios: tuple[str, ...],
                  also_seeds: str) -> None:
    """Reproduce section 5: paper-2 and paper-5 with the NMPC policies; figures 2-6 and the timing table."""
    try:
        extra = [int(v) for v in also_seeds.split(",") if v.strip()]
    except ValueError:
        raise click.BadParameter(f"not a list of seeds: {also_seeds!r}", param_hint="--also-seeds") from None
    if any(v < 0 for v in extra):
        raise click.BadParameter(f"seeds must be >= 0: {also_seeds!r}", param_hint="--also-seeds")
    out.mkdir(parents=True, exist_ok=True)
    results = {s: run_scenario(s, seed, solver, max_cycles) for s in scenarios}
    written = [p for s, (traj, _) in results.items() for p in write_figures(s, traj, out)]
    text = table(results)
    (out / "results.md").write_text(text + "\n")
    click.echo(text)
    for scenario, (traj, _) in results.items():
        ttf = traj.time_to_formation()
        verdict = "yes" if ttf <= 10.0 else "no"
        click.echo(f"{scenario}: formation (all errors < {100 * FORMATION_THRESHOLD:.0f} cm) reached by t = 10 s "
                   f"as in the paper: {verdict} (t = {ttf:.2f} s); max speed {traj.speed.max():.3f} m/s; "
                   f"closed-loop cost {traj.closed_loop_cost:.1f}"
                   + (f"; ended early: {traj.termination_reason}" if traj.termination_reason else ""))
    if extra:
        text = seed_spread({s: [results[s][0]] + [run_scenario(s, v, solver, max_cycles)[0] for v in extra]
                            for s in scenarios}, [seed, *extra])
        (out / "results_seeds.md").write_text(text + "\n")
        click.echo(text)
        written.append(out / "results_seeds.md")
    for path in [*written, out / "results.md"]:
        click.echo(f"wrote {path}")


def seed_spread(trajectories: dict[str, list[Trajectory]], seeds: list[int]) -> str:
    """How the headline figures vary over seeds: time to formation and final RMS error (last 10 s) per seed, with
    their range (a handful of seeds: the range, not an interval)."""
    lines = ["| scenario | " + " | ".join(f"seed {s}" for s in seeds) + " | range |", "|---" * (len(seeds) + 2) + "|"]
    for scenario, trajs in trajectories.items():
        ttf = [t.time_to_formation() for t in trajs]
        rms = [100 * t.final_rms_error(10.0) for t in trajs]
        lines.append(f"| {scenario} time to formation [s] | " + " | ".join(f"{v:.2f}" for v in ttf)
                     + f" | {min(ttf):.2f}-{max(ttf):.2f} |")
        lines.append(f"| {scenario} final RMS error [cm] | " + " | ".join(f"{v:.2f}" for v in rms)
                     + f" | {min(rms):.2f}-{max(rms):.2f} |")
    return "\n".join(lines)
