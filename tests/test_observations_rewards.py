"""Observation fields, the reward formula against a hand computation, per-agent parameters, the sensing-noise
statistics, the position claim, the inertial slot error, and the helpers for initial states and scenarios."""

import numpy as np
import pytest

import formation_env
from formation_env import dynamics as dyn
from formation_env.rewards import CostWeights


def yaw_quat(deg):
    a = np.radians(deg) / 2
    return np.array([0.0, 0.0, np.sin(a), np.cos(a)])


def axis_quat(axis, deg):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    a = np.radians(deg) / 2
    return np.array([*(np.sin(a) * axis), np.cos(a)])


def _hover(positions):
    return np.array([dyn.hover_state(p) for p in positions])


# ---------------------------------------------------------------- reward = - stage cost, by hand


def hand_stage_costs(env, states, u, v_hat):
    """Eqs. 9, 12, 17 and the penalties, written out with numpy (module docstring of formation_env.rewards)."""
    w = env.config.cost_weights
    q_F, q_V, q_R = np.array(w.q_F), np.array(w.q_V), np.array(w.q_R)
    chi_hat = env.scenario.chi_hat_FL_array
    r = env.scenario.sensing_radius
    x_L, R_L = states[0, 0:3], dyn.rotation_matrix(states[0, 6:10])
    costs = []
    e_LF_sum = np.zeros(3)
    lost = 0
    for i in range(len(states)):
        p = env.agent_params(env.possible_agents[i])
        R = dyn.rotation_matrix(states[i, 6:10])
        v = states[i, 3:6]
        e_u = (u[i] - [p.hover_thrust, 0, 0, 0]) / [p.hover_thrust, p.hover_thrust * p.arm_length / 4,
                                                     p.hover_thrust * p.arm_length / 4, p.tau_z_max]
        e_R = 0.5 * np.trace(np.eye(3) - R)
        c = e_u @ (q_R * e_u) + w.q_A * e_R**2
        if i == 0:
            e_v = v_hat - v
        else:
            e_v = R.T @ (v_hat - v)  # body frame, eq. 9b
            chi_FL = R.T @ (x_L - states[i, 0:3])
            e = chi_hat[i - 1] - chi_FL
            c += e @ (q_F * e)
            if np.linalg.norm(states[i, 0:3] - x_L) <= r:
                e_LF_sum += -chi_hat[i - 1] - R_L.T @ (states[i, 0:3] - x_L)  # eq. 9a, chi_hat_LF = -chi_hat_FL
            else:
                c += w.disconnect_penalty
                lost += 1
        c += e_v @ (q_V * e_v)
        speed = np.linalg.norm(v)
        c += w.speed_penalty * max(0.0, speed - p.v_max) / p.v_max
        costs.append(c)
    costs[0] += e_LF_sum @ (q_F * e_LF_sum) + w.disconnect_penalty * lost
    return np.array(costs)


@pytest.mark.parametrize("weights", [
    CostWeights(),
    # non-isotropic: R and R^T in the follower's velocity error (eq. 9b) give different costs only with these
    CostWeights(q_F=(10.0, 3.0, 1.0), q_V=(30.0, 1.0, 5.0), q_R=(0.1, 1.0, 2.0, 0.5)),
], ids=["default", "non_isotropic"])
def test_reward_is_minus_the_hand_computed_stage_cost(weights):
    sc = formation_env.custom_scenario("three", [(0, -1, 0), (0, 1, 0), (0.8, 0, 0)])
    env = formation_env.parallel_env(sc, cost_weights=weights)
    states = _hover([(0, 0, 1), (0.1, 1.05, 0.98), (0.0, -1.0, 1.0), (-2.0, 0.1, 1.0)])  # follower_3 beyond r
    states[0, 6:10] = yaw_quat(5)
    states[1, 6:10] = axis_quat([0.2, -0.1, 1.0], 12)
    states[1, 3:6] = [0.02, -0.01, 0.005]
    states[2, 3:6] = [0.15, 0.0, 0.0]  # above v_max = 0.1
    env.reset(seed=0, options={"initial_states": states})
    rng = np.random.default_rng(0)
    actions = {a: rng.uniform(-0.3, 0.3, 4).astype(np.float32) for a in env.agents}
    _, rewards, _, _, infos = env.step(actions)
    u = np.array([env.action_to_input(a, actions[a]) for a in env.possible_agents])
    v_hat = env.scenario.v_hat(np.array([env.time]))[0]
    expected = -hand_stage_costs(env, env.true_states(), u, v_hat)
    got = np.array([rewards[a] for a in env.possible_agents])
    np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-12)
    assert got[3] < -10 and got[0] < -10  # the disconnect penalty, charged to follower_3 and to the leader
    assert infos["follower_2"]["speed_violation"] > 0.04


