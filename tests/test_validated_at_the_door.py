"""Every option validated at the door, with one rule for ``parallel_env`` and ``vector_env`` (issue 20, item 4).

Each case was reproduced getting in before: a count that numba later failed on, a seed that only one env took,
a physical quantity without an upper bound (inf observations on the first step), a start that is already over.
"""

import numpy as np
import pytest

import formation_env
from formation_env import dynamics as dyn
from formation_env.initial_states import RandomStart
from formation_env.scenarios import DisplacedStart
from formation_env.validation import MAX_SEED, MAX_STEPS

BOTH = ["parallel", "vector"]


def make(kind, **kwargs):
    if kind == "parallel":
        return formation_env.parallel_env("paper-2", **kwargs)
    return formation_env.vector_env("paper-2", num_envs=2, **kwargs)


# ---------------------------------------------------------------- counts: one rule, an upper bound that fits int64


@pytest.mark.parametrize("kind", BOTH)
@pytest.mark.parametrize("value, error, match", [
    (2.5, TypeError, "max_cycles must be a whole number"),
    ("7", TypeError, "max_cycles must be a whole number"),
    (True, TypeError, "max_cycles must be a whole number"),
    (float("nan"), TypeError, "max_cycles must be a whole number"),
    (float("inf"), TypeError, "max_cycles must be a whole number"),
    (10**20, ValueError, "max_cycles must be <= 4611686018427387904"),
    (0, ValueError, "max_cycles must be >= 1"),
])
def test_max_cycles_has_one_rule_in_both_envs(kind, value, error, match):
    with pytest.raises(error, match=match):
        make(kind, max_cycles=value)


@pytest.mark.parametrize("kind", BOTH)
def test_the_largest_max_cycles_steps(kind):
    env = make(kind, max_cycles=MAX_STEPS)
    env.reset(seed=0)
    if kind == "parallel":
        *_, truncs, _ = env.step({a: np.zeros(4) for a in env.agents})
        assert not any(truncs.values())
    else:
        *_, truncated, _ = env.step({"leader": np.zeros((2, 4)), "followers": np.zeros((2, 2, 4))})
        assert not truncated.any()


def test_num_envs_is_a_bounded_whole_number():
    for value, error in ((2.5, TypeError), ("2", TypeError), (True, TypeError), (0, ValueError), (2**40, ValueError)):
        with pytest.raises(error, match="num_envs"):
            formation_env.vector_env("paper-2", num_envs=value)


# ---------------------------------------------------------------- seeds: one rule in both envs


@pytest.mark.parametrize("kind", BOTH)
@pytest.mark.parametrize("seed, error", [
    (-1, ValueError), (1.5, TypeError), ("1", TypeError), (True, TypeError), (np.uint64(2**63), ValueError),
    (2**63, ValueError), ((s for s in range(2)), TypeError), (np.float64(3.0), TypeError),
])
def test_bad_seeds_are_named_alike_in_both_envs(kind, seed, error):
    env = make(kind)
    env.reset(seed=0)
    with pytest.raises(error, match="seed"):
        env.reset(seed=seed)


@pytest.mark.parametrize("seed", [[True, True], [1, None], [1, 2.0], [-1, 2], [1]])
def test_bad_seed_sequences_are_named(seed):
    env = make("vector")
    with pytest.raises((TypeError, ValueError), match="seed"):
        env.reset(seed=seed)


def test_a_seed_one_env_takes_the_other_takes_and_they_fly_alike():
    seed = np.uint64(MAX_SEED - 1)
    venv = formation_env.vector_env("paper-2", num_envs=2)
    obs, _ = venv.reset(seed=seed)
    for e in range(2):
        env = formation_env.parallel_env("paper-2")
        single, _ = env.reset(seed=int(seed) + e)
        np.testing.assert_array_equal(single["leader"], obs["leader"][e])
    with pytest.raises(ValueError, match="last formation"):
        venv.reset(seed=MAX_SEED)  # formation 1 would get 2**63
    with pytest.raises(ValueError, match="seed"):
        formation_env.vector_env("paper-2", num_envs=2, seed=-3)


# ---------------------------------------------------------------- reset options and a closed vector env


