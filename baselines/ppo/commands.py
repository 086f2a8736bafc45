"""Click command ``train`` (registered on the ``formation-env`` group by ``baselines.cli``); ``evaluate_command`` is
re-exported from ``baselines.cli``, where it lives (it needs stable-baselines3 only for PPO controllers)."""

from __future__ import annotations

import sys
from dataclasses import fields

import click
from click.core import ParameterSource

from baselines.cli import evaluate_command  # noqa: F401  (re-exported: it used to live here)
from baselines.cli_options import check_scenario, finite_float, seed_range
from baselines.ppo.train import FLOAT_RANGES, TrainConfig
from baselines.training.features import FEATURE_SETS

_DEFAULTS = {f.name: f.default for f in fields(TrainConfig) if f.default is not f.default_factory}


def _float(name: str) -> click.ParamType:
    """The click type of ``TrainConfig.<name>``: finite and in its ``FLOAT_RANGES`` range (a usage error, exit 2)."""
    low, high, low_open, high_open = FLOAT_RANGES[name]
    return finite_float(low, high, low_open, high_open)


@click.command("train")
@click.option("--scenario", default="paper-2", show_default=True, callback=check_scenario, help="Built-in scenario.")
@click.option("--timesteps", type=click.IntRange(min=1), default=_DEFAULTS["timesteps"], show_default=True,
              help="Total training steps (summed over follower slots); with --resume, the new total.")
@click.option("--seed", type=seed_range, default=0, show_default=True)
@click.option("--out", "out", required=True, type=click.Path(file_okay=False), help="Run folder, e.g. runs/NAME.")
@click.option("--resume", is_flag=True, help="Continue from the newest checkpoint in --out.")
@click.option("--leader", type=click.Choice(["pd", "nmpc"]), default="pd", show_default=True,
              help="Fixed leader policy during training.")
@click.option("--n-envs", type=click.IntRange(min=1), default=_DEFAULTS["n_envs"], show_default=True,
              help="Formations stepped side by side in this process (each gives M follower slots).")
@click.option("--n-workers", type=click.IntRange(min=1), default=1, show_default=True,
              help="Processes the formations are split over (SubprocSharedFollowerVecEnv); 1 = in-process.")
@click.option("--features", type=click.Choice(FEATURE_SETS), default=_DEFAULTS["features"], show_default=True)
@click.option("--normalize-obs/--no-normalize-obs", default=False, show_default=True,
              help="VecNormalize on the observations (statistics saved inside the policy).")
@click.option("--bc-samples", type=click.IntRange(min=0), default=0, show_default=True,
              help="Behaviour-cloning warm start from the PD baseline on this many follower samples (0 = off).")
@click.option("--log-std-init", type=_float("log_std_init"), default=_DEFAULTS["log_std_init"], show_default=True)
@click.option("--learning-rate", type=_float("learning_rate"), default=_DEFAULTS["learning_rate"], show_default=True)
@click.option("--lr-final-fraction", type=_float("lr_final_fraction"), default=_DEFAULTS["lr_final_fraction"],
              show_default=True,
              help="The learning rate decays linearly to this fraction of --learning-rate (1 = constant).")
@click.option("--target-kl", type=finite_float(0.0, FLOAT_RANGES["target_kl"][1]), default=_DEFAULTS["target_kl"],
              show_default=True, help="SB3 early stop of a rollout's epochs (0 = off).")
@click.option("--crash-penalty", type=_float("crash_penalty"), default=_DEFAULTS["crash_penalty"], show_default=True,
              help="Training-reward cost of a termination (flip, collision).")
@click.option("--max-cycles", type=click.IntRange(min=1), default=None,
              help="Training episode length (default: the scenario's).")
@click.option("--checkpoint-every", type=click.IntRange(min=1), default=_DEFAULTS["checkpoint_every"],
              show_default=True)
@click.option("--eval-every", type=click.IntRange(min=1), default=_DEFAULTS["eval_every"], show_default=True)
@click.option("--eval-episodes", type=click.IntRange(min=1), default=_DEFAULTS["eval_episodes"], show_default=True)
@click.option("--progress/--no-progress", default=True, show_default=True, help="Progress bar.")
@click.option("--init-from", default=None, type=click.Path(exists=True),
              help="Start PPO from a saved policy (zip or run folder, e.g. of `formation-env imitate`) instead of a "
                   "fresh network; replaces --bc-samples.")
