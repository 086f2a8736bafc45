"""Click commands ``formation-env rllib train`` and ``formation-env rllib bench env|runners``."""

from __future__ import annotations

import sys
from dataclasses import fields, replace
from pathlib import Path

import click

from baselines.cli_options import check_scenario, finite_float, seed_range
from baselines.rllib.config import LEADERS, RLlibTrainConfig

_DEFAULTS = {f.name: f.default for f in fields(RLlibTrainConfig) if f.default is not f.default_factory}

# CLI parameter -> RLlibTrainConfig field
_FIELD_OF = {"scenario": "scenario", "leader": "leader", "num_env_runners": "num_env_runners",
             "formations_per_runner": "formations_per_runner", "batch_size": "batch_size",
             "minibatch_size": "minibatch_size", "num_epochs": "num_epochs", "learning_rate": "learning_rate",
             "log_std_init": "log_std_init", "max_cycles": "max_cycles", "seed": "seed",
             "checkpoint_every": "checkpoint_every", "leader_velocity_l1": "leader_velocity_l1"}


@click.group("rllib")
def rllib_group() -> None:
    """Multi-agent PPO on Ray RLlib (new API stack): a leader and a shared follower policy."""


@rllib_group.command("train")
@click.option("--scenario", default=_DEFAULTS["scenario"], show_default=True, callback=check_scenario)
@click.option("--iterations", type=click.IntRange(min=1), required=True,
              help="Training iterations in total (with --resume: the new total).")
@click.option("--num-env-runners", type=click.IntRange(min=0), default=_DEFAULTS["num_env_runners"],
              show_default=True, help="Remote env-runner actors (0: sample in this process).")
@click.option("--formations-per-runner", type=click.IntRange(min=1), default=_DEFAULTS["formations_per_runner"],
              show_default=True, help="Formations B stepped by each runner's env per call.")
@click.option("--out", "out", required=True, type=click.Path(path_type=Path), help="Run folder, e.g. runs/NAME.")
@click.option("--address", default=None, help="Ray cluster address (default: RAY_ADDRESS, else a local Ray).")
@click.option("--resume", is_flag=True, help="Continue the run in --out from its newest complete checkpoint.")
@click.option("--leader", type=click.Choice(LEADERS), default=_DEFAULTS["leader"],
              show_default=True, help="learned: train a leader module too; pd / nmpc: a fixed leader.")
@click.option("--batch-size", type=click.IntRange(min=1), default=_DEFAULTS["batch_size"], show_default=True,
              help="Agent steps per iteration (summed over runners).")
@click.option("--minibatch-size", type=click.IntRange(min=1), default=_DEFAULTS["minibatch_size"],
              show_default=True, help="Rows of each module per SGD minibatch.")
@click.option("--num-epochs", type=click.IntRange(min=1), default=_DEFAULTS["num_epochs"], show_default=True)
@click.option("--learning-rate", type=finite_float(0.0, 1.0, min_open=True), default=_DEFAULTS["learning_rate"],
              show_default=True)
@click.option("--log-std-init", type=finite_float(-10.0, 2.0), default=_DEFAULTS["log_std_init"], show_default=True)
@click.option("--leader-velocity-l1", type=finite_float(0.0, 1e6), default=_DEFAULTS["leader_velocity_l1"],
              show_default=True, help="Learned leader: extra reward weight on ||v_hat_L - v_L|| [s/m].")
@click.option("--max-cycles", type=click.IntRange(min=1), default=None, help="Training episode length [steps].")
@click.option("--seed", type=seed_range, default=_DEFAULTS["seed"], show_default=True)
@click.option("--checkpoint-every", type=click.IntRange(min=1), default=_DEFAULTS["checkpoint_every"],
              show_default=True, help="Iterations between checkpoints (the last one is always saved).")
@click.option("--time-limit", type=finite_float(0.0, min_open=True), default=None,
              help="Stop (with a checkpoint) once this call has trained this many minutes of wall time.")
@click.pass_context
def train_command(ctx: click.Context, iterations: int, out: Path, address: str | None, resume: bool,
                  time_limit: float | None, **options) -> None:
    """Train PPO on RLlib: progress lines, metrics.csv, checkpoints in --out/checkpoints, --resume."""
    from baselines.rllib.checkpoints import CheckpointError, load_run_config
    from baselines.rllib.train import train

    given = {_FIELD_OF[k]: v for k, v in options.items()
             if ctx.get_parameter_source(k) is not click.core.ParameterSource.DEFAULT}
    try:
        if resume and (out / "rllib_config.json").exists():
            cfg = replace(load_run_config(out), **given)  # the run's settings, the options given on top
        else:
            cfg = RLlibTrainConfig(**{_FIELD_OF[k]: v for k, v in options.items()})
    except (ValueError, CheckpointError) as exc:
        raise click.UsageError(str(exc)) from exc
    try:
        result = train(cfg, out, iterations, resume=resume, address=address, log=click.echo,
                       time_limit_s=None if time_limit is None else 60.0 * time_limit)
    except (CheckpointError, ValueError, OSError) as exc:
        raise click.ClickException(str(exc)) from exc
    click.echo(f"checkpoint: {result.checkpoint}")
    click.echo(f"this call: {result.wall_s:.0f} s wall, {result.cpu_s:.0f} s CPU (driver process), "
               f"{result.iterations} iterations, {result.agent_steps:,d} agent steps in the run")
    if result.interrupted:
        sys.exit(130)


@rllib_group.group("bench")
def bench_group() -> None:
    """Sampling benchmarks with a reference in the same run."""


@bench_group.command("env")
@click.option("--scenario", default="paper-2", show_default=True, callback=check_scenario)
@click.option("--formations", type=click.IntRange(min=1), default=64, show_default=True)
@click.option("--agent-steps", type=click.IntRange(min=100), default=30000, show_default=True)
def bench_env_command(scenario: str, formations: int, agent_steps: int) -> None:
    """Env-runner sampling: FormationMultiAgentEnv (B per call) against RLlib's ParallelPettingZooEnv."""
    from baselines.rllib.bench import env_bench

    click.echo(env_bench(scenario, formations, agent_steps, echo=lambda m: click.echo(m, err=True)))


@bench_group.command("runners")
@click.option("--scenario", default="paper-2", show_default=True, callback=check_scenario)
@click.option("--formations", type=click.IntRange(min=1), default=64, show_default=True)
@click.option("--counts", default="1,2", show_default=True, help="Remote env-runner counts to compare.")
@click.option("--agent-steps", type=click.IntRange(min=100), default=30000, show_default=True,
              help="Agent steps per measurement (split over the runners).")
@click.option("--address", default=None, help="Ray cluster address (default: RAY_ADDRESS, else a local Ray).")
def bench_runners_command(scenario: str, formations: int, counts: str, agent_steps: int, address: str | None
                          ) -> None:
    """Sampling speed-up from K remote env runners (default 1 then 2)."""
    from baselines.rllib.bench import runners_bench

    try:
        ks = tuple(int(c) for c in counts.split(",") if c.strip())
    except ValueError as exc:
        raise click.BadParameter(f"not a list of integers: {counts!r}", param_hint="--counts") from exc
    if not ks or min(ks) < 1:
        raise click.BadParameter(f"runner counts must be >= 1, got {counts!r}", param_hint="--counts")
    click.echo(runners_bench(scenario, formations, ks, agent_steps, address, echo=lambda m: click.echo(m, err=True)))
