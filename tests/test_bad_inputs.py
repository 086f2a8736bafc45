"""Bad input: clear errors naming what was wrong, env state unchanged bit for bit."""

import pickle

import numpy as np
import pytest
from _util import same

import formation_env
from formation_env.scenarios import Scenario, custom_scenario


def snapshot(env):
    w = env._world
    return pickle.dumps((w.states, w.k, w.history, w.head, w.received, w.age, env._rng.bit_generator.state, env.agents))


@pytest.fixture
def env():
    e = formation_env.parallel_env("paper-2", message_loss=0.2)
    e.reset(seed=0)
    return e


def good(env):
    return {a: np.zeros(4, np.float32) for a in env.agents}


@pytest.mark.parametrize(
    "mutate, error, match",
    [
        (lambda a: a.update(follower_1=np.array([np.nan, 0, 0, 0], np.float32)), ValueError, "follower_1.*not finite"),
        (lambda a: a.update(leader=np.array([np.inf, 0, 0, 0])), ValueError, "leader.*not finite"),
        (lambda a: a.update(follower_2=np.zeros(3, np.float32)), ValueError, "follower_2.*shape"),
        (lambda a: a.update(follower_2=np.zeros((1, 4), np.float32)), ValueError, "follower_2.*shape"),
        (lambda a: a.update(follower_2=np.float32(0.0)), ValueError, "follower_2.*shape"),
        (lambda a: a.update(leader=np.array(["a", "b", "c", "d"])), ValueError, "leader.*dtype"),
        (lambda a: a.pop("follower_1"), ValueError, "missing \\['follower_1'\\]"),
        (lambda a: a.update(follower_9=np.zeros(4)), ValueError, "unknown \\['follower_9'\\]"),
    ],
)
def test_bad_actions_raise_and_leave_state_unchanged(env, mutate, error, match):
    before = snapshot(env)
    actions = good(env)
    mutate(actions)
    with pytest.raises(error, match=match):
        env.step(actions)
    assert snapshot(env) == before
    env.step(good(env))  # still usable


def test_out_of_box_action_is_clipped_like_the_clipped_one():
    a = formation_env.parallel_env("paper-2")
    b = formation_env.parallel_env("paper-2")
    a.reset(seed=1)
    b.reset(seed=1)
    big = {ag: np.array([2.0, -3.0, 0.5, 1.5]) for ag in a.agents}
    clipped = {ag: np.clip(v, -1, 1).astype(np.float32) for ag, v in big.items()}
    ra, rb = a.step(big), b.step(clipped)
    assert same(ra[:4], rb[:4])
    assert ra[4]["leader"]["action_clipped"] is True and rb[4]["leader"]["action_clipped"] is False


def test_lists_and_float64_are_cast(env):
    actions = {a: [0.0, 0.0, 0.0, 0.0] for a in env.agents}
    actions["leader"] = np.zeros(4, np.float64)
    env.step(actions)


def test_step_before_reset_and_after_end():
    env = formation_env.parallel_env("paper-2", max_cycles=2)
    with pytest.raises(RuntimeError, match="before reset"):
        env.step({})
    env.reset(seed=0)
    env.step(good(env))
    env.step(good(env))
    with pytest.raises(RuntimeError, match="episode ended"):
        env.step({a: np.zeros(4) for a in env.possible_agents})


def test_bad_reset_options(env):
    before = snapshot(env)
    with pytest.raises(ValueError, match="shape"):
        env.reset(options={"initial_states": np.zeros((2, 13))})
    bad = np.zeros((3, 13))
    with pytest.raises(ValueError, match="not unit"):
        env.reset(options={"initial_states": bad})
    bad[:, 9] = 1.0
    bad[1, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        env.reset(options={"initial_states": bad})
    assert snapshot(env) == before
    with pytest.warns(UserWarning, match="unknown option"):
        env.reset(options={"start": 1})


def test_bad_configuration():
    with pytest.raises(ValueError, match="max_cycles"):
        formation_env.parallel_env("paper-2", max_cycles=0)
    with pytest.raises(ValueError, match="render_mode"):
        formation_env.parallel_env("paper-2", render_mode="video")
    with pytest.raises(TypeError, match="include_position"):
        formation_env.parallel_env("paper-2", include_position="yes")
    with pytest.raises(ValueError, match="delay_steps"):
        formation_env.parallel_env("paper-2", message_delay=-1)
    with pytest.raises(ValueError, match="range_std"):
        formation_env.parallel_env("paper-2", range_noise_std=-0.1)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(chi_hat_FL=()), "at least one follower"),
        (dict(chi_hat_FL=((0, 2.0, 0),)), "not inside the sensing radius"),
        (dict(chi_hat_FL=((0, 1.0, 0), (0, 1.0, 0))), "share a slot"),
        (dict(chi_hat_FL=((0, 1.0, 0),), delta=0.0), "delta"),
        (dict(chi_hat_FL=((0, 1.0, 0),), delta=-0.05), "delta"),
        (dict(chi_hat_FL=((0, 1.0, 0),), v_hat=lambda t: np.zeros(3)), "v_hat"),
        (dict(chi_hat_FL=((0, 1.0, 0, 2),)), "3-vectors"),
    ],
)
def test_nonsense_scenarios_are_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Scenario(name="bad", **kwargs)


