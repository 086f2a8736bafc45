"""The import structure: one training layer under the library packages, a registry that loads no controller's code,
no import circles through them, and the first import paths of the moved names still working."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BASELINES = ROOT / "baselines"
HEAVY = ("torch", "casadi", "stable_baselines3", "ray", "numba")


def _loaded_after(code: str, blocked: tuple[str, ...] = ()) -> set[str]:
    """The modules in ``sys.modules`` after running ``code`` in a fresh interpreter (``blocked`` made unimportable)."""
    script = ("import sys\n"
              f"for name in {blocked!r}:\n"
              "    sys.modules[name] = None\n"
              f"{code}\n"
              "print('\\n'.join(sorted(sys.modules)))\n")
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert result.returncode == 0, result.stderr[-3000:]
    return set(result.stdout.split())


def _under(modules: set[str], *packages: str) -> list[str]:
    return sorted(m for m in modules if any(m == p or m.startswith(p + ".") for p in packages))


def test_the_registry_loads_no_controller_code_and_no_heavy_library():
    loaded = _loaded_after("import baselines.controllers as c\nassert 'ppo' in c.names() and 'nmpc' in c.names()")
    assert not _under(loaded, *HEAVY), _under(loaded, *HEAVY)
    assert not _under(loaded, "baselines.ppo", "baselines.rllib", "baselines.nmpc", "baselines.training",
                      "baselines.imitation", "baselines.benchmarl")


def test_rllib_imports_neither_the_sb3_path_nor_stable_baselines3():
    pytest.importorskip("ray.rllib")
    modules = sorted(f"baselines.rllib.{p.stem}" for p in (BASELINES / "rllib").glob("*.py") if p.stem != "__init__")
    loaded = _loaded_after("\n".join(f"import {m}" for m in modules))
    sb3 = _under(loaded, "stable_baselines3", "baselines.ppo")
    assert not sb3, sb3
    assert "baselines.rllib.env" in loaded and "baselines.rllib.policy" in loaded


def test_rllib_settings_and_checkpoints_read_without_ray():
    """A run folder's settings and checkpoint markers are plain data (the RLlib config is built elsewhere)."""
    loaded = _loaded_after("from baselines.rllib.config import RLlibTrainConfig\n"
                           "from baselines.rllib.checkpoints import checkpoint_problem\n"
                           "RLlibTrainConfig(leader='pd')", blocked=("ray", "torch", "stable_baselines3"))
    assert "baselines.rllib.checkpoints" in loaded and not _under(loaded, "baselines.ppo")


def test_the_training_layer_imports_no_learning_library():
    pytest.importorskip("stable_baselines3")
    loaded = _loaded_after("import baselines.training.reward, baselines.training.features, baselines.training.fixed, "
                           "baselines.training.leaders, baselines.training.hyperparameters\n"
                           "import formation_env\n"
                           "from baselines.training.leaders import batched_leader\n"
                           "batched_leader('pd', 'paper-2', 2, 10, None)")
    assert not _under(loaded, "torch", "stable_baselines3", "ray", "casadi")
    assert not _under(loaded, "baselines.ppo", "baselines.rllib", "baselines.imitation", "baselines.nmpc")