@click.option("--recipe", type=click.Choice(["nominal", "robust"]), default="nominal", show_default=True,
              help="Training conditions: nominal, or robust (airframe spread, wind gusts, random starts, broadcast "
                   "loss, ground: baselines.ppo.train.ROBUST_ENV_OPTIONS).")
@click.option("--seeds", default=None, metavar="LIST",
              help="Train one policy per seed (e.g. 0,1,2,3,4 or 0-4), each in --out/seed-S, one process each, "
                   "--workers at a time; then --out/seeds.json (a seed set for evaluate: ppo:OUT), a summary and "
                   "learning curves over seeds (baselines.ppo.seeds). Not with --seed.")
@click.option("--workers", type=click.IntRange(min=1), default=None,
              help="--seeds: trainings at once (default: the number of cores).")
def train_command(scenario, timesteps, seed, out, resume, leader, n_envs, n_workers, features, normalize_obs,
                  bc_samples, log_std_init, learning_rate, lr_final_fraction, target_kl, crash_penalty, max_cycles,
                  checkpoint_every, eval_every, eval_episodes, progress, recipe, init_from, seeds, workers):
    """Train a parameter-shared PPO follower policy (TensorBoard logs, checkpoints, --resume); with --seeds, one
    per training seed."""
    from baselines.ppo.train import RECIPES, train

    ctx = click.get_current_context()
    if seeds is not None:
        _train_seeds(ctx, seeds, out, workers)
        return
    if workers is not None:
        raise click.UsageError("--workers can only be used with --seeds")

    options = dict(scenario=scenario, timesteps=timesteps, seed=seed, leader=leader, n_envs=n_envs,
                   n_workers=n_workers, features=features, normalize_obs=normalize_obs, bc_samples=bc_samples,
                   log_std_init=log_std_init, learning_rate=learning_rate, lr_final_fraction=lr_final_fraction,
                   target_kl=target_kl or None, crash_penalty=crash_penalty, max_cycles=max_cycles,
                   checkpoint_every=checkpoint_every, eval_every=eval_every, eval_episodes=eval_episodes,
                   init_from=init_from)
    for name, value in RECIPES[recipe].items():  # the recipe's values, unless given on the command line
        if name not in options or ctx.get_parameter_source(name) is not ParameterSource.COMMANDLINE:
            options[name] = value
    if init_from is not None and ctx.get_parameter_source("bc_samples") is not ParameterSource.COMMANDLINE:
        options["bc_samples"] = 0  # the policy replaces the recipe's behaviour-cloning warm start
    try:
        cfg = TrainConfig(**options)
    except ValueError as exc:
        raise click.UsageError(str(exc)) from exc
    try:
        path = train(cfg, out, resume=resume, progress_bar=progress, log=click.echo)
    except KeyboardInterrupt:
        sys.exit(130)
    click.echo(f"policy: {path}")


_NOT_PASSED_ON = ("seeds", "workers", "seed", "out", "progress")


def _train_seeds(ctx: click.Context, seeds_text: str, out: str, workers: int | None) -> None:
    """``--seeds``: one ``formation-env train`` process per seed with the other options as given."""
    from baselines.cells import default_workers
    from baselines.ppo.seeds import parse_seeds, train_seeds

    if ctx.get_parameter_source("seed") is ParameterSource.COMMANDLINE:
        raise click.UsageError("--seed and --seeds exclude each other")
    try:
        seeds = parse_seeds(seeds_text)
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="--seeds") from exc
    args: list[str] = []
    for param in ctx.command.params:
        if param.name in _NOT_PASSED_ON or ctx.get_parameter_source(param.name) is not ParameterSource.COMMANDLINE:
            continue
        value = ctx.params[param.name]
        if isinstance(param, click.Option) and param.is_flag:
            flag = param.opts[0] if value else (param.secondary_opts or [None])[0]
            if flag:
                args.append(flag)
        else:
            args += [param.opts[0], str(value)]
    try:
        codes = train_seeds(seeds, out, args, workers or default_workers(), log=click.echo)
    except KeyboardInterrupt:
        sys.exit(130)
    failed = [s for s, code in codes.items() if code != 0]
    click.echo(f"seed set: {out}/seeds.json ({len(codes) - len(failed)} of {len(codes)} runs finished)")
    if failed:
        raise click.ClickException(f"the training of seed(s) {failed} failed; see their train.log")