def test_custom_scenario_any_followers_and_velocity():
    sc = custom_scenario("line-3", [(0, -0.8, 0), (0, 0.8, 0), (0.8, 0, 0)],
                         v_hat=lambda t: np.column_stack([0.03 * np.ones_like(t), np.zeros_like(t), np.zeros_like(t)]))
    env = formation_env.parallel_env(sc, max_cycles=10)
    obs, _ = env.reset(seed=0)
    assert len(env.possible_agents) == 4
    with pytest.raises(TypeError, match="unknown field"):
        custom_scenario("x", [(0, 1, 0)], radius=2.0)


# ---------------------------------------------------------------- options: types and ranges at construction


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        (dict(message_delay=2.5), TypeError, "message_delay.*whole number"),
        (dict(message_delay="1"), TypeError, "message_delay.*whole number"),
        (dict(message_loss="0.1"), TypeError, "message_loss.*real number"),
        (dict(message_loss=True), TypeError, "message_loss.*real number"),
        (dict(range_noise_std="0.01"), TypeError, "range_noise_std.*real number"),
        (dict(bearing_noise_std=float("nan")), ValueError, "bearing_noise_std.*finite"),
        (dict(include_position=1), TypeError, "include_position.*bool"),
        (dict(broadcast_position="no"), TypeError, "broadcast_position.*bool"),
        (dict(terminate_on_disconnect=None), TypeError, "terminate_on_disconnect.*bool"),
        (dict(max_cycles=2.7), TypeError, "max_cycles.*whole number"),
        (dict(max_cycles="100"), TypeError, "max_cycles.*whole number"),
        (dict(max_cycles=float("inf")), TypeError, "max_cycles.*whole number"),
        (dict(max_cycles=-5), ValueError, "max_cycles.*>= 1"),
        (dict(cost_weights="heavy"), TypeError, "cost_weights"),
    ],
)
def test_bad_option_values_are_named_at_construction(kwargs, error, match):
    with pytest.raises(error, match=match):
        formation_env.parallel_env("paper-2", **kwargs)


@pytest.mark.parametrize(
    "fields, error, match",
    [
        (dict(horizon=1.5), TypeError, "horizon must be a whole number"),
        (dict(horizon=0), ValueError, "horizon must be >= 1"),
        (dict(max_tilt_deg=720.0), ValueError, "max_tilt_deg must be <= 180"),
        (dict(max_tilt_deg="60"), TypeError, "max_tilt_deg must be a real number"),
        (dict(sensing_radius="1.5"), TypeError, "sensing_radius must be a real number"),
        (dict(max_cycles=10.5), TypeError, "max_cycles must be a whole number"),
        (dict(params=formation_env.QuadrotorParams(mass=0.5), delta="0.05"), TypeError, "delta"),
    ],
)
def test_bad_scenario_fields_are_named(fields, error, match):
    with pytest.raises(error, match=match):
        custom_scenario("bad", [(0, 1.0, 0)], **fields)


def test_whole_floats_are_counts():
    env = formation_env.parallel_env("paper-2", max_cycles=3.0, message_delay=2.0)  # used to fail with a TypeError
    assert env.max_cycles == 3 and type(env.max_cycles) is int
    obs, _ = env.reset(seed=0)
    while env.agents:
        obs, *_ = env.step({a: np.zeros(4, np.float32) for a in env.agents})
    assert env.observation_layout("follower_1").get(obs["follower_1"], "message_age")[0] == 2
    sc = custom_scenario("h", [(0, 1.0, 0)], horizon=5.0)
    assert sc.horizon == 5 and type(sc.horizon) is int


def test_bad_quadrotor_and_weight_values_are_named():
    with pytest.raises(TypeError, match="QuadrotorParams.mass must be a real number"):
        formation_env.QuadrotorParams(mass="0.68")
    with pytest.raises(ValueError, match="QuadrotorParams.inertia must have 3"):
        formation_env.QuadrotorParams(inertia="abc")
    with pytest.raises(TypeError, match="CostWeights.q_F"):
        formation_env.CostWeights(q_F="10")
    with pytest.raises(TypeError, match="CostWeights.q_R"):
        formation_env.CostWeights(q_R=(1.0, 2.0))
    with pytest.raises(ValueError, match="crash_penalty"):
        formation_env.CostWeights(crash_penalty=-1.0)