def test_reward_in_perfect_formation_is_minus_the_input_cost_only():
    env = formation_env.parallel_env("paper-2")
    states = _hover([(0, 0, 1), (0, 1, 1), (0, -1, 1)])
    states[:, 3:6] = [0.05, 0.0, 0.0]  # v_hat(0) of eq. 19
    env.reset(seed=0, options={"initial_states": states})
    _, rewards, _, _, infos = env.step({a: np.zeros(4, np.float32) for a in env.agents})
    # after one hover step the only errors are the velocity error (v_hat moved on by delta, gravity-free hover)
    v_hat = env.scenario.v_hat(np.array([env.time]))[0]
    expected = -hand_stage_costs(env, env.true_states(), np.array([env.action_to_input(a, np.zeros(4))
                                                                    for a in env.possible_agents]), v_hat)
    np.testing.assert_allclose([rewards[a] for a in env.possible_agents], expected, rtol=1e-10, atol=1e-15)
    assert all(infos[a]["formation_error"] < 1e-9 for a in env.possible_agents)
    assert all(r > -1e-4 for r in rewards.values())


# ---------------------------------------------------------------- observation fields


def test_include_position_adds_the_own_true_position():
    plain = formation_env.parallel_env("paper-2")
    with_x = formation_env.parallel_env("paper-2", include_position=True)
    assert "x" not in plain.observation_layout("follower_1").names
    lay = with_x.observation_layout("follower_1")
    assert lay.names[0] == "x" and lay.size == plain.observation_layout("follower_1").size + 3
    obs_p, _ = plain.reset(seed=4)
    obs_x, _ = with_x.reset(seed=4)
    for i, f in enumerate(plain.possible_agents[1:], start=1):
        np.testing.assert_array_equal(lay.get(obs_x[f], "x"), with_x.true_states()[i, 0:3].astype(np.float32))
        np.testing.assert_array_equal(obs_x[f][3:], obs_p[f])  # the rest is the same observation


def test_leader_reference_and_preview_are_aligned_with_time():
    env = formation_env.parallel_env("paper-2")
    lay = env.observation_layout("leader")
    obs, _ = env.reset(seed=0)
    n = env.scenario.horizon
    for k in range(4):
        t_k = env.time
        assert t_k == pytest.approx(k * env.scenario.delta)
        np.testing.assert_array_equal(lay.get(obs["leader"], "v_hat_L"),
                                      env.scenario.v_hat(np.array([t_k]))[0].astype(np.float32))
        preview = lay.get(obs["leader"], "v_hat_preview").reshape(n, 3)  # row-major (N, 3): k+1 .. k+N
        expected = env.scenario.v_hat(t_k + env.scenario.delta * np.arange(1, n + 1)).astype(np.float32)
        np.testing.assert_array_equal(preview, expected)
        assert not np.array_equal(preview[0], preview[-1])  # the sinusoid moves over the horizon
        obs, *_ = env.step({a: np.zeros(4, np.float32) for a in env.agents})


