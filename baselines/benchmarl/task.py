"""``FormationTask`` / ``FormationClass``: the BenchMARL task over ``formation_env.torchrl.FormationTorchRLEnv``.

The YAML of a task (``conf/task/formation/<task>.yaml``) holds:

* ``scenario``: a built-in scenario (``paper-2``, ``paper-5``);
* ``max_steps``: the episode length in control steps (null: the scenario's ``max_cycles``);
* ``condition``: a condition of the robustness suite (``baselines.suite``: ``nominal``, ``wind``, ``mass``, ...; its
  env options, the suite's ground plane included), or null for the plain env;
* ``options``: further ``formation_env.EnvConfig`` fields, over the condition's;
* ``infos``: the per-agent infos the env returns (``formation_env.torchrl.INFO_KEYS``);
* ``state``: whether the env returns the global state (centralised critics use it).
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from pathlib import Path
from typing import Any

from benchmarl.environments import Task, TaskClass, task_config_registry
from benchmarl.utils import _read_yaml_config
from torchrl.data import Composite
from torchrl.envs import EnvBase

CONF_DIR = Path(__file__).resolve().parent / "conf"
"""The Hydra config folder of this package (``task/formation/*.yaml``)."""
ENV_NAME = "formation"
CONFIG_KEYS = ("scenario", "max_steps", "condition", "options", "infos", "state")


def env_options(config: dict[str, Any]) -> dict[str, Any]:
    """The ``FormationTorchRLEnv`` keyword arguments of a task config (ValueError on unknown keys or condition)."""
    unknown = sorted(set(config) - set(CONFIG_KEYS))
    if unknown:
        raise ValueError(f"unknown formation task config key(s) {unknown}; known: {list(CONFIG_KEYS)}")
    options: dict[str, Any] = {}
    condition = config.get("condition")
    if condition is not None:
        from baselines.suite import select_conditions

        (chosen,) = select_conditions([str(condition)])
        options.update(chosen.env_options)
    options.update(dict(config.get("options") or {}))
    if config.get("max_steps") is not None:
        options["max_cycles"] = int(config["max_steps"])
    infos = config.get("infos")
    options["infos"] = () if infos is None else tuple(infos)
    options["state"] = bool(config.get("state", True))
    return options


class FormationClass(TaskClass):
    """A formation task: ``get_env_fun`` builds ``FormationTorchRLEnv(scenario, num_envs, ...)`` from the config."""

    def scenario(self) -> str:
        return str(self.config.get("scenario") or self.name.lower().replace("_", "-"))

    def get_env_fun(self, num_envs: int, continuous_actions: bool, seed: int | None,
                    device: Any) -> Callable[[], EnvBase]:
        if not continuous_actions:
            raise ValueError("the formation env has continuous actions only (prefer_continuous_actions=True)")
        from formation_env.torchrl import FormationTorchRLEnv

        scenario, options = self.scenario(), env_options(copy.deepcopy(self.config))
        return lambda: FormationTorchRLEnv(scenario, num_envs, device=device, seed=seed, **options)

    def supports_continuous_actions(self) -> bool:
        return True

    def supports_discrete_actions(self) -> bool:
        return False

    def has_render(self, env: EnvBase) -> bool:
        return False

    def max_steps(self, env: EnvBase) -> int:
        return int(env.venv.max_cycles)

    def group_map(self, env: EnvBase) -> dict[str, list[str]]:
        return env.group_map

    def _groups_only(self, env: EnvBase, key: str) -> Composite:
        spec = env.full_observation_spec_unbatched.clone()
        for group in self.group_map(env):
            for name in list(spec[group].keys()):
                if name != key:
                    del spec[group][name]
        if "state" in spec.keys():
            del spec["state"]
        return spec

    def observation_spec(self, env: EnvBase) -> Composite:
        return self._groups_only(env, "observation")

    def info_spec(self, env: EnvBase) -> Composite | None:
        return self._groups_only(env, "info") if env.infos else None

    def state_spec(self, env: EnvBase) -> Composite | None:
        if "state" not in env.full_observation_spec_unbatched.keys():
            return None
        return Composite({"state": env.full_observation_spec_unbatched["state"].clone()})

    def action_spec(self, env: EnvBase) -> Composite:
        return env.full_action_spec_unbatched

    def action_mask_spec(self, env: EnvBase) -> Composite | None:
        return None

    @staticmethod
    def env_name() -> str:
        return ENV_NAME


class FormationTask(Task):
    """The formation tasks (one per paper scenario); configs in ``conf/task/formation/<name>.yaml``."""

    PAPER_2 = None
    PAPER_5 = None

    @staticmethod
    def associated_class() -> type[TaskClass]:
        return FormationClass

    def get_from_yaml(self, path: str | None = None) -> TaskClass:
        """The task with its config from ``path`` (default: this package's ``conf/task/formation/<name>.yaml``)."""
        if path is None:
            path = str(CONF_DIR / "task" / ENV_NAME / f"{self.name.lower()}.yaml")
        return self.get_task(config=_read_yaml_config(path))


def register() -> None:
    """Add ``formation/<task>`` to BenchMARL's task registry (what ``benchmarl.run`` and Hydra configs look up)."""
    for task in FormationTask:
        task_config_registry[f"{ENV_NAME}/{task.name.lower()}"] = task
