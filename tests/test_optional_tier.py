"""The optional-library tier cannot skip silently in CI: with ``FORMATION_ENV_REQUIRE_OPTIONAL=1`` (``.ci/run``) a
test whose library does not import fails, at module level and inside a test; without it, it is skipped."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

INNER = '''
import pytest

pytest.importorskip("formation_env_no_such_library")


def test_uses_it():
    pass
'''
INSIDE = '''
import pytest


def test_imports_inside():
    pytest.importorskip("formation_env_no_such_library_either")


def test_other_skips_stay_skips():
    pytest.skip("not about a library")
'''


def _run(tmp_path: Path, require: str | None) -> subprocess.CompletedProcess:
    shutil.copy(Path(__file__).with_name("conftest.py"), tmp_path / "conftest.py")
    (tmp_path / "test_module_level.py").write_text(INNER)
    (tmp_path / "test_inside.py").write_text(INSIDE)
    env = {k: v for k, v in os.environ.items() if k != "FORMATION_ENV_REQUIRE_OPTIONAL"}
    if require is not None:
        env["FORMATION_ENV_REQUIRE_OPTIONAL"] = require
    args = ["-q", "-rs", "-p", "no:cacheprovider", "-p", "no:xdist", "--continue-on-collection-errors",
            "--rootdir", str(tmp_path), str(tmp_path)]
    return subprocess.run([sys.executable, "-m", "pytest", *args], capture_output=True, text=True, env=env,
                          cwd=tmp_path, timeout=120)


@pytest.mark.parametrize("require", [None, "0"])
def test_without_the_variable_a_missing_library_is_a_visible_skip(tmp_path, require):
    res = _run(tmp_path, require)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "3 skipped" in res.stdout and "could not import 'formation_env_no_such_library'" in res.stdout


def test_with_the_variable_a_missing_library_fails(tmp_path):
    res = _run(tmp_path, "1")
    assert res.returncode != 0, res.stdout + res.stderr
    assert "1 failed" in res.stdout and "1 skipped" in res.stdout and "1 error" in res.stdout, res.stdout
    assert "FORMATION_ENV_REQUIRE_OPTIONAL=1, but an optional library is missing" in res.stdout