def test_vector_reset_options_must_be_a_dict_like_parallel_env():
    venv = make("vector")
    venv.reset(seed=0)
    before = venv.world.states.copy()
    for bad in ("abc", [("initial_states", None)], 3):
        with pytest.raises(TypeError, match="reset options must be a dict"):
            venv.reset(seed=5, options=bad)
    np.testing.assert_array_equal(venv.world.states, before)  # nothing was reset


def test_vector_env_refuses_to_step_or_reset_after_close():
    venv = make("vector")
    venv.reset(seed=0)
    venv.close()
    with pytest.raises(RuntimeError, match="after close"):
        venv.step({"leader": np.zeros((2, 4)), "followers": np.zeros((2, 2, 4))})
    with pytest.raises(RuntimeError, match="after close"):
        venv.reset(seed=0)
    venv.close()  # closing twice is fine


def _states(positions):
    return np.array([dyn.hover_state(p) for p in positions])


@pytest.mark.parametrize("mutate, match", [
    (lambda s: s.__setitem__((2, dyn.POS), [0, 1, 1]),
     r"x of 'follower_1' and x of 'follower_2' are 0.000 m apart.*collision_distance"),
    (lambda s: s.__setitem__((1, dyn.POS), [0, 0.2, 1]), r"x of 'leader' and x of 'follower_1' are 0.200 m apart"),
    (lambda s: s.__setitem__((0, dyn.QUAT), [1.0, 0, 0, 0]), r"q of 'leader' tilts.*180.0 deg.*flip limit 60.0"),
    (lambda s: s.__setitem__((2, dyn.QUAT), [np.sin(0.6), 0, 0, np.cos(0.6)]), r"q of 'follower_2' tilts.*68.8"),
])
def test_a_start_that_is_already_over_is_rejected(mutate, match):
    env = formation_env.parallel_env("paper-2")
    env.reset(seed=0)
    before = env.true_states()
    states = _states([(0, 0, 1), (0, 1, 1), (0, -1, 1)])
    mutate(states)
    with pytest.raises(ValueError, match="initial_states: " + match):
        env.reset(options={"initial_states": states})
    np.testing.assert_array_equal(env.true_states(), before)


def test_a_start_on_the_ground_is_rejected_with_the_ground_option_only():
    states = _states([(0, 0, 1), (0, 1, 1), (0, -1, -0.5)])
    formation_env.parallel_env("paper-2").reset(seed=0, options={"initial_states": states})  # no ground: fine
    with pytest.raises(ValueError, match=r"x\[2\] of 'follower_2' = -0.5 is on the ground"):
        formation_env.parallel_env("paper-2", ground=True).reset(seed=0, options={"initial_states": states})


def test_a_start_just_outside_the_limits_flies():
    states = _states([(0, 0, 1), (0, 0.31, 1), (0, -1, 1)])  # 1 cm outside collision_distance
    states[2, dyn.QUAT] = [np.sin(np.radians(29.5)), 0, 0, np.cos(np.radians(29.5))]  # 59 deg roll
    env = formation_env.parallel_env("paper-2")
    _, infos = env.reset(seed=0, options={"initial_states": states})
    assert infos["leader"]["termination_reason"] == 0


# ---------------------------------------------------------------- physical bounds of the options and the starts


@pytest.mark.parametrize("option, value, error, match", [
    ("wind_force", (1e300, 0, 0), ValueError, r"wind_force\[0\] must be <= 100.*MAX_WIND_FORCE"),
    ("wind_force", (0, 0, -101.0), ValueError, r"wind_force\[2\] must be >= -100"),
    ("wind_force", (True, 0, 0), TypeError, r"wind_force\[0\] must be a real number"),
    ("wind_gust_std", 1e300, ValueError, "wind_gust_std must be <= 100.*MAX_WIND_FORCE"),
    ("range_noise_std", 1e300, ValueError, "range_noise_std.*must be <= 10.*MAX_RANGE_NOISE_STD"),
    ("bearing_noise_std", 4.0, ValueError, "bearing_noise_std.*must be <= 3.14.*MAX_BEARING_NOISE_STD"),
    ("motor_lag", 1e300, ValueError, "motor_lag must be <= 10.*MAX_MOTOR_LAG"),
])
@pytest.mark.parametrize("kind", BOTH)
def test_physical_options_have_upper_bounds(kind, option, value, error, match):
    with pytest.raises(error, match=match):
        make(kind, **{option: value})


