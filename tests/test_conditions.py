"""Robustness conditions as env options (issue 10 part 1): airframe mismatch, wind, motor lag, thrust loss, a follower
failure, the ground, random starts and random paths. Each: validated, seeded, does what it should, off = nominal."""

from __future__ import annotations

import numpy as np
import pytest

import formation_env
from formation_env import RandomStart
from formation_env.dynamics import QuadrotorParams, rotation_matrix
from formation_env.paths import RandomSmoothPath, TurnsPath

HOVER = {"leader": np.zeros(4), "follower_1": np.zeros(4), "follower_2": np.zeros(4)}
NOMINAL = QuadrotorParams()


def _fly(steps: int = 40, seed: int = 0, actions=None, **options):
    env = formation_env.parallel_env("paper-2", **options)
    env.reset(seed=seed)
    states = [env.true_states()]
    for _ in range(steps):
        if not env.agents:
            break
        env.step({a: (actions or HOVER)[a] for a in env.agents})
        states.append(env.true_states())
    return env, np.array(states)


@pytest.mark.parametrize("options, message", [
    ({"mass_scale": -1.0}, "mass_scale"),
    ({"mass_scale": "heavy"}, "mass_scale"),
    ({"airframe_spread": 0.7}, "airframe_spread"),
    ({"wind_force": (1.0, 2.0)}, "wind_force"),
    ({"wind_force": (0.0, float("nan"), 0.0)}, r"wind_force\[1\]"),
    ({"wind_gust_std": -0.1}, "wind_gust_std"),
    ({"wind_gust_tau": 0.0}, "wind_gust_tau"),
    ({"motor_lag": -0.01}, "motor_lag"),
    ({"thrust_loss": 1.0}, "thrust_loss"),
    ({"thrust_loss": 0.5, "thrust_loss_follower": 3}, "thrust_loss_follower = 3"),
    ({"failure_follower": 3}, "failure_follower = 3"),
    ({"failure_follower": 1.5}, "failure_follower"),
    ({"failure_time": -1.0}, "failure_time"),
    ({"ground": "yes"}, "ground"),
    ({"airframe_leader": 1}, "airframe_leader"),
    ({"random_start": "yes"}, "random_start"),
    ({"reference_path": "zigzag"}, "reference_path"),
])
def test_bad_condition_options_name_the_option(options, message):
    with pytest.raises((TypeError, ValueError), match=message):
        formation_env.parallel_env("paper-2", **options)


def test_bad_random_start_and_path_fields():
    with pytest.raises(ValueError, match="max_tilt_deg"):
        RandomStart(max_tilt_deg=70.0)
    with pytest.raises(ValueError, match="radius_fraction"):
        RandomStart(radius_fraction=0.0)
    with pytest.raises(ValueError, match="speed_fraction"):
        RandomSmoothPath(speed_fraction=1.5)
    with pytest.raises(ValueError, match="max_leg"):
        TurnsPath(min_leg=10.0, max_leg=5.0)


def test_defaults_are_the_nominal_env_bit_for_bit():
    """The options at their defaults, given explicitly, change no bit and draw nothing more from the generator."""
    base, states = _fly(seed=3)
    explicit, states_explicit = _fly(seed=3, mass_scale=1.0, airframe_spread=0.0, wind_force=(0.0, 0.0, 0.0),
                                     wind_gust_std=0.0, motor_lag=0.0, thrust_loss=0.0, failure_follower=0,
                                     ground=False, random_start=False, reference_path="scenario")
    assert np.array_equal(states, states_explicit)
    assert base._rng.bit_generator.state == explicit._rng.bit_generator.state
    assert not explicit._world._plant_on


def test_a_heavier_quad_needs_more_thrust_to_hover():
    _, nominal = _fly(steps=20)
    _, heavy = _fly(steps=20, mass_scale=1.2)
    assert np.allclose(nominal[-1, :, 2], nominal[0, :, 2], atol=1e-9)  # the hover action holds a nominal quad
    assert np.all(heavy[-1, :, 2] < heavy[0, :, 2] - 0.2)  # ... not one 20 % heavier: it sinks
    # thrust 1.2 m g (in the env's nominal action scale) holds it again
    thrust = formation_env.input_to_action(np.array([1.2 * NOMINAL.hover_thrust, 0, 0, 0]), NOMINAL)
    _, held = _fly(steps=20, actions=dict.fromkeys(HOVER, thrust), mass_scale=1.2)
    assert np.allclose(held[-1, :, 2], held[0, :, 2], atol=1e-6)


