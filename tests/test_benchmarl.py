"""The BenchMARL task (``baselines.benchmarl``): one MAPPO iteration on paper-2 through BenchMARL's own
``Experiment``, its checkpoint flown by the controller ``benchmarl:DIR``. Skipped where BenchMARL is not installed
(it is not in the main CI venv: ``.ci/benchmarl`` builds a venv with it and runs this file)."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

pytest.importorskip("torchrl", reason="the BenchMARL task needs the torchrl extra")
if importlib.util.find_spec("benchmarl") is None:  # not importorskip: baselines.benchmarl must come first (torchrl)
    pytest.skip("BenchMARL is not installed (pip install --no-deps benchmarl==1.5.2, see .ci/benchmarl)",
                allow_module_level=True)

import formation_env  # noqa: E402
from baselines.benchmarl import FormationTask  # noqa: E402
from baselines.benchmarl.task import env_options  # noqa: E402
from baselines.controllers import make_policies  # noqa: E402


def _experiment(tmp_path, algorithm: str = "mappo", **task_config):
    from benchmarl.algorithms import IppoConfig, MappoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig

    config = ExperimentConfig.get_from_yaml()
    config.max_n_iters = 1
    config.on_policy_collected_frames_per_batch = 200
    config.on_policy_n_envs_per_worker = 10
    config.on_policy_n_minibatch_iters = 1
    config.on_policy_minibatch_size = 100
    config.loggers = ["csv"]
    config.evaluation = False
    config.create_json = False
    config.checkpoint_at_end = True
    config.save_folder = str(tmp_path)
    task = FormationTask.PAPER_2.get_from_yaml()
    task.config.update(task_config)
    algorithm_config = {"mappo": MappoConfig, "ippo": IppoConfig}[algorithm].get_from_yaml()
    return Experiment(task=task, algorithm_config=algorithm_config, model_config=MlpConfig.get_from_yaml(),
                      critic_model_config=MlpConfig.get_from_yaml(), seed=0, config=config)


def test_one_mappo_iteration_then_evaluate(tmp_path):
    experiment = _experiment(tmp_path)
    assert experiment.on_policy and experiment.task.max_steps(experiment.test_env) == 800
    experiment.run()
    assert experiment.total_frames == 200
    (run,) = [p for p in tmp_path.iterdir() if (p / "config.pkl").exists()]
    assert list((run / "checkpoints").glob("checkpoint_200.pt"))
    env = formation_env.parallel_env("paper-2")
    policies = make_policies("benchmarl", env, path=str(run))
    obs, _ = env.reset(seed=0)
    for _ in range(3):
        actions = {a: policies[a](obs[a]) for a in env.agents}
        assert all(a.shape == (4,) and a.dtype == np.float32 and np.all(np.abs(a) <= 1) for a in actions.values())
        obs, *_ = env.step(actions)


def test_task_config_selects_scenario_and_condition():
    task = FormationTask.PAPER_5.get_from_yaml()
    assert task.scenario() == "paper-5"
    options = env_options({**task.config, "condition": "wind", "max_steps": 50})
    assert options["max_cycles"] == 50 and options["wind_force"] == (0.15, 0.0, 0.0) and options["ground"] is True
    env = task.get_env_fun(num_envs=3, continuous_actions=True, seed=0, device="cpu")()
    assert env.batch_size == (3,) and env.n_followers == 5 and task.group_map(env)["follower"][-1] == "follower_5"
    with pytest.raises(ValueError, match="unknown formation task config"):
        env_options({"scenario": "paper-2", "typo": 1})
    with pytest.raises(ValueError):
        env_options({"condition": "no-such-condition"})
    with pytest.raises(ValueError, match="continuous"):
        task.get_env_fun(num_envs=1, continuous_actions=False, seed=0, device="cpu")