def test_followers_reconstruct_their_position_from_the_broadcast_unless_it_is_left_out():
    env = formation_env.parallel_env("paper-5")
    lay = env.observation_layout("follower_1")
    obs, _ = env.reset(seed=2)
    for _ in range(3):
        obs, *_ = env.step({a: np.full(4, 0.02, np.float32) for a in env.agents})
    states = env.true_states()
    for i, f in enumerate(env.possible_agents[1:], start=1):
        o = obs[f].astype(np.float64)
        R = dyn.rotation_matrix(lay.get(o, "q"))
        x_F = lay.get(o, "w_x_L") - R @ (lay.get(o, "d_FL") * lay.get(o, "beta_FL"))  # README's statement
        assert np.linalg.norm(x_F - states[i, 0:3]) < 1e-6
    hidden = formation_env.parallel_env("paper-5", broadcast_position=False)
    hl = hidden.observation_layout("follower_1")
    assert "w_x_L" not in hl.names and hl.size == lay.size - 3
    obs_h, _ = hidden.reset(seed=2)
    obs_d, _ = env.reset(seed=2)
    for f in env.possible_agents[1:]:
        for name in hl.names:
            np.testing.assert_array_equal(hl.get(obs_h[f], name), lay.get(obs_d[f], name))
    assert hidden.observation_space("follower_1").shape == (hl.size,)


def test_slot_error_is_inertial_where_formation_error_is_in_the_body_frame():
    env = formation_env.parallel_env("paper-2")
    psi = 20.0
    R = dyn.rotation_matrix(yaw_quat(psi))
    chi_hat = env.scenario.chi_hat_FL_array
    x_L = np.array([0.0, 0.0, 1.0])
    states = _hover([x_L, x_L - R @ chi_hat[0], x_L - chi_hat[1]])
    states[1, 6:10] = yaw_quat(psi)  # follower_1 yawed by psi, on its slot rotated by psi about the leader
    _, infos = env.reset(seed=0, options={"initial_states": states})
    assert infos["follower_1"]["formation_error"] < 1e-9  # eq. 9b sees nothing wrong
    assert infos["follower_1"]["slot_error"] == pytest.approx(np.linalg.norm(R @ chi_hat[0] - chi_hat[0]))
    assert infos["follower_2"]["slot_error"] < 1e-12 and infos["follower_2"]["formation_error"] < 1e-12
    assert infos["leader"]["slot_error"] == pytest.approx(np.sqrt(infos["follower_1"]["slot_error"] ** 2 / 2))
    assert set(formation_env.PRIVILEGED_INFOS) <= set(infos["leader"])


# ---------------------------------------------------------------- per-agent parameters


def test_per_agent_quadrotor_params():
    light, heavy = formation_env.QuadrotorParams(mass=0.5), formation_env.QuadrotorParams(mass=1.2, v_max=0.2)
    sc = formation_env.custom_scenario("mixed", [(0, -1, 0), (0, 1, 0)],
                                       params=(formation_env.QuadrotorParams(), light, heavy))
    env = formation_env.parallel_env(sc)
    assert env.agent_params("follower_1").mass == 0.5 and env.agent_params("follower_2").mass == 1.2
    np.testing.assert_allclose(env.action_to_input("follower_2", np.zeros(4))[0], 1.2 * heavy.gravity)
    np.testing.assert_allclose(env.action_to_input("follower_1", np.ones(4))[0], 4 * 9.81 * 0.5)
    start = _hover([(0, 0, 1), (0, 1, 1), (0, -1, 1)])
    env.reset(seed=0, options={"initial_states": start})
    for _ in range(20):  # 0 = each quad's own hover thrust: every one stays put
        *_, infos = env.step({a: np.zeros(4, np.float32) for a in env.agents})
    np.testing.assert_allclose(env.true_states()[:, 0:6], start[:, 0:6], atol=1e-9)
    start[:, 3] = 0.15  # 0.15 m/s: over the default v_max 0.1, under follower_2's 0.2
    env.reset(seed=0, options={"initial_states": start})
    *_, infos = env.step({a: np.zeros(4, np.float32) for a in env.agents})
    assert infos["follower_1"]["speed_violation"] > 0.04 and infos["follower_2"]["speed_violation"] == 0.0


# ---------------------------------------------------------------- sensing noise statistics