def test_airframe_spread_is_seeded_and_per_quad():
    env_a, a = _fly(steps=30, seed=5, airframe_spread=0.2)
    _, b = _fly(steps=30, seed=5, airframe_spread=0.2)
    _, c = _fly(steps=30, seed=6, airframe_spread=0.2)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    masses = env_a._world._param_rows[:, 0]
    assert len(set(masses.round(12))) == 3 and np.all(np.abs(masses / NOMINAL.mass - 1.0) <= 0.2)
    assert np.ptp(a[-1, :, 2]) > 1e-3  # different masses: the quads sink or climb apart under the same command


def test_airframe_leader_false_keeps_the_leader_nominal():
    env, states = _fly(steps=20, mass_scale=1.2, airframe_spread=0.1, airframe_leader=False)
    assert np.array_equal(env._world._param_rows[0], NOMINAL.packed())
    assert np.all(env._world._param_rows[1:, 0] != NOMINAL.mass)
    assert states[-1, 0, 2] == pytest.approx(1.0, abs=1e-9) and np.all(states[-1, 1:, 2] < 0.9)


def test_wind_moves_a_hovering_quad_downwind():
    _, calm = _fly(steps=40)
    _, windy = _fly(steps=40, wind_force=(0.05, 0.0, 0.0))
    drift = windy[-1, :, 0] - windy[0, :, 0]
    expected = 0.5 * 0.05 / NOMINAL.mass * (40 * 0.05) ** 2  # x = F t^2 / (2 m), level hover
    assert np.allclose(drift, expected, rtol=1e-6)
    assert np.allclose(calm[-1, :, 0], calm[0, :, 0])
    assert np.allclose(windy[-1, :, 1:3], calm[-1, :, 1:3])


def test_gusts_are_seeded_stationary_and_vary():
    env, a = _fly(steps=40, seed=1, wind_gust_std=0.02)
    _, b = _fly(steps=40, seed=1, wind_gust_std=0.02)
    _, c = _fly(steps=40, seed=2, wind_gust_std=0.02)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert np.all(np.linalg.norm(a[-1, :, 0:3] - a[0, :, 0:3], axis=1) > 1e-3)
    plant = env._world.plant  # the exact OU update keeps the stationary variance
    gusts = plant.draw_gusts(20000, np.random.default_rng(0))
    for _ in range(50):
        plant.step_gusts(gusts, plant.gust_decay(0.05), np.random.default_rng(_))
    assert gusts.std() == pytest.approx(0.02, rel=0.03)


def test_motor_lag_delays_the_thrust():
    up = formation_env.input_to_action(np.array([1.5 * NOMINAL.hover_thrust, 0, 0, 0]), NOMINAL)
    climb = dict.fromkeys(HOVER, up)
    _, direct = _fly(steps=1, actions=climb)
    _, lagged = _fly(steps=1, actions=climb, motor_lag=0.1)
    _, later = _fly(steps=30, actions=climb, motor_lag=0.1)
    _, direct_later = _fly(steps=30, actions=climb)
    v_direct, v_lagged = direct[-1, 0, 5], lagged[-1, 0, 5]
    assert 0.0 < v_lagged < 0.6 * v_direct  # 1 - exp(-0.5) = 39 % of the step after one period
    accel = lambda s: (s[-1, 0, 5] - s[-2, 0, 5]) / 0.05  # noqa: E731
    assert accel(later) == pytest.approx(accel(direct_later), rel=0.01)  # settled after 3 s = 30 tau


def test_thrust_loss_starts_at_its_time_on_its_follower():
    _, states = _fly(steps=40, thrust_loss=0.3, thrust_loss_follower=2, thrust_loss_time=1.0)
    z = states[:, :, 2]
    assert np.allclose(z[:21], 1.0, atol=1e-9)  # steps 0-19 start before t = 1 s
    assert z[-1, 2] < 0.9 and np.allclose(z[-1, :2], 1.0, atol=1e-9)