@pytest.mark.parametrize("kind", BOTH)
def test_options_at_their_bounds_give_finite_observations(kind):
    env = make(kind, wind_force=(100.0, -100.0, 100.0), wind_gust_std=100.0, range_noise_std=10.0,
               bearing_noise_std=np.pi, motor_lag=10.0)
    obs, _ = env.reset(seed=0)
    for _ in range(3):
        if kind == "parallel":
            if not env.agents:
                break
            obs, rewards, *_ = env.step({a: np.zeros(4) for a in env.agents})
            values = [*obs.values(), np.array(list(rewards.values()))]
        else:
            obs, rewards, *_ = env.step({"leader": np.zeros((2, 4)), "followers": np.zeros((2, 2, 4))})
            values = [*obs.values(), *rewards.values()]
        assert all(np.isfinite(v).all() for v in values)


@pytest.mark.parametrize("fields, error, match", [
    (dict(max_speed=1e300), ValueError, "RandomStart.max_speed must be <= 10000.*VELOCITY_BOUND"),
    (dict(leader_position=(0, 0, 1e7)), ValueError,
     r"RandomStart.leader_position\[2\] must be <= 1e\+06.*POSITION_BOUND"),
    (dict(leader_position=(True, True, True)), TypeError, r"RandomStart.leader_position\[0\] must be a real number"),
    (dict(leader_position=(0, 0)), ValueError, "RandomStart.leader_position must be 3 numbers"),
    (dict(leader_position="abc"), ValueError, "RandomStart.leader_position must be 3 numbers"),
    (dict(max_displacement=1e300), ValueError, "RandomStart.max_displacement must be <= 1e\\+06"),
    (dict(min_pair_distance=float("inf")), ValueError, "RandomStart.min_pair_distance must be finite"),
])
def test_random_start_has_the_bounds_of_initial_states(fields, error, match):
    with pytest.raises(error, match=match):
        RandomStart(**fields)
    with pytest.raises(error, match=match):  # and as the env option, from a dict of fields
        formation_env.parallel_env("paper-2", random_start=fields)


@pytest.mark.parametrize("fields, error, match", [
    (dict(leader_position=(0, 0, 1e7)), ValueError, r"DisplacedStart.leader_position\[2\] must be <= 1e\+06"),
    (dict(leader_position=(True, 0, 1)), TypeError, r"DisplacedStart.leader_position\[0\] must be a real number"),
    (dict(max_displacement=-1.0), ValueError, "DisplacedStart.max_displacement must be >= 0"),
    (dict(min_pair_distance="0.5"), TypeError, "DisplacedStart.min_pair_distance must be a real number"),
    (dict(max_tries=2.5), TypeError, "DisplacedStart.max_tries must be a whole number"),
])
def test_displaced_start_is_validated(fields, error, match):
    with pytest.raises(error, match=match):
        DisplacedStart(**fields)


def test_valid_starts_keep_their_values():
    start = RandomStart(leader_position=np.array([0.0, 1.0, 2.0]), max_speed=0.2)
    assert start.leader_position == (0.0, 1.0, 2.0) and all(type(c) is float for c in start.leader_position)
    assert DisplacedStart().leader_position == (0.0, 0.0, 1.0)


# ---------------------------------------------------------------- command-line counts and floats: usage errors (exit 2)


@pytest.mark.parametrize("args, option", [
    (["bench", "nmpc", "--steps", "0"], "--steps"),
    (["bench", "nmpc", "--steps", "-3"], "--steps"),
    (["bench", "nmpc", "--sweep", "--max-time", "nan"], "--max-time"),
    (["bench", "nmpc", "--sweep", "--max-time", "0"], "--max-time"),
    (["bench", "env", "--seconds", "inf"], "--seconds"),
    (["bench", "env", "--seconds", "nan"], "--seconds"),
])
def test_bench_counts_and_floats_are_usage_errors(args, option):
    from click.testing import CliRunner

    from baselines.cli import main

    res = CliRunner().invoke(main, args)
    assert res.exit_code == 2 and f"Invalid value for '{option}'" in res.output, res.output
