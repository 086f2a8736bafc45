"""Checks of command-line values shared by the ``formation-env`` subcommands: a bad value is a click usage error
(exit code 2, naming the option and the valid values), never a traceback from deep inside a run."""

from __future__ import annotations

import math

import click

from formation_env.validation import MAX_SEED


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


class NmpcSolverChoice(click.Choice):
    """The ``solver`` names ``baselines.nmpc.make_policies`` accepts: its ``SOLVER_ALIASES``, read when a value is
    checked or the help shows them (the NMPC, and so CasADi, is imported then, not with the command line)."""

    def __init__(self) -> None:
        super().__init__(())

    @property
    def choices(self) -> tuple[str, ...]:
        try:
            from baselines.nmpc.policies import SOLVER_ALIASES
        except ImportError as exc:
            raise click.UsageError(f"the NMPC needs the 'nmpc' extra (pip install 'formation-env[nmpc]'): {exc}"
                                   ) from None
        return tuple(SOLVER_ALIASES)

    @choices.setter
    def choices(self, value) -> None:  # click.Choice.__init__ assigns it; the names are the NMPC's
        pass


solver_choice = NmpcSolverChoice()


class FiniteFloatRange(click.FloatRange):
    """``click.FloatRange`` that also rejects NaN and +-inf (which pass every comparison of a plain range, or none):
    a usage error, exit code 2, naming the option."""

    name = "finite float range"

    def convert(self, value, param, ctx):
        number = click.FLOAT.convert(value, param, ctx)
        if not math.isfinite(number):
            self.fail(f"{value!r} is not a finite number.", param, ctx)
        return super().convert(number, param, ctx)


def finite_float(min: float | None = None, max: float | None = None, min_open: bool = False,
                 max_open: bool = False) -> FiniteFloatRange:
    """The click type of a finite float option in [min, max] (open ends with ``min_open`` / ``max_open``)."""
    return FiniteFloatRange(min=min, max=max, min_open=min_open, max_open=max_open)


seed_range = click.IntRange(min=0, max=MAX_SEED)
"""The click type of a ``--seed``: the envs' rule (``formation_env.validation.check_seed``), [0, 2**63 - 1]."""
