"""The documentation's generated tables (docs/hooks.py) list every field of the code objects, and the site builds.

The hook raises when the code has a field its table cannot describe, so each test below adds a fake field to a code
object and expects the build step to fail, then checks that the real tables name every field.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import formation_env
from formation_env import EnvConfig, termination
from formation_env.observations import ObservationLayout, follower_layout

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def hooks():
    spec = importlib.util.spec_from_file_location("docs_hooks", ROOT / "docs" / "hooks.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def first_column(table: str) -> list[str]:
    """The first cell of every body row of a Markdown table."""
    return [line.split("|")[1].strip() for line in table.splitlines()[2:] if line.startswith("|")]


def test_env_config_table_lists_every_field(hooks):
    table = hooks.render("fields", "formation_env.config.EnvConfig")
    assert first_column(table) == [f"`{name}`" for name in EnvConfig.option_names()]
    parts = [first_column(hooks.render("fields", "formation_env.config.EnvConfig", str(i))) for i in (0, 1)]
    assert parts[0] + parts[1] == first_column(table)  # the two sections (env, conditions) cover every option


@pytest.mark.parametrize("path", ["formation_env.rewards.CostWeights", "formation_env.dynamics.QuadrotorParams",
                                  "formation_env.scenarios.Scenario", "formation_env.scenarios.DisplacedStart",
                                  "formation_env.initial_states.RandomStart"])
def test_option_tables_list_every_field(hooks, path):
    module, _, name = path.rpartition(".")
    cls = getattr(importlib.import_module(module), name)
    assert first_column(hooks.render("fields", path)) == [f"`{f.name}`" for f in dataclasses.fields(cls)]


def test_an_undocumented_option_fails_the_build(hooks, monkeypatch):
    fake = dataclasses.make_dataclass("FakeConfig", [("fake_option", int, dataclasses.field(default=0))],
                                      bases=(EnvConfig,), frozen=True)
    fake.__doc__ = EnvConfig.__doc__  # every real field documented, the new one not
    monkeypatch.setattr(formation_env.config, "FakeConfig", fake, raising=False)
    with pytest.raises(ValueError, match="fake_option"):
        hooks.render("fields", "formation_env.config.FakeConfig")


@pytest.mark.parametrize("role", ["follower", "leader"])
def test_observation_tables_list_every_field(hooks, role):
    table = first_column(hooks.render("observations", role))
    env = formation_env.parallel_env("paper-2")
    names = env.observation_layout("follower_1" if role == "follower" else "leader").names
    if role == "follower":
        names = ["x"] + names  # include_position=True prepends it
        assert set(follower_layout(include_position=True).names) <= {n.strip("`") for n in table}
    assert table == [f"`{n}`" for n in names]


def test_an_undescribed_observation_field_fails_the_build(hooks, monkeypatch):
    class FakeEnv:
        layout = ObservationLayout(follower_layout().fields + (("fake_field", 2),))

        def observation_layout(self, agent):
            return self.layout

        def observation_space(self, agent):
            return self.layout.space()

    monkeypatch.setattr(hooks, "_observation_env", lambda scenario: FakeEnv())
    with pytest.raises(ValueError, match="fake_field"):
        hooks.render("observations", "follower")


def test_info_tables_list_every_key_of_the_live_envs(hooks):
    env = formation_env.parallel_env("paper-2")
    _, infos = env.reset(seed=1)
    for agent in env.possible_agents:
        assert first_column(hooks.render("infos", "parallel")) == [f"`{k}`" for k in infos[agent]]
    venv = formation_env.vector_env("paper-5", 3, seed=1)
    _, vinfos = venv.reset()
    assert set(first_column(hooks.render("infos", "vector"))) == {f"`{k}`" for k in vinfos}


def test_a_new_info_key_or_metric_fails_the_build(hooks, monkeypatch):
    parallel, vector = hooks.live_infos()
    monkeypatch.setattr(hooks, "live_infos", lambda: ({**parallel, "fake_info": 0.0}, vector))
    with pytest.raises(ValueError, match="fake_info"):
        hooks.render("infos", "parallel")
    monkeypatch.setattr(hooks, "live_infos", lambda: (parallel, {**vector, "fake_array": np.zeros(2)}))
    with pytest.raises(ValueError, match="fake_array"):
        hooks.render("infos", "vector")
    monkeypatch.setattr(hooks, "live_infos", lambda: (parallel, vector))
    from formation_env import metrics

    monkeypatch.setattr(metrics, "METRICS", metrics.METRICS + (metrics.Metric("fake_metric", "m", "agent", "fake"),))
    with pytest.raises(ValueError, match="fake_metric"):
        hooks.render("metrics")


def test_metrics_table_lists_every_row(hooks):
    assert first_column(hooks.render("metrics")) == [str(i) for i in range(len(formation_env.metrics.METRICS))]
    assert "`slot_error`" in hooks.render("metrics")


def test_docs_read_the_metric_meanings_from_the_declaration(hooks, monkeypatch):
    from formation_env import metrics

    changed = tuple(metrics.Metric(m.name, m.unit, m.scope, f"meaning of {m.name} from METRICS", m.info, m.privileged)
                    for m in metrics.METRICS)
    monkeypatch.setattr(metrics, "METRICS", changed)
    table = hooks.render("infos", "parallel") + hooks.render("infos", "vector") + hooks.render("metrics")
    for m in metrics.METRICS:
        assert f"meaning of {m.name} from METRICS" in table
    assert not any(m.name in hooks.INFO_MEANINGS for m in metrics.METRICS)


def test_termination_table_lists_every_reason(hooks, monkeypatch):
    table = hooks.render("termination")
    assert first_column(table) == [str(code) for code in range(len(termination.TERMINATION_REASONS))]
    for name in termination.TERMINATION_REASONS:
        assert f"`{name!r}`" in table
    monkeypatch.setattr(termination, "TERMINATION_REASONS", termination.TERMINATION_REASONS + ("fake_reason",))
    with pytest.raises(ValueError, match="fake_reason"):
        hooks.render("termination")


def test_conditions_and_controllers_read_from_the_source_match_the_objects(hooks):
    """The tables read baselines' source with ast (the hook imports formation_env only); here the objects."""
    from baselines import controllers
    from baselines.suite import COMMON_OPTIONS, ROBUSTNESS_CONDITIONS

    common, conditions = hooks.suite_conditions()
    assert common == COMMON_OPTIONS
    assert [(c["name"], c["options"], c["summary"], c["rationale"]) for c in conditions] == [
        (c.name, c.options, c.summary, c.rationale) for c in ROBUSTNESS_CONDITIONS]
    read = {c["name"]: c for c in hooks.registered_controllers()}
    assert list(read) == controllers.names()
    for name in controllers.names():
        entry = controllers.get(name)
        assert read[name].get("description", "") == entry.description
        assert read[name].get("path", "none") == entry.path
        assert bool(read[name].get("family")) == (name in controllers.leader_names())