def test_sensing_noise_statistics():
    sigma_d, sigma_b = 0.03, 0.02
    env = formation_env.parallel_env("paper-5", range_noise_std=sigma_d, bearing_noise_std=sigma_b)
    fl, ll = env.observation_layout("follower_1"), env.observation_layout("leader")
    range_err, angle, leader_range_err = [], [], []
    obs, _ = env.reset(seed=0)
    for _ in range(400):
        states = env.true_states()
        for i, f in enumerate(env.possible_agents[1:], start=1):
            rel = states[0, 0:3] - states[i, 0:3]
            d = np.linalg.norm(rel)
            beta_true = dyn.rotation_matrix(states[i, 6:10]).T @ rel / d
            beta = fl.get(obs[f], "beta_FL").astype(np.float64)
            range_err.append(fl.get(obs[f], "d_FL")[0] - d)
            leader_range_err.append(ll.get(obs["leader"], f"d_LF{i}")[0] - d)
            angle.append(np.arccos(np.clip(beta @ beta_true / np.linalg.norm(beta), -1, 1)))
            assert np.linalg.norm(beta) == pytest.approx(1.0, abs=1e-6)
        obs, *_ = env.step({a: np.zeros(4, np.float32) for a in env.agents})
    range_err, leader_range_err, angle = map(np.asarray, (range_err, leader_range_err, angle))
    n = len(range_err)  # 2000 samples
    assert abs(range_err.mean()) < 5 * sigma_d / np.sqrt(n)  # unbiased
    assert range_err.std() == pytest.approx(sigma_d, rel=0.08)  # 5 sigma of the sample std is ~8 %
    assert leader_range_err.std() == pytest.approx(sigma_d, rel=0.08)
    assert abs(np.corrcoef(range_err, leader_range_err)[0, 1]) < 5 / np.sqrt(n)  # independent draws
    # isotropic perturbation of a unit vector: two perpendicular components -> RMS angle = sigma sqrt(2)
    assert np.sqrt(np.mean(angle**2)) == pytest.approx(sigma_b * np.sqrt(2), rel=0.08)


# ---------------------------------------------------------------- helpers for a new user


def test_hover_states_helper_and_constant_reference_velocity():
    states = formation_env.hover_states([(0, 0, 1), (0, 1, 1), (0, -1, 1)], yaw_deg=[0, 90, -30])
    assert states.shape == (3, 13)
    np.testing.assert_allclose(dyn.rotation_matrix(states[1, 6:10]) @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    assert np.all(states[:, 3:6] == 0) and np.all(states[:, 10:13] == 0)
    env = formation_env.parallel_env("paper-2")
    env.reset(seed=0, options={"initial_states": states})
    np.testing.assert_array_equal(env.true_states(), states)
    with pytest.raises(ValueError, match="positions must be"):
        formation_env.hover_states([(0, 0)])
    sc = formation_env.custom_scenario("const", [(0, -1, 0), (0, 1, 0)], v_hat=(0.04, 0.0, 0.0))
    assert isinstance(sc.v_hat, formation_env.ConstantVelocity)
    env = formation_env.parallel_env(sc)
    obs, _ = env.reset(seed=0)
    preview = env.observation_layout("leader").get(obs["leader"], "v_hat_preview").reshape(-1, 3)
    np.testing.assert_array_equal(preview, np.tile(np.float32([0.04, 0, 0]), (sc.horizon, 1)))
    with pytest.raises(ValueError, match="ConstantVelocity"):
        formation_env.custom_scenario("bad", [(0, 1, 0)], v_hat=(0.04, 0.0))


def test_displaced_start_options():
    start = formation_env.DisplacedStart(leader_position=(1.0, 2.0, 3.0), max_displacement=0.0)
    sc = formation_env.custom_scenario("still", [(0, -1, 0), (0, 1, 0)], initial_conditions=start)
    env = formation_env.parallel_env(sc)
    env.reset(seed=0)
    np.testing.assert_allclose(env.positions(), [[1, 2, 3], [1, 3, 3], [1, 1, 3]])
    assert CostWeights().crash_penalty == 1000.0