def _imports_of(path: Path) -> set[str]:
    """The ``baselines.*`` modules a file imports anywhere in it (module level or inside a function)."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            names.update(f"{node.module}.{a.name}" for a in node.names)
    return {n for n in names if n.split(".")[0] == "baselines"}


def _module_graph() -> dict[str, set[str]]:
    files = {".".join(p.relative_to(ROOT).with_suffix("").parts): p for p in BASELINES.rglob("*.py")}
    files = {name.removesuffix(".__init__"): path for name, path in files.items()}
    return {name: {m for m in _imports_of(path) if m in files and m != name} for name, path in files.items()}


def _circles(graph: dict[str, set[str]]) -> list[set[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[set[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.add(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(component)

    for v in graph:
        if v not in index:
            visit(v)
    return found


def test_no_import_circle_runs_through_the_training_layer_or_the_sb3_rllib_and_imitation_packages():
    """Lazy imports inside functions count too: a circle of them is a circle of the design (the registry's lazy
    imports of the controllers it names included: their code must not import it back).

    Not watched yet: ``baselines.benchmarl.task`` takes its conditions from ``baselines.suite``, which reaches the
    registry, which names ``baselines.benchmarl.policy`` (the condition catalogue is to leave ``suite.py``); and
    ``cells`` <-> ``evaluate``."""
    watched = ("baselines.training", "baselines.ppo", "baselines.rllib", "baselines.imitation")
    circles = [sorted(c) for c in _circles(_module_graph())
               if any(m == w or m.startswith(w + ".") for m in c for w in watched)]
    assert not circles, circles


def test_no_library_package_imports_another():
    graph = _module_graph()
    libraries = ("baselines.ppo", "baselines.rllib", "baselines.benchmarl")
    crossing = sorted((a, b) for a, targets in graph.items() for b in targets
                      for la in libraries for lb in libraries
                      if la != lb and (a == la or a.startswith(la + ".")) and (b == lb or b.startswith(lb + ".")))
    assert not crossing, crossing
    training = [(a, b) for a, targets in graph.items() if a.startswith("baselines.training") for b in targets
                if b.startswith(libraries)]
    assert not training, training


def test_the_first_import_paths_of_the_moved_names_still_work():
    pytest.importorskip("stable_baselines3")
    from baselines import controllers, ppo
    from baselines.ppo import adapters
    from baselines.ppo import features as ppo_features
    from baselines.ppo.gym_env import FollowerGymEnv
    from baselines.ppo.subproc import SubprocSharedFollowerVecEnv
    from baselines.ppo.vec_env import SharedFollowerVecEnv
    from baselines.training import features, fixed, leaders, reward

    assert adapters.SharedFollowerVecEnv is SharedFollowerVecEnv is ppo.SharedFollowerVecEnv
    assert adapters.SubprocSharedFollowerVecEnv is SubprocSharedFollowerVecEnv
    assert adapters.FollowerGymEnv is FollowerGymEnv is ppo.FollowerGymEnv
    assert adapters.TrainReward is reward.TrainReward is ppo.TrainReward
    assert adapters.make_fixed_policies is fixed.make_fixed_policies
    assert adapters.batched_leader is leaders.batched_leader and adapters.HoverPolicy is controllers.HoverPolicy
    assert ppo_features.FollowerFeatures is features.FollowerFeatures


def test_both_trainers_take_ppos_defaults_from_one_place():
    pytest.importorskip("stable_baselines3")
    from baselines.ppo.train import TrainConfig
    from baselines.rllib.config import RLlibTrainConfig
    from baselines.training.hyperparameters import PPO_DEFAULTS
    from baselines.training.reward import TrainReward

    sb3, rllib, d = TrainConfig(), RLlibTrainConfig(), PPO_DEFAULTS
    assert (sb3.learning_rate, sb3.gamma, sb3.gae_lambda, sb3.clip_range, sb3.ent_coef, sb3.vf_coef,
            sb3.max_grad_norm, sb3.n_epochs, sb3.log_std_init, tuple(sb3.net_arch), sb3.activation) == (
        d.learning_rate, d.gamma, d.gae_lambda, d.clip_range, d.ent_coef, d.vf_coef, d.max_grad_norm, d.n_epochs,
        d.log_std_init, d.net_arch, d.activation)
    assert (rllib.learning_rate, rllib.gamma, rllib.lambda_, rllib.clip_param, rllib.entropy_coeff,
            rllib.vf_loss_coeff, rllib.grad_clip, rllib.num_epochs, rllib.log_std_init, rllib.hidden) == (
        d.learning_rate, d.gamma, d.gae_lambda, d.clip_range, d.ent_coef, d.vf_coef, d.max_grad_norm, d.n_epochs,
        d.log_std_init, d.net_arch)
    assert sb3.reward() == TrainReward() and rllib.reward == TrainReward().as_dict()