def test_a_long_episode_builds_no_reference_table_up_front():
    import tracemalloc

    tracemalloc.start()
    env = formation_env.parallel_env("paper-2", max_cycles=1e7)  # as the issue wrote it
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert peak < 20e6, f"{peak / 1e6:.0f} MB at construction"  # the full table would be 240 MB
    env.reset(seed=0)
    hover = {a: np.zeros(4, np.float32) for a in env.agents}
    for _ in range(3):
        env.step(hover)
    assert env.max_cycles == 10**7
    formation_env.parallel_env("paper-2", max_cycles=10**9)  # no MemoryError


def test_chunked_reference_table_matches_the_direct_computation():
    from formation_env.scenarios import ReferenceTable, make_scenario

    sc = make_scenario("paper-2")
    table = ReferenceTable(sc, 1000, chunk=50)
    direct = sc.reference_table(1000)
    for k in (0, 10, 29, 30, 31, 49, 200, 979):  # windows across chunk boundaries
        np.testing.assert_array_equal(table.window(k, 21), direct[k : k + 21])
    np.testing.assert_array_equal(table.at(999), direct[999])
    with pytest.raises(IndexError):
        table.window(990, 21)
    # and the env's leader preview, far into a long episode, is v_hat at t = delta (k + n)
    env = formation_env.parallel_env("paper-2", max_cycles=200_000)
    env.reset(seed=0)
    env._k = 150_000  # jump ahead without flying (the preview only depends on k)
    obs, *_ = env.step({a: np.zeros(4, np.float32) for a in env.agents})
    preview = env.observation_layout("leader").get(obs["leader"], "v_hat_preview").reshape(-1, 3)
    t = (150_001 + np.arange(1, 21)) * sc.delta
    np.testing.assert_allclose(preview, sc.v_hat(t), atol=1e-7)


# ---------------------------------------------------------------- reset


def _hover(positions):
    from formation_env.dynamics import hover_state

    return np.array([hover_state(p) for p in positions])


def test_reset_options_must_be_a_dict(env):
    before = snapshot(env)
    with pytest.raises(TypeError, match="reset options must be a dict.*str"):
        env.reset(options="abc")
    with pytest.raises(TypeError, match="reset options must be a dict"):
        env.reset(options=[("initial_states", None)])
    assert snapshot(env) == before


def test_failed_reset_leaves_the_generator_unseeded(env):
    before = snapshot(env)
    with pytest.raises(ValueError, match="shape"):
        env.reset(seed=123, options={"initial_states": np.zeros((2, 13))})
    assert snapshot(env) == before  # the generator was not re-seeded with 123
    with pytest.raises(TypeError):
        env.reset(seed=123, options="abc")
    assert snapshot(env) == before


@pytest.mark.parametrize("column, value, match", [
    (11, 1e200, r"omega\[1\] of 'follower_1' = 1e\+200 is outside the physical bound"),
    (0, 1e7, r"x\[0\] of 'follower_1' = 10000000.0 is outside"),
    (4, -2e4, r"v\[1\] of 'follower_1'"),
])
def test_initial_states_beyond_physical_bounds_are_rejected(env, column, value, match):
    states = _hover([(0, 0, 1), (0, 1, 1), (0, -1, 1)])
    states[1, column] = value
    before = snapshot(env)
    with pytest.raises(ValueError, match=match):
        env.reset(options={"initial_states": states})
    assert snapshot(env) == before
    with pytest.raises(ValueError, match="array of numbers"):
        env.reset(options={"initial_states": [["a"] * 13] * 3})


def test_observations_stay_finite_up_to_the_bounds():
    from formation_env.termination import STATE_BOUNDS

    env = formation_env.parallel_env("paper-2")
    states = _hover([(0, 0, 1), (0, 1, 1), (0, -1, 1)])
    states[1, 10:13] = 0.999 * STATE_BOUNDS[10:13]
    states[2, 0:3] = 0.999 * STATE_BOUNDS[0:3]
    obs, infos = env.reset(seed=0, options={"initial_states": states})
    for _ in range(3):
        assert all(np.isfinite(o).all() for o in obs.values())
        assert all(np.isfinite(v).all() for i in infos.values() for v in i.values() if isinstance(v, float))
        if not env.agents:
            break
        obs, rewards, _, _, infos = env.step({a: np.zeros(4, np.float32) for a in env.agents})
        assert all(np.isfinite(r) for r in rewards.values())


def test_state_positions_and_render_before_reset_raise():
    env = formation_env.parallel_env("paper-2", render_mode="rgb_array")
    for call in (env.state, env.render, env.true_states, env.positions):
        with pytest.raises(RuntimeError, match="before reset"):
            call()
    env.reset(seed=0)
    assert env.state().shape == env.state_space.shape and env.render().ndim == 3
    env.close()
