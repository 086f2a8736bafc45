"""The batched world: today's seeded trajectories unchanged (golden fingerprints), B formations = B single envs."""

import hashlib

import numpy as np
import pytest

import formation_env
from formation_env.termination import TERMINATION_REASONS
from formation_env.world import PARALLEL_MIN_FORMATIONS, WORLD_ARRAYS, FormationWorld


def fingerprint(scenario, seed, n_steps, scale, **kw):
    """sha256 over every observation, reward, flag, info value and true state of a seeded random rollout."""
    env = formation_env.parallel_env(scenario, **kw)
    rng = np.random.default_rng(1000 + seed)
    h = hashlib.sha256()

    def eat(obs, rew=None, term=None, trunc=None, infos=None):
        for a in sorted(obs):
            h.update(a.encode())
            h.update(np.ascontiguousarray(obs[a]).tobytes())
        for d in (rew, term, trunc):
            if d is not None:
                for a in sorted(d):
                    h.update(np.float64(d[a]).tobytes())
        if infos is not None:
            for a in sorted(infos):
                for key in sorted(set(infos[a]) - {"slot_error"}):  # the keys that existed before the world
                    v = infos[a][key]
                    if key == "termination_reason":  # was a name before the codes: hash the name
                        h.update((v if isinstance(v, str) else TERMINATION_REASONS[int(v)]).encode())
                    else:
                        h.update(np.float64(v).tobytes())

    obs, infos = env.reset(seed=seed)
    eat(obs, infos=infos)
    resets = 0
    for _ in range(n_steps):
        if not env.agents:
            obs, infos = env.reset()
            resets += 1
            eat(obs, infos=infos)
            continue
        out = env.step({a: rng.uniform(-scale, scale, 4).astype(np.float32) for a in env.agents})
        eat(*out)
        h.update(env.true_states().tobytes())
    return h.hexdigest()[:16], resets


# Recorded on main before the batched world (commit 57129ec, one formation per env object).
GOLDEN = {
    "paper-2-small": (("paper-2", 0, 300, 0.05, {}), ("d77caafe4b966303", 6)),
    "paper-5-random": (("paper-5", 3, 300, 1.0, {}), ("953163978afef318", 54)),
    "paper-5-noise-loss-delay": (("paper-5", 7, 400, 0.15, dict(range_noise_std=0.01, bearing_noise_std=0.01,
                                  message_loss=0.3, message_delay=2, max_cycles=150)), ("98e9f144d015f0a9", 21)),
    "paper-2-disconnect-pos": (("paper-2", 5, 300, 0.3, dict(terminate_on_disconnect=True, include_position=True,
                                max_cycles=100)), ("d34e0510011dd1ff", 20)),
}


@pytest.mark.parametrize("case", sorted(GOLDEN))
def test_seeded_trajectories_bit_identical_to_before_the_world(case):
    (scenario, seed, n_steps, scale, kw), expected = GOLDEN[case]
    assert fingerprint(scenario, seed, n_steps, scale, **kw) == expected


@pytest.mark.parametrize("n_formations", [3, PARALLEL_MIN_FORMATIONS + 1])  # serial and parallel kernels
def test_world_formations_match_single_formation_worlds(n_formations):
    sc = formation_env.make_scenario("paper-5")
    cfg = formation_env.EnvConfig(range_noise_std=0.02, message_loss=0.2, message_delay=1)
    big = FormationWorld(sc, n_formations, cfg, 50)
    singles = [FormationWorld(sc, 1, cfg, 50) for _ in range(n_formations)]
    for b in range(n_formations):
        big.seed(b, 100 + b)
        singles[b].seed(0, 100 + b)
        singles[b].reset_formations([0])
    big.reset_formations(np.arange(n_formations))
    rng = np.random.default_rng(0)
    for _ in range(20):
        actions = rng.uniform(-0.05, 0.05, (n_formations, 6, 4))
        big.step(actions)
        for b, w in enumerate(singles):
            w.step(actions[b : b + 1])
            for name in ("states", "leader_obs", "follower_obs", "metrics", "visible", "reason", "received", "age"):
                assert getattr(w, name)[0].tobytes() == getattr(big, name)[b].tobytes(), (name, b)


def test_the_kernels_arrays_stay_views_of_the_arena_through_resets_and_steps():
    """The compiled step reads ARENA_FIELDS from one buffer: an attribute rebound to a new array would silently
    stop reaching the kernels (its writes lost), so every one must still be a view of the arena."""
    from formation_env.world import ARENA_FIELDS

    venv = formation_env.vector_env("paper-2", 3, seed=0, max_cycles=4, airframe_spread=0.1, wind_gust_std=0.02,
                                    motor_lag=0.05, thrust_loss=0.2, thrust_loss_time=0.1)
    venv.reset()
    for _ in range(6):  # through an autoreset
        venv.step({"leader": np.zeros((3, 4)), "followers": np.full((3, 2, 4), 0.1)})
    w = venv.world
    for name in ARENA_FIELDS:
        assert getattr(w, name).base is w._arena or np.shares_memory(getattr(w, name), w._arena), name
    w.states[1, 2, 2] += 0.5  # an in-place write reaches the kernel: follower 2 of formation 1 moves up 0.5 m
    before = w.metrics[1, 1, 2]
    venv.step({"leader": np.zeros((3, 4)), "followers": np.zeros((3, 2, 4))})
    assert w.metrics[1, 1, 2] > before + 0.3  # its formation error jumped


def test_a_step_builds_no_config_part_and_keeps_the_declared_output_shapes(monkeypatch):
    """The output arrays are allocated anew every step (copy=True) in the shapes computed once: a step that rebuilt
    ``EnvConfig.comm`` (a validated ``CommConfig``) per array cost most of the world's Python time at E = 1."""
    from formation_env.communication import CommConfig
    from formation_env.world import OUTPUT_ARRAYS

    venv = formation_env.vector_env("paper-2", 2, seed=0, max_cycles=3, message_delay=2)
    venv.reset()
    built = []
    monkeypatch.setattr(CommConfig, "__post_init__", lambda self: built.append(self))
    old = venv.world.leader_obs
    for _ in range(4):  # through an autoreset
        venv.step({"leader": np.zeros((2, 4)), "followers": np.zeros((2, 2, 4))})
    assert built == []
    w = venv.world
    history = next(a for a in WORLD_ARRAYS if a.name == "history")
    assert w.leader_obs is not old and w.history.shape == w.shape_of(history) == (2, 3, w.history.shape[2])
    for array in OUTPUT_ARRAYS:
        assert getattr(w, array.name).shape == w.shape_of(array) and getattr(w, array.name).dtype == array.dtype
