"""``baselines.controllers``: one registry read by ``evaluate``, the suite and the training layer's fixed policies."""

from __future__ import annotations

import numpy as np
import pytest

import formation_env
from baselines import controllers
from baselines import evaluate as ev


@pytest.fixture
def registered():
    """Register controllers for one test; unregistered afterwards (the registry is process-wide)."""
    names: list[str] = []

    def add(name: str, *args, **kwargs):
        entry = controllers.register(name, *args, **kwargs)
        names.append(name)
        return entry

    yield add
    for name in names:
        controllers.unregister(name)


class ConstantPolicy:
    """A toy follower: a fixed action (so its flight differs from hover)."""

    def __init__(self, action) -> None:
        self.action = np.asarray(action, dtype=np.float32)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.action.copy()


def test_builtin_names_and_unknown_name_error_lists_them():
    assert controllers.names()[:5] == ["nmpc", "pd", "hover", "ppo", "ppo-robust"]
    assert controllers.leader_names()[:3] == ["nmpc", "pd", "hover"]
    for bad in ("lqr", "", "PD"):
        with pytest.raises(ValueError, match="unknown controller") as info:
            controllers.get(bad)
        for name in ("nmpc", "pd", "hover", "ppo:PATH", "ppo-robust"):
            assert name in str(info.value)
    with pytest.raises(ValueError, match=r"unknown controller 'lqr'; valid: nmpc, pd, hover, ppo, ppo:PATH"):
        ev.parse_controllers("pd,lqr")
    with pytest.raises(ValueError, match=r"unknown leader 'ppo'; valid: nmpc, pd, hover"):
        controllers.get_leader("ppo")  # a follower-only controller cannot lead
    with pytest.raises(ValueError, match="takes no path"):
        controllers.make_policies("pd", formation_env.parallel_env("paper-2"), path="x.zip")


def test_registering_a_controller_makes_it_usable_by_evaluate(registered, tmp_path):
    calls = []

    @registered("toy-climb", description="followers climb")
    def make_toy(env, path, leader):
        calls.append(path)
        policies = {a: ConstantPolicy([0.05, 0, 0, 0]) for a in env.possible_agents[1:]}
        policies["leader"] = leader(env)
        return policies

    assert "toy-climb" in controllers.valid_names()
    res = ev.evaluate("toy-climb,hover", episodes=1, max_cycles=20, leaders="pd", out=tmp_path, plots=False,
                      log=None)
    assert calls == [None]
    assert [(r["controller"], r["leader"]) for r in res.rows] == [("toy-climb", "pd"), ("hover", "pd")]
    toy, hover = res.trajectories[("toy-climb", "pd")][0], res.trajectories[("hover", "pd")][0]
    np.testing.assert_array_equal(toy.positions[0], hover.positions[0])  # same seed, same start
    assert toy.positions[-1, 1:, 2].mean() > hover.positions[-1, 1:, 2].mean() + 1e-3  # the toy's followers climbed
    np.testing.assert_array_equal(toy.positions[:, 0], hover.positions[:, 0])  # the same PD leader in both
    assert "| toy-climb | pd |" in (tmp_path / "table.md").read_text()
    # the CLI takes it too, with no other edit
    from click.testing import CliRunner

    from baselines.ppo.commands import evaluate_command

    out = tmp_path / "cli"
    cli = CliRunner().invoke(evaluate_command, ["--controllers", "toy-climb", "--leaders", "pd", "--episodes", "1",
                                                "--max-cycles", "10", "--out", str(out), "--no-plots",
                                                "--no-progress"])
    assert cli.exit_code == 0, cli.output
    assert "| toy-climb | pd |" in cli.output


def test_a_registered_leading_controller_is_a_leader_and_a_fixed_policy(registered):
    pytest.importorskip("stable_baselines3")
    from baselines.ppo.gym_env import FollowerGymEnv
    from baselines.training.fixed import fixed_policy_names, make_fixed_policies

    def family(env, action=0.02):
        return {a: ConstantPolicy([action, 0, 0, 0]) for a in env.possible_agents}

    registered("toy-lead", family=family, description="everyone climbs")
    assert "toy-lead" in fixed_policy_names() and "toy-lead" in ev.parse_leaders("toy-lead,pd")
    env = formation_env.parallel_env("paper-2")
    fixed = make_fixed_policies("toy-lead", env, action=0.03)
    assert set(fixed) == set(env.possible_agents) and fixed["leader"](None)[0] == np.float32(0.03)
    gym_env = FollowerGymEnv("paper-2", leader="toy-lead", max_cycles=5)
    assert isinstance(gym_env.fixed["leader"], ConstantPolicy)
    fixed_names = r"\['nmpc', 'pd', 'hover', 'nmpc-of', 'nmpc-of-lag', 'toy-lead'\]"
    with pytest.raises(ValueError, match=r"unknown fixed policy 'ppo'; valid: " + fixed_names):
        make_fixed_policies("ppo", env)


