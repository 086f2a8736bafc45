"""The ``formation-env`` command line (click): ``demo``, ``paper``, ``bench env|nmpc``, ``train``, ``evaluate``.

Subcommands that need optional extras import them when they run, so ``formation-env --help`` stays fast and
works with the core install.
"""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

import click

from baselines.cli_options import check_scenario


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
                return _unavailable(cmd_name, exc)
            return getattr(module, attribute)
        return super().get_command(ctx, cmd_name)


def _unavailable(name: str, exc: ImportError) -> click.Command:
    """A stand-in for a command whose optional dependency is missing: it says what to install."""

    def fail() -> None:
        raise click.ClickException(
            f"'{name}' needs an optional dependency ({exc.name or exc}); pip install 'formation-env[all]'"
        )

    return click.Command(name, callback=fail, help=f"(unavailable: missing {exc.name or exc})",
                         context_settings={"ignore_unknown_options": True, "allow_extra_args": True})


@click.group(
    cls=LazyGroup,
    lazy_commands={
        "train": "baselines.ppo.commands:train_command",
        "evaluate": "baselines.ppo.commands:evaluate_command",
        "paper": "baselines.paper:paper_command",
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
@click.option("--seconds", default=3.0, show_default=True, type=click.FloatRange(min=0.0, min_open=True),
              help="Timing budget per environment.")
def bench_env(seconds: float) -> None:
    """Steps/s of parallel_env (paper-2, paper-5) against MPE2 simple_spread (N=6) in the same run."""
    from baselines.bench_env import run_env_bench

    click.echo(run_env_bench(seconds))


@bench.command("nmpc")
@click.option("--steps", default=200, show_default=True, help="Closed-loop steps per controller.")
@click.option("--quick", is_flag=True, help="Fewer steps and followers (smoke test).")
def bench_nmpc(steps: int, quick: bool) -> None:
    """Per-solve times of the fast NMPC and of plain IPOPT in the same run, and the leader's scaling in M."""
    try:
        from baselines.nmpc.bench import run_nmpc_bench
    except ImportError as exc:
        raise click.ClickException(f"bench nmpc needs casadi: pip install 'formation-env[nmpc]' ({exc})") from exc
    click.echo(run_nmpc_bench(steps=steps, quick=quick))


if __name__ == "__main__":  # pragma: no cover
    main()
