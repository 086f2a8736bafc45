"""The world as a schema: one declaration of the metrics (``formation_env.metrics``) from which the kernels' rows and
the infos of both envs are built; ``parallel_env`` reads the world's rewards and end flags."""

import numpy as np
import pytest

import formation_env
from formation_env import metrics
from formation_env.metrics import INFO_KEYS, INFO_METRICS, METRICS, ROW


def test_the_declaration_is_consistent():
    assert len({m.name for m in METRICS}) == len(METRICS) == metrics.N_METRICS
    assert [ROW[m.name] for m in METRICS] == list(range(len(METRICS)))
    assert (metrics.COST, metrics.SLOT_ERROR) == (ROW["cost"], ROW["slot_error"])
    assert all(m.unit and m.meaning and m.scope in metrics.SCOPES for m in METRICS)
    assert formation_env.PRIVILEGED_INFOS == tuple(m.name for m in INFO_METRICS if m.privileged)
    with pytest.raises(ValueError, match="scope"):
        metrics.Metric("x", "m", "team", "?")


def test_parallel_infos_are_the_metric_rows_of_the_world():
    env = formation_env.parallel_env("paper-5", message_delay=2)
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(5):
        _, rewards, *_, infos = env.step({a: rng.uniform(-0.1, 0.1, 4).astype(np.float32) for a in env.agents})
        world = env._world
        for i, agent in enumerate(env.possible_agents):
            assert tuple(infos[agent]) == INFO_KEYS
            for m in INFO_METRICS:
                assert infos[agent][m.name] == world.metrics[0, ROW[m.name], i], (agent, m.name)
            assert rewards[agent] == world.reward[0, i] == -world.metrics[0, metrics.COST, i]
    assert infos["leader"]["message_age"] == 0 and infos["follower_1"]["message_age"] == 2


def test_vector_infos_are_the_metric_rows_of_the_world():
    venv = formation_env.vector_env("paper-5", 3, seed=1)
    venv.reset()
    _, _, _, _, infos = venv.step({"leader": np.zeros((3, 4), np.float32),
                                   "followers": np.zeros((3, 5, 4), np.float32)})
    world = venv.world
    for m in INFO_METRICS:
        np.testing.assert_array_equal(infos[m.name], world.metrics[:, ROW[m.name], 1:])
        assert (f"leader_{m.name}" in infos) == (m.scope != "follower")
        if m.scope != "follower":
            np.testing.assert_array_equal(infos[f"leader_{m.name}"], world.metrics[:, ROW[m.name], 0])
    assert "cost" not in infos and "leader_message_age" not in infos


def test_parallel_env_reads_the_worlds_rewards_and_end_flags():
    """The end flags and rewards are the world's (``_episode_end``), not a second computation in ``env.py``."""
    env = formation_env.parallel_env("paper-2")
    env.reset(seed=0)
    world = env._world
    step = world.step

    def step_then_mark(actions):
        n = step(actions)
        world.truncated[0] = True  # as if the world's time limit had come
        world.reward[0] = [1.0, 2.0, 3.0]
        return n

    world.step = step_then_mark
    _, rewards, terminations, truncations, _ = env.step({a: np.zeros(4, np.float32) for a in env.agents})
    assert all(truncations.values()) and not any(terminations.values()) and env.agents == []
    assert rewards == {"leader": 1.0, "follower_1": 2.0, "follower_2": 3.0}


@pytest.mark.parametrize("options", [{}, dict(message_delay=3, include_position=True, wind_force=(0.1, 0, 0))])
def test_every_declared_world_array_has_its_declared_shape_and_dtype(options):
    from formation_env.world import ARENA_FIELDS, WORLD_ARRAYS, FormationWorld

    world = FormationWorld(formation_env.make_scenario("paper-5"), 3, formation_env.EnvConfig(**options), 20)
    world.reset_formations(np.arange(3))
    world.step(np.zeros((3, 6, 4)))
    names = [a.name for a in WORLD_ARRAYS]
    assert len(set(names)) == len(names)
    assert ARENA_FIELDS == tuple(a.name for a in WORLD_ARRAYS if a.role == "arena")
    for array in WORLD_ARRAYS:
        value = getattr(world, array.name)
        assert value.shape == world.shape_of(array) and value.dtype == array.dtype, array.name
        assert array.meaning and array.role in ("arena", "kernel", "state", "output")
        if array.role == "arena":  # a view of the one buffer the kernels read
            assert np.shares_memory(value, world._arena), array.name
    assert world.history.shape == (3, options.get("message_delay", 0) + 1, 16)


