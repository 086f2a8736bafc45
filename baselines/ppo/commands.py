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
@click.option("--features", type=click.Choice(["relative", "raw"]), default="relative", show_default=True)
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
@click.option("--recipe", type=click.Choice(["nominal", "robust"]), default="nominal", show_default=True,
              help="Training conditions: nominal, or robust (airframe spread, wind gusts, random starts, broadcast "
                   "loss, ground: baselines.ppo.train.ROBUST_ENV_OPTIONS).")
def train_command(scenario, timesteps, seed, out, resume, leader, n_envs, n_workers, features, normalize_obs,
                  bc_samples, log_std_init, learning_rate, lr_final_fraction, target_kl, crash_penalty, max_cycles,
                  checkpoint_every, eval_every, eval_episodes, progress, recipe):
    """Train a parameter-shared PPO follower policy (TensorBoard logs, checkpoints, --resume)."""
    from baselines.ppo.train import RECIPES, train

    options = dict(scenario=scenario, timesteps=timesteps, seed=seed, leader=leader, n_envs=n_envs,
                   n_workers=n_workers, features=features, normalize_obs=normalize_obs, bc_samples=bc_samples,
                   log_std_init=log_std_init, learning_rate=learning_rate, lr_final_fraction=lr_final_fraction,
                   target_kl=target_kl or None, crash_penalty=crash_penalty, max_cycles=max_cycles,
                   checkpoint_every=checkpoint_every, eval_every=eval_every, eval_episodes=eval_episodes)
    ctx = click.get_current_context()
    for name, value in RECIPES[recipe].items():  # the recipe's values, unless given on the command line
        if name not in options or ctx.get_parameter_source(name) is not ParameterSource.COMMANDLINE:
            options[name] = value
    try:
        cfg = TrainConfig(**options)
    except ValueError as exc:
        raise click.UsageError(str(exc)) from exc
    try:
        path = train(cfg, out, resume=resume, progress_bar=progress, log=click.echo)
    except KeyboardInterrupt:
        sys.exit(130)
    click.echo(f"policy: {path}")