@pytest.mark.parametrize("episode", [0, 1])
def test_a_failed_follower_leaves_the_agents_and_the_team_goes_on(episode):
    """Also in a second episode on the same env: a reset brings the failed follower back, healthy."""
    env = formation_env.parallel_env("paper-2", failure_follower=1, failure_time=0.5, ground=True)
    env.reset(seed=0)
    for _ in range(30 * episode):  # the first episode past its failure
        env.step({a: np.zeros(4) for a in env.agents})
    env.reset(seed=0)
    assert env._world.active.all() and np.all(env._world._gain_rows == 1.0)
    for k in range(10):  # the steps from t = 0 .. 0.45 s
        obs, rewards, terms, truncs, infos = env.step({a: np.zeros(4) for a in env.agents})
        assert "follower_1" in env.agents, k
    obs, rewards, terms, truncs, infos = env.step({a: np.zeros(4) for a in env.agents})  # the step from t = 0.5 s
    assert terms == {"leader": False, "follower_1": True, "follower_2": False}
    assert infos["follower_1"]["termination_reason"].name == "failed" and rewards["follower_1"] == 0.0
    assert env.agents == ["leader", "follower_2"]
    with pytest.raises(ValueError, match="follower_1"):
        env.step({a: np.zeros(4) for a in ("leader", "follower_1", "follower_2")})
    layout = env.observation_layout("leader")
    for _ in range(60):  # it falls to the ground; the team is not terminated by it
        obs, rewards, terms, truncs, infos = env.step({a: np.zeros(4) for a in env.agents})
        assert set(obs) == {"leader", "follower_2"} and not any(terms.values())
    assert env.true_states()[1, 2] == 0.0 and np.allclose(env.true_states()[[0, 2], 2], 1.0)
    assert layout.get(obs["leader"], "visible_F1")[0] == 0.0  # the leader no longer sees it ...
    assert layout.get(obs["leader"], "visible_F2")[0] == 1.0
    assert infos["leader"]["connected"]  # ... and the rest of the team is connected


def test_a_failed_follower_is_not_a_disconnection():
    env = formation_env.parallel_env("paper-2", failure_follower=2, failure_time=0.1, terminate_on_disconnect=True)
    env.reset(seed=0)
    for _ in range(10):
        _, _, terms, _, infos = env.step({a: np.zeros(4) for a in env.agents})
    assert env.agents == ["leader", "follower_1"] and not any(terms.values())


def test_the_ground_ends_a_falling_team():
    env, states = _fly(steps=100, mass_scale=1.3, ground=True)
    assert not env.agents and states[-1, :, 2].min() <= 0.0 and len(states) < 100
    _, no_ground = _fly(steps=100, mass_scale=1.3)
    assert no_ground[-1, 0, 2] < -1.0  # without it the quad falls through z = 0


def test_random_starts_are_seeded_and_inside_their_bounds():
    start = RandomStart()
    for seed in range(20):
        env = formation_env.parallel_env("paper-5", random_start=True)
        env.reset(seed=seed)
        s = env.true_states()
        tilt = np.degrees(np.arccos(np.clip(rotation_matrix(s[:, 6:10])[:, 2, 2], -1, 1)))
        assert tilt.max() <= start.max_tilt_deg + 1e-9
        assert np.linalg.norm(s[:, 3:6], axis=1).max() <= start.max_speed + 1e-12
        assert np.linalg.norm(s[1:, 0:3] - s[0, 0:3], axis=1).max() <= 0.9 * env.scenario.sensing_radius
    a, b = formation_env.parallel_env("paper-5", random_start=True), formation_env.parallel_env("paper-5",
                                                                                                 random_start=True)
    a.reset(seed=4)
    b.reset(seed=4)
    assert np.array_equal(a.true_states(), b.true_states())
    yaws = []
    for seed in range(30):
        a.reset(seed=seed)
        q = a.true_states()[:, 6:10]
        yaws.append(np.degrees(np.arctan2(2 * (q[:, 3] * q[:, 2] + q[:, 0] * q[:, 1]),
                                          1 - 2 * (q[:, 1] ** 2 + q[:, 2] ** 2))))
    assert np.abs(np.concatenate(yaws)).max() > 150.0  # yaw spans up to 180 deg


