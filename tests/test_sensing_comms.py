"""Sensing (eqs. 5-7) and the one-way broadcast (eq. 8)."""

import numpy as np
import pytest

import formation_env
from formation_env import dynamics as dyn
from formation_env.communication import CommConfig, draw_deliveries, transmit_row
from formation_env.sensing import SensingNoise, measure, relative_geometry


def axis_quat(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.array([*(np.sin(angle / 2) * axis), np.cos(angle / 2)])


def two_quads(leader_q=(0, 0, 0, 1), follower_q=(0, 0, 0, 1), follower_pos=(1.0, 0.0, 0.0)):
    states = np.tile(dyn.hover_state(), (2, 1))
    states[0, dyn.QUAT] = leader_q
    states[1, dyn.POS] = follower_pos
    states[1, dyn.QUAT] = follower_q
    return states


def geometry(states):
    m = states.shape[0] - 1
    chi_LF, chi_FL, d = np.empty((m, 3)), np.empty((m, 3)), np.empty(m)
    relative_geometry(states, chi_LF, chi_FL, d)
    return chi_LF, chi_FL, d


def test_bearing_of_yawed_leader_is_in_its_body_frame():
    # leader yawed +90 deg: a follower at +x inertial appears at -y in the leader's body frame
    chi_LF, chi_FL, d = geometry(two_quads(leader_q=axis_quat([0, 0, 1], np.pi / 2)))
    np.testing.assert_allclose(chi_LF[0], [0, -1, 0], atol=1e-12)
    np.testing.assert_allclose(chi_FL[0], [-1, 0, 0], atol=1e-12)
    assert d[0] == pytest.approx(1.0)


def test_bearing_of_tilted_follower_and_reconstruction():
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        pos = rng.uniform(-1, 1, 3)
        states = two_quads(follower_q=q, follower_pos=pos)
        chi_LF, chi_FL, d = geometry(states)
        d_meas, beta = measure(chi_FL, d, np.array([True]), SensingNoise(), rng)
        rot_F = dyn.rotation_matrix(q)
        # chi = d beta (eq. 6) reconstructs the relative position; rotating back gives the inertial one
        np.testing.assert_allclose(rot_F @ (d_meas[0] * beta[0]), -pos, atol=1e-12)
        assert np.linalg.norm(beta[0]) == pytest.approx(1.0)


def test_out_of_range_gives_zeros_and_flag():
    env = formation_env.parallel_env("paper-2")
    states = np.tile(dyn.hover_state(), (3, 1))
    states[1, dyn.POS] = [0, 1.0, 0]
    states[2, dyn.POS] = [0, -2.0, 0]  # beyond r = 1.5
    obs, infos = env.reset(seed=0, options={"initial_states": states})
    fl = env.observation_layout("follower_2")
    assert fl.get(obs["follower_2"], "visible_L")[0] == 0
    assert np.all(fl.get(obs["follower_2"], "d_FL") == 0) and np.all(fl.get(obs["follower_2"], "beta_FL") == 0)
    ll = env.observation_layout("leader")
    assert ll.get(obs["leader"], "visible_F2")[0] == 0 and np.all(ll.get(obs["leader"], "beta_LF2") == 0)
    assert ll.get(obs["leader"], "visible_F1")[0] == 1
    assert infos["follower_2"]["connected"] is False and infos["leader"]["connected"] is False


def test_noise_is_seeded_and_keeps_unit_bearing():
    def run(seed):
        env = formation_env.parallel_env("paper-2", range_noise_std=0.01, bearing_noise_std=0.02)
        obs, _ = env.reset(seed=seed)
        return obs
    a, b, c = run(1), run(1), run(2)
    assert all(np.array_equal(a[k], b[k]) for k in a)
    assert not np.array_equal(a["follower_1"], c["follower_1"])
    env = formation_env.parallel_env("paper-2", bearing_noise_std=0.05)
    obs, _ = env.reset(seed=0)
    beta = env.observation_layout("follower_1").get(obs["follower_1"], "beta_FL")
    assert np.linalg.norm(beta) == pytest.approx(1.0, abs=1e-6)


class Channel:
    """One formation's channel through the functions the world's step uses (``draw_deliveries``, ``transmit_row``)."""

    def __init__(self, n_followers, config, message):
        self.config = config
        self.history = np.tile(message, (config.delay_steps + 1, 1))  # primed as FormationWorld.reset_formations
        self.head = np.zeros(1, dtype=np.int64)
        self.received = np.tile(message, (n_followers, 1))
        self.age = np.full(n_followers, float(config.delay_steps))

    def transmit(self, message, rng):
        got = draw_deliveries(self.config.loss_probability, len(self.received), rng)
        transmit_row(message, self.history, self.head, self.received, self.age, got, self.config.delay_steps)


def test_channel_delay_returns_message_from_k_steps_ago():
    ch = Channel(2, CommConfig(delay_steps=3), np.zeros(16))
    rng = np.random.default_rng(0)
    for k in range(1, 10):
        ch.transmit(np.full(16, float(k)), rng)
        assert np.all(ch.received == max(k - 3, 0)) and np.all(ch.age == 3)


def test_world_channel_delivers_the_leader_state_of_d_steps_ago():
    venv = formation_env.vector_env("paper-2", 2, seed=0, message_delay=3)
    venv.reset()
    world, leader = venv.world, []
    for _ in range(8):
        leader.append(world.states[:, 0].copy())
        climb = np.tile(np.array([0.2, 0.0, 0.0, 0.0], np.float32), (2, 1))
        _, _, terminated, truncated, _ = venv.step({"leader": climb, "followers": np.zeros((2, 2, 4), np.float32)})
        assert not (terminated | truncated).any()  # no autoreset
    leader.append(world.states[:, 0].copy())
    # broadcast at step k, held at step k + 3, by every follower (no loss)
    assert np.all(world.age == 3)
    np.testing.assert_array_equal(world.received[:, :, :13], np.repeat(leader[-4][:, None], 2, axis=1))
    assert not np.array_equal(leader[-4], leader[-1])


def test_channel_loss_ages_and_rate():
    ch = Channel(1000, CommConfig(loss_probability=0.3), np.zeros(16))
    rng = np.random.default_rng(0)
    ch.transmit(np.ones(16), rng)
    got = ch.age == 0
    # binomial(1000, 0.7): 5 sigma ~ 72
    assert abs(got.sum() - 700) < 72
    assert np.all(ch.received[got] == 1) and np.all(ch.received[~got] == 0) and np.all(ch.age[~got] == 1)
    ch = Channel(2, CommConfig(loss_probability=1.0), np.zeros(16))
    for _ in range(5):
        ch.transmit(np.ones(16), rng)
    assert np.all(ch.age == 5) and np.all(ch.received == 0) and np.all(np.isfinite(ch.received))


def test_dead_helpers_are_gone():
    """The channel, the message and the termination check have one path, the one the world's step takes."""
    from formation_env import communication, termination

    for module, name in ((communication, "BroadcastChannel"), (communication, "broadcast_message"),
                         (termination, "termination_reason")):
        assert not hasattr(module, name), name


def test_env_message_age_under_loss_and_delay():
    env = formation_env.parallel_env("paper-2", message_loss=1.0)
    obs, _ = env.reset(seed=0)
    lay = env.observation_layout("follower_1")
    hover = {a: np.zeros(4, np.float32) for a in env.agents}
    for k in range(1, 4):
        obs, *_ , infos = env.step(hover)
        assert lay.get(obs["follower_1"], "message_age")[0] == k and infos["follower_1"]["message_age"] == k
    env = formation_env.parallel_env("paper-2", message_delay=2)
    obs, _ = env.reset(seed=0)
    assert lay.get(obs["follower_1"], "message_age")[0] == 2
    with pytest.raises(ValueError, match="loss_probability"):
        formation_env.parallel_env("paper-2", message_loss=1.5)


def test_nothing_flows_from_followers_to_the_leader():
    env = formation_env.parallel_env("paper-5")
    obs, _ = env.reset(seed=3)
    base = env.true_states()
    changed = base.copy()
    changed[1:, dyn.VEL] += 0.3
    changed[1:, dyn.QUAT] = axis_quat([1, 1, 0], 0.4)
    changed[1:, dyn.OMEGA] = [0.5, -0.2, 0.1]
    obs_a, _ = env.reset(seed=3, options={"initial_states": base})
    obs_b, _ = env.reset(seed=3, options={"initial_states": changed})
    np.testing.assert_array_equal(obs_a["leader"], obs_b["leader"])
    hover = {a: np.zeros(4, np.float32) for a in env.agents}
    # and after a step the leader's own state (it does not depend on followers) and broadcast match too
    env.reset(seed=3, options={"initial_states": base})
    sa = env.step(hover)[0]
    env.reset(seed=3, options={"initial_states": changed})
    sb = env.step(hover)[0]
    lay = env.observation_layout("leader")
    for name in ("x", "v", "q", "omega", "v_hat_L", "v_hat_preview"):
        np.testing.assert_array_equal(lay.get(sa["leader"], name), lay.get(sb["leader"], name))
    fl = env.observation_layout("follower_1")
    np.testing.assert_array_equal(fl.get(sa["follower_1"], "w_x_L"), fl.get(sb["follower_1"], "w_x_L"))
