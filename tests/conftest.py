import os

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")

REQUIRE_OPTIONAL = os.environ.get("FORMATION_ENV_REQUIRE_OPTIONAL", "") == "1"
"""``FORMATION_ENV_REQUIRE_OPTIONAL=1`` (set by ``.ci/run``, which installs every extra): a test skipped because an
optional library does not import (``pytest.importorskip``: casadi, stable-baselines3, RLlib, TorchRL, SuperSuit ...)
fails instead, so that the optional tier can never skip silently where it is meant to run. Other skips stay skips."""


def _import_skip(report) -> bool:
    return report.skipped and "could not import" in str(report.longrepr)


def _fail_import_skip(report) -> None:
    if REQUIRE_OPTIONAL and _import_skip(report):
        report.outcome = "failed"
        report.longrepr = f"FORMATION_ENV_REQUIRE_OPTIONAL=1, but an optional library is missing: {report.longrepr}"


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector):
    outcome = yield
    _fail_import_skip(outcome.get_result())  # a module-level importorskip


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    _fail_import_skip(outcome.get_result())  # an importorskip inside a test
