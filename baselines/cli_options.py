"""Checks of command-line values shared by the ``formation-env`` subcommands: a bad value is a click usage error
(exit code 2, naming the option and the valid values), never a traceback from deep inside a run."""

from __future__ import annotations

import click

NMPC_SOLVERS = ("fast", "ipopt", "rti", "auto")
"""The ``solver`` names ``baselines.nmpc.make_policies`` accepts (its ``SOLVER_ALIASES``; a test keeps them equal)."""


def _check_one_scenario(param: click.Parameter, value: str) -> str:
    from formation_env.scenarios import scenario_names

    names = scenario_names()
    if value not in names:
        raise click.BadParameter(f"unknown scenario {value!r}; built-in scenarios: {', '.join(names)}",
                                 param=param)
    return value


def check_scenario(ctx: click.Context, param: click.Parameter, value):
    """click callback: ``value`` (or each of a ``multiple=True`` tuple) must be a built-in scenario name."""
    if value is None:
        return value
    if isinstance(value, tuple):
        return tuple(_check_one_scenario(param, v) for v in value)
    return _check_one_scenario(param, value)


solver_choice = click.Choice(NMPC_SOLVERS)