def test_a_world_array_off_its_declaration_is_refused(monkeypatch):
    from formation_env import world as world_module

    bad = tuple(world_module.WorldArray(a.name, ("B", "A", 12), a.dtype, a.role, a.meaning) if a.name == "states"
                else a for a in world_module.WORLD_ARRAYS)
    monkeypatch.setattr(world_module, "WORLD_ARRAYS", bad)
    with pytest.raises(AssertionError, match="states"):
        world_module.FormationWorld(formation_env.make_scenario("paper-2"), 2, formation_env.EnvConfig(), 20)


def test_the_observation_of_a_formation_is_one_call_in_the_source():
    """Both kernels (reset and step) observe through ``_observe_formation``: ``_observe_one(`` is called once."""
    import inspect

    from formation_env import world

    source = inspect.getsource(world)
    assert source.count("_observe_one(states[b]") == 1
    assert inspect.getsource(world._observe_source).count("_observe_formation(") == 1
    assert inspect.getsource(world._step_source).count("_observe_formation(") == 1


def test_the_kernels_inputs_are_read_from_the_declarations():
    """The kernels take the arena, then one tuple per declaration (``KERNEL_FIELDS``, ``OUTPUT_FIELDS``,
    ``TASK_FIELDS``), not 35 hand-listed positional arrays: each tuple holds the world's declared arrays (the same
    objects, so the kernels write into them), in the declared order."""
    import inspect

    from formation_env import world as world_module
    from formation_env.world import KERNEL_FIELDS, OUTPUT_FIELDS, TASK_FIELDS, WORLD_ARRAYS, FormationWorld

    assert KERNEL_FIELDS == tuple(a.name for a in WORLD_ARRAYS if a.role == "kernel") == ("k", "head", "active")
    assert OUTPUT_FIELDS == tuple(a.name for a in WORLD_ARRAYS if a.role == "output")
    scenario = formation_env.make_scenario("paper-2")
    world = FormationWorld(scenario, 2, formation_env.EnvConfig(message_delay=2, motor_lag=0.03), 30)
    world.reset_formations(np.arange(2))
    noise = (np.zeros((2, 2, 2)), np.zeros((2, 2, 2, 3)))
    arena, layout, state, outputs, task, reference, got_noise = world._kernel_inputs(noise)
    assert arena is world._arena and layout is world._layout and got_noise is noise
    assert all(a is getattr(world, name) for a, name in zip(state, KERNEL_FIELDS, strict=True))
    assert all(a is getattr(world, name) for a, name in zip(outputs, OUTPUT_FIELDS, strict=True))
    assert reference[0] is world._table and reference[1] == world._table_start
    values = dict(zip((name for name, _ in TASK_FIELDS), task, strict=True))
    assert values["radius"] == scenario.sensing_radius and values["dt"] == scenario.delta
    assert values["delay"] == 2 and values["max_cycles"] == 30 and values["horizon"] == scenario.horizon
    assert values["lag_alpha"] == world._lag_alpha and 0.0 < values["lag_alpha"] < 1.0
    assert all(meaning for _, meaning in TASK_FIELDS)
    for kernel, first in ((world_module._step_source(False, False), ["n_chunks", "actions", "got"]),
                          (world_module._observe_source(False), ["n_chunks", "rows"])):
        assert list(inspect.signature(kernel).parameters) == first + ["arena", "layout", "state", "outputs", "task",
                                                                       "reference", "noise"]