@pytest.mark.parametrize("path", ["random", "turns"])
def test_reference_paths_are_seeded_bounded_and_seen_by_the_leader_only(path):
    env = formation_env.parallel_env("paper-2", reference_path=path)
    obs, _ = env.reset(seed=0)
    table = env._world._table[0].copy()
    speed = np.linalg.norm(table, axis=1)
    bound = {"random": 0.8, "turns": 0.6}[path] * NOMINAL.v_max
    assert speed.max() <= bound + 1e-12 and np.all(table[:, 2] == 0.0)
    assert np.abs(np.diff(table, axis=0)).max() < bound * 0.5 * 0.05 * 1.01  # smooth: |dv| <= a_max dt
    eq19 = formation_env.parallel_env("paper-2")._world._table[0][: len(table)]
    assert not np.allclose(table, eq19)
    layout = env.observation_layout("leader")
    preview = np.concatenate([layout.get(obs["leader"], "v_hat_L"), layout.get(obs["leader"], "v_hat_preview")])
    assert np.allclose(preview.reshape(-1, 3), table[: len(preview) // 3], atol=1e-6)
    env.reset(seed=1)
    assert not np.allclose(env._world._table[0], table)
    env.reset(seed=0)
    assert np.array_equal(env._world._table[0], table)


def test_vector_env_flies_like_parallel_env_under_conditions():
    options = dict(airframe_spread=0.1, wind_gust_std=0.01, wind_force=(0.01, 0.0, 0.0), motor_lag=0.03,
                   random_start=True, reference_path="random", thrust_loss=0.2, thrust_loss_time=0.5)
    venv = formation_env.vector_env("paper-2", 3, **options)
    venv.reset(seed=10)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-0.05, 0.05, (20, 3, 3, 4))
    for t in range(20):
        venv.step({"leader": actions[t, :, 0], "followers": actions[t, :, 1:]})
    for e in range(3):
        env = formation_env.parallel_env("paper-2", **options)
        env.reset(seed=10 + e)
        for t in range(20):
            env.step({a: actions[t, e, i] for i, a in enumerate(env.possible_agents)})
        assert np.array_equal(env.true_states(), venv.true_states()[e]), e


def test_vector_env_reports_the_failed_follower():
    venv = formation_env.vector_env("paper-2", 2, failure_follower=2, failure_time=0.1)
    venv.reset(seed=0)
    hover = {"leader": np.zeros((2, 4)), "followers": np.zeros((2, 2, 4))}
    for _ in range(2):  # the steps from t = 0 and 0.05 s
        _, rewards, _, _, infos = venv.step(hover)
        assert infos["active"].all() and not infos["failed"].any()
    _, rewards, terminated, _, infos = venv.step(hover)
    assert infos["failed"][:, 1].all() and not infos["active"][:, 1].any() and not terminated.any()
    assert np.all(rewards["followers"][:, 1] == 0.0) and np.all(rewards["followers"][:, 0] != 0.0)


def test_training_adapter_rejects_a_failure():
    pytest.importorskip("stable_baselines3")
    from baselines.ppo.vec_env import SharedFollowerVecEnv

    with pytest.raises(ValueError, match="failure_follower"):
        SharedFollowerVecEnv("paper-2", n_envs=1, env_options={"failure_follower": 1})


def test_random_start_from_a_dict_of_fields():
    env = formation_env.parallel_env("paper-2", random_start={"max_yaw_deg": 10.0, "max_speed": 0.0})
    assert env.config.random_start == RandomStart(max_yaw_deg=10.0, max_speed=0.0)
    with pytest.raises(TypeError, match="max_yaw"):
        formation_env.parallel_env("paper-2", random_start={"max_yaw": 10.0})


def test_robust_training_recipe_is_a_valid_config_and_round_trips():
    pytest.importorskip("stable_baselines3")
    from dataclasses import asdict

    from baselines.ppo.train import RECIPES, TrainConfig

    cfg = TrainConfig(**RECIPES["robust"])
    assert cfg.env_options["random_start"] and cfg.alive_bonus == 2.0
    assert TrainConfig.from_dict(asdict(cfg)) == cfg  # config.json of a run resumes with the same conditions
    with pytest.raises(ValueError, match="unknown option"):
        TrainConfig(env_options={"wind": 1.0})
    with pytest.raises(ValueError, match="failure_follower"):
        TrainConfig(env_options={"failure_follower": 1})
