"""The ``formation-env`` command line (click): ``demo``, ``paper``, ``bench env|nmpc``, ``train``, ``evaluate``
(and ``evaluate --suite robustness``), ``rllib train|bench``.

Subcommands that need optional extras import them when they run, so ``formation-env --help`` stays fast and
works with the core install.
"""

from __future__ import annotations

import importlib
import math
import shlex
import sys
from pathlib import Path

import click

from baselines import controllers
from baselines.cli_options import check_scenario, finite_float


class LazyGroup(click.Group):
    """A group whose commands ``name -> "module:attribute"`` are imported when used (click's lazy-loading recipe)."""

    def __init__(self, *args, lazy_commands: dict[str, str] | None = None, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.lazy_commands = lazy_commands or {}

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted([*super().list_commands(ctx), *self.lazy_commands])

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name in self.lazy_commands:
            module_name, attribute = self.lazy_commands[cmd_name].split(":")
            try:
                module = importlib.import_module(module_name)
            except ImportError as exc:
                return _unavailable(cmd_name, exc, extra="rllib" if cmd_name == "rllib" else "all")
            return getattr(module, attribute)
        return super().get_command(ctx, cmd_name)


def _unavailable(name: str, exc: ImportError, extra: str = "all") -> click.Command:
    """A stand-in for a command whose optional dependency is missing: it says what to install."""

    def fail() -> None:
        raise click.ClickException(
            f"'{name}' needs an optional dependency ({exc.name or exc}); pip install 'formation-env[{extra}]'"
        )

    return click.Command(name, callback=fail, help=f"(unavailable: missing {exc.name or exc})",
                         context_settings={"ignore_unknown_options": True, "allow_extra_args": True})


@click.group(
    cls=LazyGroup,
    lazy_commands={
        "train": "baselines.ppo.commands:train_command",
        "paper": "baselines.paper:paper_command",
        "rllib": "baselines.rllib.commands:rllib_group",
        "demos": "baselines.imitation.commands:demos_command",
        "imitate": "baselines.imitation.commands:imitate_command",
    },
)
@click.version_option(package_name="formation-env")
def main() -> None:
    """Decentralised leader-follower quadrotor formation (PettingZoo env, NMPC and PPO baselines)."""


@main.command()
@click.option("--scenario", default="paper-5", show_default=True, callback=check_scenario,
              help="Built-in scenario name (paper-2, paper-5).")
@click.option("--seed", default=0, show_default=True, type=int)
@click.option("--max-cycles", default=None, type=click.IntRange(min=1),
              help="Episode length in steps (default: the scenario's).")
@click.option("--out", default="out/demo", show_default=True, type=click.Path(file_okay=False, path_type=Path))
@click.option("--gif/--no-gif", default=False, show_default=True, help="Also save an animation (slower).")
def demo(scenario: str, seed: int, max_cycles: int | None, out: Path, gif: bool) -> None:
    """Fly the simple PD baseline, print its formation error and save plots (and a GIF)."""
    from tqdm import tqdm

    import formation_env
    from baselines import plots
    from baselines.pd import make_pd_policies
    from baselines.rollout import FORMATION_THRESHOLD, run_episode

    env = formation_env.parallel_env(scenario, max_cycles=max_cycles, render_mode="rgb_array" if gif else None)
    policies = make_pd_policies(env)
    frames: list = []
    with tqdm(total=env.max_cycles, desc=f"pd on {scenario}", unit="step", file=sys.stderr) as bar:
        def progress(n: int) -> None:
            bar.update(n)
            if gif and bar.n % 4 == 0:
                frames.append(env.render())

        traj = run_episode(env, policies, seed=seed, progress=progress)
    out.mkdir(parents=True, exist_ok=True)
    paths = [
        plots.plot_xy(traj, out / f"{scenario}_xy.png", f"PD baseline, {scenario}: XY trajectory"),
        plots.plot_follower_errors(traj, out / f"{scenario}_errors.png", f"PD baseline, {scenario}"),
    ]
    if gif:
        from formation_env.rendering import save_video

        paths.append(save_video(frames, out / f"{scenario}.gif", fps=env.metadata["render_fps"] // 4))
    ttf = traj.time_to_formation()
    click.echo(f"scenario {scenario}, seed {seed}, PD baseline, {traj.t[-1]:.1f} s simulated")
    click.echo(f"  time to formation (all errors < {FORMATION_THRESHOLD} m): "
               + (f"{ttf:.2f} s" if ttf != float("inf") else "not reached"))
    click.echo(f"  formation RMS error, last 10 s: {traj.final_rms_error() * 100:.2f} cm")
    click.echo(f"  max speed: {traj.speed.max():.3f} m/s (v_max 0.1)")
    for path in paths:
        click.echo(f"  wrote {path}")


@main.group()
def bench() -> None:
    """Benchmarks that print figures and ratios from one run."""


@bench.command("env")
@click.option("--seconds", default=3.0, show_default=True, type=finite_float(0.0, 3600.0, min_open=True),
              help="Timing budget per environment.")
@click.option("--batched/--no-batched", default=True, show_default=True,
              help="Also the vector_env rows (paper-5 x 1024 against a parallel_env loop, cost as B and M grow).")
def bench_env(seconds: float, batched: bool) -> None:
    """Steps/s of parallel_env (paper-2, paper-5) against MPE2 simple_spread (N=6), and of vector_env against a
    parallel_env loop, in the same run."""
    from baselines.bench_env import run_env_bench

    click.echo(run_env_bench(seconds, batched=batched))


@bench.command("suite")
@click.option("--quick", is_flag=True, help="The --quick size (target: under 2 minutes).")
@click.option("--controllers", default=None, help="Follower controllers (default: the suite's).")
@click.option("--conditions", default=None, help="Conditions (default: all).")
@click.option("--episodes", type=click.IntRange(min=1), default=None, help="Episodes per cell (default: the size's).")
@click.option("--workers", type=click.IntRange(min=1), default=None, help="Worker processes (default: the cores).")
@click.option("--out", default=None, type=click.Path(file_okay=False),
              help="Keep the suite's files here (default: a temporary folder).")
def bench_suite(quick: bool, controllers: str | None, conditions: str | None, episodes: int | None,
                workers: int | None, out: str | None) -> None:
    """Time the robustness suite at its default size (or --quick) against its targets (20 min; --quick 2 min),
    with the share of flying time per controller and per condition."""
    import os
    import tempfile

    from baselines.cells import default_workers
    from baselines.suite import DEFAULT_EPISODES, QUICK_EPISODES, run_suite, time_shares

    workers = workers or default_workers()
    target = 120.0 if quick else 1200.0
    with tempfile.TemporaryDirectory() as tmp:
        folder = out or os.path.join(tmp, "suite")
        result = run_suite(controllers=controllers, conditions=conditions, episodes=episodes, quick=quick,
                           out=folder, workers=workers, log=lambda m: click.echo(m, err=True), plots=False)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    size = episodes or (QUICK_EPISODES if quick else DEFAULT_EPISODES)
    click.echo(f"suite {'--quick' if quick else 'default size'}: {len(result.rows)} cells x {size} episodes, "
               f"{workers} workers, load average {load:.1f} at the end on {default_workers()} cores")
    click.echo(f"wall time {result.seconds:.1f} s, target {target:.0f} s: {result.seconds / target:.2f} of the "
               f"target ({'met' if result.seconds <= target else 'NOT met'})")
    shares = time_shares(result.episodes)
    for kind in ("controller", "condition"):
        ranked = sorted(shares[kind].items(), key=lambda kv: -kv[1])
        click.echo(f"share of flying time per {kind}: " + ", ".join(f"{k} {v:.1%}" for k, v in ranked))
    budgeted = [r for r in result.rows if math.isfinite(r.get("budget_hit_pct", math.nan))]
    over = [(r["condition"], r["controller"], r["budget_hit_pct"]) for r in budgeted if r["budget_hit_pct"] > 0]
    click.echo("solver calls over the NMPC's real-time budget: " + (
        ", ".join(f"{c}/{k} {v:.1f} %" for c, k, v in sorted(over, key=lambda t: -t[2])) if over
        else "none" if budgeted else "no budget (SolverOptions.budget is off)"))
    if result.interrupted:
        raise click.exceptions.Exit(130)


@bench.command("torchrl")
@click.option("--seconds", default=8.0, show_default=True, type=click.FloatRange(min=0.0, min_open=True),
              help="Timing budget per batch size and gc setting (all sides, alternating).")
@click.option("--scenario", default="paper-2", show_default=True, help="Built-in scenario.")
def bench_torchrl(seconds: float, scenario: str) -> None:
    """Agent-steps/s of the native TorchRL env's rollout against the bare vector_env step at E = 1 and 1024, and
    their ratio, in the same run: with the default gc, then after one gc.freeze() (needs the torchrl extra)."""
    try:
        from baselines.bench_torchrl import run_torchrl_bench

        text = run_torchrl_bench(seconds, scenario)
    except ImportError as exc:
        raise click.ClickException(f"bench torchrl needs torchrl: pip install 'formation-env[torchrl]' ({exc})"
                                   ) from exc
    click.echo(text)


@bench.command("nmpc")
@click.option("--steps", default=200, show_default=True, type=click.IntRange(min=1),
              help="Closed-loop steps per controller.")
@click.option("--quick", is_flag=True,
              help="Fewer steps and followers (smoke test); with --sweep: six starts (sweep.quick_cases).")
@click.option("--scaling", default=None,
              help="Leader scaling: comma-separated follower counts M (default 1,2,5,10,20,50; --quick: 1,2).")
@click.option("--sweep", is_flag=True,
              help="Region-of-attraction sweep: fly a grid of perturbed starts with each solver, print successes.")
@click.option("--solvers", default="fast,ipopt", show_default=True, help="--sweep: comma-separated solvers.")
@click.option("--scenario", "scenarios", multiple=True, type=click.Choice(["paper-2", "paper-5"]),
              help="--sweep: only these scenarios (repeatable; default both, --quick: paper-2).")
@click.option("--case", "case_filter", default=None, help="--sweep: only cases whose name contains this text.")
@click.option("--max-time", default=20.0, show_default=True, type=finite_float(0.0, 3600.0, min_open=True),
              help="--sweep: episode length [s].")
@click.option("--early-stop/--no-early-stop", default=True, show_default=True,
              help="--sweep: stop an episode held in formation for 2 s after t >= 8 s (said in the table header).")
@click.option("--csv", "csv_path", default=None, type=click.Path(dir_okay=False, path_type=Path),
              help="--sweep: also write one CSV row per case and solver (flushed as they finish).")
@click.option("--seed", "sweep_seed", default=0, show_default=True, type=click.IntRange(min=0),
              help="--sweep: the seed of the nominal start the cases perturb (and of the episodes).")
def bench_nmpc(steps: int, quick: bool, scaling: str | None, sweep: bool, solvers: str, scenarios: tuple[str, ...],
               case_filter: str | None, max_time: float, early_stop: bool, csv_path: Path | None,
               sweep_seed: int) -> None:
    """Per-solve times of the fast NMPC and of plain IPOPT in the same run, and the leader's scaling in M.

    With --sweep: the region of attraction: perturbed starts (attitude, velocity, displacement of the
    leader and follower F1) flown with each solver; success = no termination and every follower within 5 cm.
    """
    try:
        from baselines.nmpc.bench import run_nmpc_bench
        from baselines.nmpc.sweep import EarlyStop, format_report, full_cases, quick_cases, run_sweep
    except ImportError as exc:
        raise click.ClickException(f"bench nmpc needs casadi: pip install 'formation-env[nmpc]' ({exc})") from exc
    if not sweep:
        try:
            counts = None if scaling is None else tuple(int(m) for m in scaling.split(",") if m.strip())
        except ValueError as exc:
            raise click.BadParameter(f"not a list of integers: {scaling!r}", param_hint="--scaling") from exc
        if counts is not None and (not counts or min(counts) < 1):
            raise click.BadParameter(f"follower counts must be >= 1, got {scaling!r}", param_hint="--scaling")
        click.echo(run_nmpc_bench(steps=steps, quick=quick, scaling=counts, echo=lambda m: click.echo(m, err=True)))
        return
    chosen = tuple(s.strip() for s in solvers.split(",") if s.strip())
    unknown = sorted(set(chosen) - {"fast", "ipopt", "rti"})
    if unknown or not chosen:
        raise click.BadParameter(f"unknown solver(s) {unknown or solvers!r}; use fast, ipopt (or rti)",
                                 param_hint="--solvers")
    cases = quick_cases(scenarios or ("paper-2",)) if quick else full_cases(scenarios or ("paper-2", "paper-5"))
    if case_filter:
        cases = [c for c in cases if case_filter.lower() in c.name.lower()]
    if not cases:
        raise click.BadParameter("no case matches --scenario / --case", param_hint="--case")
    click.echo(f"sweep: {len(cases)} cases x {len(chosen)} solvers", err=True)
    report = run_sweep(cases, chosen, max_time=max_time, early_stop=EarlyStop() if early_stop else None,
                       csv_path=csv_path, echo=lambda m: click.echo(m, err=True), seed=sweep_seed)
    click.echo(format_report(report))
    if csv_path is not None:
        click.echo(f"wrote {csv_path}")
    if report.interrupted:
        click.echo("sweep interrupted: the results above are partial", err=True)
        raise click.exceptions.Exit(130)


@main.command("evaluate")
@click.option("--controllers", default=None,
              help="Comma-separated follower controllers of the registry (baselines.controllers): "
                   f"{controllers.valid_names()} (ppo: the shipped policy; ppo:PATH: a policy zip or a run folder). "
                   "Default: nmpc,ppo,pd; with --suite: nmpc,ppo,ppo-robust,pd (those that cannot be built here, "
                   "e.g. a robust policy not trained yet, skipped with a warning).")
@click.option("--suite", default=None, metavar="NAME",
              help="Run a suite of named conditions instead of one evaluation: 'robustness' (every controller under "
                   "noise, loss, delay, mass, wind, faults, random starts and paths; suite.md / suite.csv / heat map).")
@click.option("--conditions", default=None,
              help="--suite: comma-separated condition names (default: all of the suite).")
@click.option("--quick", is_flag=True,
              help="--suite: the quick size (2 episodes of 300 steps unless --episodes / --max-cycles say otherwise).")
@click.option("--scenario", default="paper-2", show_default=True, callback=check_scenario)
@click.option("--episodes", type=click.IntRange(min=1), default=None,
              help="Episodes per controller (and condition); default 20 (--suite --quick: 2).")
@click.option("--seed", type=click.IntRange(min=0), default=1_000_000, show_default=True,
              help="Episodes use seeds seed .. seed+episodes-1 (evaluation seeds start at 1,000,000: training "
                   "never uses them, baselines.seeds; a learned controller whose training seeds overlap is refused).")
@click.option("--out", "out", default=None, type=click.Path(file_okay=False),
              help="Output folder (default: evaluation; with --suite: suite).")
@click.option("--max-cycles", type=click.IntRange(min=1), default=None,
              help="Episode length (default: the scenario's; --suite --quick: 300).")
@click.option("--leaders", default=None,
              help=f"Comma-separated leaders ({', '.join(controllers.leader_names())}); default: nmpc,pd when the "
                   "NMPC is available, else pd; with --suite: nmpc.")
@click.option("--workers", type=click.IntRange(min=1), default=None,
              help="Processes the episodes of controllers without a batched form (the NMPC) are spread over "
                   "(default: the number of cores); the results do not depend on it.")
@click.option("--address", default=None, metavar="RAY_ADDRESS",
              help="Spread the episodes over a Ray cluster ('auto', 'local' for a local instance, or "
                   "ray://host:10001); needs Ray (the rllib extra).")
@click.option("--resume", is_flag=True,
              help="--suite: keep the finished cells of an interrupted run in --out/cells (same settings) and fly "
                   "the rest.")
@click.option("--no-plots", is_flag=True, help="Write the tables only.")
@click.option("--progress/--no-progress", default=True, show_default=True)
def evaluate_command(controllers, suite, conditions, quick, scenario, episodes, seed, out, max_cycles, leaders,
                     workers, address, resume, no_plots, progress):
    """Fly every controller on the same seeds; write table.md / table.csv / episodes.csv and plots to --out.

    Every figure has its 95 % interval (Wilson for rates, stratified bootstrap for means; baselines.intervals).
    A controller ppo:DIR/* (or a folder with a seeds.json) is a seed set: every training run flies every episode.
    With --suite robustness: every controller under every condition of the suite (same seeds), suite.md /
    suite.csv / suite_episodes.csv / suite_aggregate.csv / suite_heatmap.png / suite_profile.png in --out.
    """
    from baselines.cells import default_workers

    workers = workers or default_workers()
    if suite is None:
        given = [name for name, value in (("--conditions", conditions), ("--quick", quick), ("--resume", resume))
                 if value]
        if given:
            raise click.UsageError(f"{' and '.join(given)} can only be used with --suite")
        _evaluate(controllers or "nmpc,ppo,pd", scenario, episodes or 20, seed, out or "evaluation", max_cycles,
                  leaders, no_plots, progress, workers, address)
    else:
        _suite(suite, controllers, conditions, quick, scenario, episodes, seed, out or "suite", max_cycles,
               leaders, no_plots, progress, workers, address, resume)


def _evaluate(controllers: str, scenario: str, episodes: int, seed: int, out: str, max_cycles: int | None,
              leaders: str | None, no_plots: bool, progress: bool, workers: int = 1, address: str | None = None
              ) -> None:
    from baselines.evaluate import evaluate

    try:
        result = evaluate(controllers, scenario=scenario, episodes=episodes, seed=seed, out=out,
                          max_cycles=max_cycles, leaders=leaders, plots=not no_plots, progress=progress,
                          log=click.echo, workers=workers, address=address)
    except (ValueError, RuntimeError, OSError) as exc:  # OSError: --out not writable (FileNotFoundError too)
        raise click.ClickException(str(exc)) from exc
    click.echo(result.files["table_md"].read_text())
    for name, path in result.files.items():
        click.echo(f"{name}: {path}")


def _suite(suite: str, controllers: str | None, conditions: str | None, quick: bool, scenario: str,
           episodes: int | None, seed: int, out: str, max_cycles: int | None, leaders: str | None, no_plots: bool,
           progress: bool, workers: int = 1, address: str | None = None, resume: bool = False) -> None:
    from baselines.suite import DEFAULT_LEADERS, run_suite, suite_conditions

    try:
        suite_conditions(suite)
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="--suite") from exc
    command = "formation-env " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[1:2] == ["evaluate"] \
        else None
    try:
        result = run_suite(suite, controllers=controllers, conditions=conditions, scenario=scenario,
                           episodes=episodes, seed=seed, max_cycles=max_cycles, leaders=leaders or DEFAULT_LEADERS,
                           quick=quick, out=out, plots=not no_plots, progress=progress,
                           log=lambda m: click.echo(m, err=True), command=command, workers=workers,
                           address=address, resume=resume)
    except (ValueError, RuntimeError, OSError) as exc:
        raise click.ClickException(str(exc)) from exc
    if "suite_md" in result.files:
        click.echo(result.files["suite_md"].read_text())
    for name, path in result.files.items():
        click.echo(f"{name}: {path}")
    if result.interrupted:
        click.echo("suite interrupted: " + ("the results above are partial" if result.rows
                                            else "no condition x controller row was complete, nothing written"),
                   err=True)
        raise click.exceptions.Exit(130)


if __name__ == "__main__":  # pragma: no cover
    main()