def test_layout_and_api_cover_every_module(hooks):
    for package in ("formation_env", "baselines"):
        files = sorted(p for p in (ROOT / package).rglob("*.py") if "__pycache__" not in p.parts)
        layout = hooks.render("layout", package)
        for path in files:
            assert f"`{path.relative_to(ROOT).as_posix()}`" in layout
        directives = hooks.render("api", package).split()
        assert len([d for d in directives if d != ":::"]) == len(files)


def test_every_marker_of_the_pages_renders_without_torch_or_casadi():
    """Each ``<!-- table: ... -->`` of docs/ renders, in a fresh process that imports no torch or casadi."""
    code = """
import importlib.util, pathlib, sys
spec = importlib.util.spec_from_file_location("h", "docs/hooks.py")
h = importlib.util.module_from_spec(spec); spec.loader.exec_module(h)
count = 0
for page in sorted(pathlib.Path("docs").rglob("*.md")):
    text = page.read_text()
    out = h.on_page_markdown(text)
    count += len(h.MARKER.findall(text))
    assert not h.MARKER.search(out), page
heavy = [m for m in ("torch", "casadi", "ray", "stable_baselines3") if m in sys.modules]
assert not heavy, heavy
print(count)
"""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True,
                            timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    assert int(result.stdout.split()[-1]) >= 20


def test_an_unknown_table_fails_the_build(hooks):
    with pytest.raises(RuntimeError, match="no-such-table"):
        hooks.on_page_markdown("text\n<!-- table: no-such-table -->\n")


def test_missing_images_of_saved_outputs_become_notes(hooks, tmp_path):
    (tmp_path / "a.png").write_bytes(b"")
    text = hooks.missing_images("![kept](a.png) ![gone](b.png)", tmp_path)
    assert text == "![kept](a.png) *(gone: not saved with this run)*"


@pytest.mark.slow
def test_mkdocs_build_strict(tmp_path):
    pytest.importorskip("mkdocs")
    pytest.importorskip("mkdocstrings")
    env = {**os.environ, "PYTHONPATH": str(ROOT), "NO_MKDOCS_2_WARNING": "1"}
    result = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
                            cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stderr[-3000:]
    page = (tmp_path / "site" / "environment" / "index.html").read_text()
    assert not re.search(r"&lt;!-- table:", page) and "beta_FL" in page


def test_code_help_and_shipped_readmes_do_not_point_at_issue_numbers():
    """A user reads the code, the CLI help and the shipped READMEs without the issue tracker: what a reference to
    "issue 7" meant is written out instead."""
    pattern = re.compile(r"\bissue\s+#?\d+|\bthe issue\b|\bissue's\b", re.IGNORECASE)
    files = [*ROOT.glob("formation_env/**/*.py"), *ROOT.glob("baselines/**/*.py"), *ROOT.glob("examples/**/*.py"),
             *ROOT.glob("baselines/**/shipped/**/*.md")]
    hits = [f"{f.relative_to(ROOT)}:{n}: {line.strip()}" for f in files
            for n, line in enumerate(f.read_text(encoding="utf-8").splitlines(), 1) if pattern.search(line)]
    assert not hits, "\n".join(hits)