def test_a_controller_that_leads_itself_is_built_once(registered):
    built = []

    def family(env):
        built.append(1)
        return {a: ConstantPolicy([0, 0, 0, 0]) for a in env.possible_agents}

    registered("toy-once", family=family)
    env = formation_env.parallel_env("paper-2")
    policies = controllers.make_policies("toy-once", env, leader="toy-once")
    assert len(built) == 1 and set(policies) == set(env.possible_agents)
    controllers.make_policies("toy-once", env, leader="pd")
    assert len(built) == 2


def test_own_leader_controller_is_labelled_as_its_own_leader(registered, tmp_path):
    leaders_asked = []

    def make(env, path, leader):
        leaders_asked.append(leader)
        return {a: ConstantPolicy([0, 0, 0, 0]) for a in env.possible_agents}

    registered("toy-team", make, path="required", own_leader=True)
    with pytest.raises(ValueError, match="needs a path"):
        ev.parse_controllers("toy-team")
    res = ev.evaluate("toy-team:runs/x,pd", episodes=1, max_cycles=5, leaders="pd,hover", out=None, log=None)
    # the team controller flies once (its own leader), pd once per requested leader
    assert [(r["controller"], r["leader"]) for r in res.rows] == [
        ("toy-team:runs/x", "toy-team:runs/x"), ("pd", "pd"), ("pd", "hover")]
    assert len(leaders_asked) == 1


def test_registry_rejects_bad_entries(registered):
    with pytest.raises(ValueError, match="registered already"):
        controllers.register("pd", family=lambda env: {})
    with pytest.raises(ValueError, match="without ':'"):
        controllers.register("a:b", lambda env, path, leader: {})
    with pytest.raises(ValueError, match="path must be one of"):
        controllers.register("toy-bad", lambda env, path, leader: {}, path="maybe")
    registered("toy-empty", lambda env, path, leader: {"leader": leader(env)})
    with pytest.raises(ValueError, match=r"'toy-empty' returned no policy for \['follower_1', 'follower_2'\]"):
        controllers.make_policies("toy-empty", formation_env.parallel_env("paper-2"), leader="pd")
    assert controllers.get("pd").family is not None  # the failed registration left the built-in entry alone


def test_missing_robust_policy_error_names_the_file_and_the_command(tmp_path, monkeypatch):
    missing = tmp_path / "shipped" / "paper2_follower_ppo_robust.zip"
    monkeypatch.setattr(controllers, "ROBUST_PPO_FILE", missing)
    problem = controllers.get("ppo-robust").problem()
    assert str(missing) in problem and "formation-env train --recipe robust" in problem
    with pytest.raises(FileNotFoundError, match="formation-env train --recipe robust"):
        controllers.make_policies("ppo-robust", formation_env.parallel_env("paper-2"), leader="pd")
    with pytest.raises(RuntimeError, match=r"controller 'ppo-robust' cannot be built here: .*--recipe robust"):
        ev.evaluate("pd,ppo-robust", episodes=1, max_cycles=5, leaders="pd", out=None, log=None)
    from click.testing import CliRunner

    from baselines.ppo.commands import evaluate_command

    res = CliRunner().invoke(evaluate_command, ["--controllers", "ppo-robust", "--leaders", "pd", "--episodes", "1",
                                                "--max-cycles", "5", "--out", str(tmp_path / "r"), "--no-progress"])
    assert res.exit_code == 1 and "paper2_follower_ppo_robust.zip" in res.output and "Traceback" not in res.output


def test_shipped_ppo_through_the_registry_matches_make_ppo_policies():
    pytest.importorskip("stable_baselines3")
    from baselines.ppo.policy import make_ppo_policies

    env = formation_env.parallel_env("paper-2")
    obs, _ = env.reset(seed=0)
    via_registry = controllers.make_policies("ppo", env, leader="pd")
    direct = make_ppo_policies(env, None)  # the PD leader by default
    for agent in env.possible_agents:
        np.testing.assert_array_equal(via_registry[agent](obs[agent]), direct[agent](obs[agent]))
    assert type(via_registry["leader"]).__name__ == "PDPolicy" and type(direct["leader"]).__name__ == "PDPolicy"
    hovering = make_ppo_policies(env, None, leader=controllers.leader_factory("hover"))
    assert isinstance(hovering["leader"], controllers.HoverPolicy)
    with pytest.raises(TypeError, match=r"controllers.make_policies\('ppo', env, path, leader='pd'\)"):
        make_ppo_policies(env, None, leader="pd")  # names are the registry's: the controllers never import it


def test_hover_batch_matches_single_calls():
    hover = controllers.HoverPolicy()
    rows = hover.batch(np.ones((3, 7), dtype=np.float32))
    assert rows.shape == (3, 4) and rows.dtype == np.float32 and not rows.any()
    assert np.array_equal(hover(np.ones(7)), rows[0])
