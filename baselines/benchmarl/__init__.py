"""The formation env as a BenchMARL task (``pip install 'formation-env[benchmarl]'``, see ``.ci/benchmarl``).

>>> from baselines.benchmarl import FormationTask
>>> task = FormationTask.PAPER_2.get_from_yaml()  # conf/task/formation/paper_2.yaml

The task is built on ``formation_env.torchrl.FormationTorchRLEnv`` (the native batched TorchRL env), in the layout
BenchMARL's docs give for a new environment: a ``Task`` enum (``FormationTask``, one member per paper scenario), its
``TaskClass`` (``FormationClass``) and one YAML per task under ``conf/task/formation/``. Importing this package
registers the tasks in ``benchmarl.environments.task_config_registry`` (``formation/paper_2``, ``formation/paper_5``),
so BenchMARL's ``Experiment`` and ``Benchmark`` take them; ``python -m baselines.benchmarl.run algorithm=mappo
task=formation/paper_2`` is ``python -m benchmarl.run`` with this package's configs on Hydra's search path.

BenchMARL 1.5.2 declares ``torchrl<0.12`` but runs on the project's torchrl 0.15 (install it with ``pip install
--no-deps benchmarl==1.5.2``): the one name it imports that torchrl 0.15 no longer has, ``torchrl.collectors.
SyncDataCollector`` (now ``Collector``, the same class), is aliased here before BenchMARL is imported.
"""

import torchrl.collectors as _collectors

if not hasattr(_collectors, "SyncDataCollector") and hasattr(_collectors, "Collector"):
    _collectors.SyncDataCollector = _collectors.Collector  # BenchMARL 1.5.2's name of torchrl's Collector

from baselines.benchmarl.task import CONF_DIR, FormationClass, FormationTask, register

register()

__all__ = ["CONF_DIR", "FormationClass", "FormationTask", "register"]
