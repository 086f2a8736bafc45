"""Closed-loop episodes of many formations at once: one ``vector_env``, one batched policy call per agent and step.

``run_batched(scenario, policies, seeds, ...)`` flies episode e of ``seeds`` in formation e of one
``formation_env.vector_env`` and returns one ``baselines.rollout.Trajectory`` per seed, **bit for bit the
trajectory ``run_episode`` records** for ``parallel_env(...)`` reset with that seed (``vector_env``'s formation e
flies like ``parallel_env`` seeded alike, and a batched policy gives every row the action its single call gives:
``tests/test_batched_eval.py``). Every policy must be batchable (``Controller.batchable`` in the registry: stateless,
with ``policy.batch(obs (E, n)) -> actions (E, 4)``).

A formation whose episode ended is autoreset by ``vector_env``; its later rows are not recorded, and its followers
get the hover action until every formation has ended. A follower that failed (env option ``failure_follower``) gets no
recorded action and no compute time from its failure on, as in ``run_episode``. Compute times: each batched call's
wall and CPU time divided by E (the cost per formation).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

import formation_env
from baselines.rollout import Trajectory
from formation_env.dynamics import rotation_matrix
from formation_env.termination import termination_name


def _batch_of(policy: Any, agent: str) -> Callable[[np.ndarray], np.ndarray]:
    batch = getattr(policy, "batch", None)
    if not callable(batch):
        raise TypeError(f"the policy of {agent} has no batch(obs) method: it cannot fly in a batched evaluation")
    return batch


class _Recorder:
    """Per-step arrays of E formations, cut into one ``Trajectory`` per formation at its episode's end."""

    def __init__(self, venv: Any, agents: list[str]) -> None:
        scenario = venv.scenario
        self.agents = agents
        self.delta = scenario.delta
        self.chi_hat = scenario.chi_hat_FL_array
        self.beta_hat = self.chi_hat / np.linalg.norm(self.chi_hat, axis=1, keepdims=True)
        self.beta = venv.observation_layout("followers").slices["beta_FL"]
        self.rows: dict[str, list[np.ndarray]] = {k: [] for k in (
            "pos", "form", "bear", "lead", "vel", "speed", "conn", "active", "rew", "ct", "cpu", "act")}

    def record(self, obs: dict, infos: dict, states: np.ndarray) -> None:
        """The state after a reset or a step (final rows already swapped in for the formations that ended)."""
        active = np.asarray(infos["active"], dtype=bool)
        nan = np.where(active, 1.0, np.nan)
        positions = states[:, :, 0:3]
        connected = np.asarray(infos["connected"], dtype=bool) & active
        leader_error = np.empty(len(states))
        for e in range(len(states)):  # the expressions of run_episode, formation by formation (bit for bit)
            chi_LF = (positions[e, 1:] - positions[e, 0]) @ rotation_matrix(states[e, 0, 6:10])  # R_L^T (x_F - x_L)
            leader_error[e] = np.linalg.norm(np.sum((-self.chi_hat - chi_LF)[connected[e]], axis=0))  # eq. 9a
        beta = obs["followers"][:, :, self.beta].astype(np.float64)
        beta = np.where(active[:, :, None], beta, np.nan)
        r = self.rows
        r["pos"].append(positions.copy())
        r["form"].append(infos["formation_error"] * nan)
        r["bear"].append(np.linalg.norm(self.beta_hat[None] - beta, axis=2))
        r["lead"].append(leader_error)
        r["vel"].append(np.concatenate([infos["leader_velocity_error"][:, None], infos["velocity_error"] * nan], 1))
        r["speed"].append(np.concatenate([infos["leader_speed"][:, None], infos["speed"] * nan], axis=1))
        r["conn"].append(connected)
        r["active"].append(active)

    def trajectory(self, e: int, steps: int, reason: int) -> Trajectory:
        """Formation e's episode of ``steps`` steps."""
        r = self.rows

        def cut(key: str, n: int) -> np.ndarray:
            return np.stack([row[e] for row in r[key][:n]])

        n_agents = len(self.agents)
        positions = cut("pos", steps + 1)
        return Trajectory(
            agents=list(self.agents),
            t=np.arange(steps + 1) * self.delta,
            positions=positions,
            slots=positions[:, :1] - self.chi_hat[None],
            formation_error=cut("form", steps + 1),
            bearing_error=cut("bear", steps + 1),
            leader_error=cut("lead", steps + 1),
            velocity_error=cut("vel", steps + 1),
            speed=cut("speed", steps + 1),
            connected=cut("conn", steps + 1).astype(bool),
            rewards=cut("rew", steps).reshape(-1, n_agents),
            compute_time=cut("ct", steps).reshape(-1, n_agents),
            actions=cut("act", steps).astype(np.float32).reshape(-1, n_agents, 4),
            termination_reason=termination_name(int(reason)),
            stats={a: [] for a in self.agents},
            active=cut("active", steps + 1).astype(bool),
            cpu_time=cut("cpu", steps).reshape(-1, n_agents),
        )


def run_batched(scenario: Any, policies: Mapping[str, Any], seeds: Sequence[int], max_cycles: int | None = None,
                env_options: dict | None = None, progress: Callable[[int], None] | None = None) -> list[Trajectory]:
    """Fly ``policies`` (one per agent, each with ``batch``) in one ``vector_env`` of ``len(seeds)`` formations,
    formation e reset with ``seeds[e]``; one ``Trajectory`` per seed, in order (module docstring).

    ``progress`` is called with the number of formations still flying after every step (a tqdm bar's ``update``
    then counts formation-steps, as ``run_episode``'s counts steps)."""
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("run_batched needs at least one seed")
    venv = formation_env.vector_env(scenario, len(seeds), max_cycles=max_cycles, **(env_options or {}))
    try:
        return _fly(venv, policies, seeds, progress)
    finally:
        venv.close()


def _fly(venv: Any, policies: Mapping[str, Any], seeds: list[int], progress: Callable[[int], None] | None
         ) -> list[Trajectory]:
    e_count, m = venv.num_envs, venv.n_followers
    agents = ["leader", *(f"follower_{j}" for j in range(1, m + 1))]
    batches = [_batch_of(policies[a], a) for a in agents]
    for policy in policies.values():
        if hasattr(policy, "reset"):
            policy.reset()
    rec = _Recorder(venv, agents)
    obs, infos = venv.reset(seed=seeds)
    rec.record(obs, infos, venv.true_states())
    flying = np.ones(e_count, dtype=bool)
    steps = np.zeros(e_count, dtype=np.int64)
    reasons = np.zeros(e_count, dtype=np.int64)
    actions = np.zeros((e_count, m + 1, 4), dtype=np.float32)
    while flying.any():
        active = np.concatenate([np.ones((e_count, 1), bool), np.asarray(infos["active"], dtype=bool)], axis=1)
        calls = active & flying[:, None]
        wall, cpu = np.full((e_count, m + 1), np.nan), np.full((e_count, m + 1), np.nan)
        for j, batch in enumerate(batches):
            agent_obs = obs["leader"] if j == 0 else obs["followers"][:, j - 1]
            start, start_cpu = time.perf_counter(), time.process_time()
            actions[:, j] = batch(agent_obs)
            elapsed, elapsed_cpu = time.perf_counter() - start, time.process_time() - start_cpu
            wall[calls[:, j], j], cpu[calls[:, j], j] = elapsed / e_count, elapsed_cpu / e_count
        actions[~calls] = 0.0  # a failed follower and a finished formation: hover (run_episode sends nothing)
        obs, rewards, terminated, truncated, infos = venv.step({"leader": actions[:, 0], "followers": actions[:, 1:]})
        reward = np.concatenate([rewards["leader"][:, None], rewards["followers"]], axis=1)
        done = (terminated | truncated) & flying
        shown_obs, shown_infos, states = obs, infos, venv.true_states()
        if done.any():  # the ended formations' last rows, from before their autoreset
            final_obs, final_info = infos["final_obs"], infos["final_info"]
            shown_obs = {k: np.where(_rows(done, v), final_obs[k], v) for k, v in obs.items()}
            shown_infos = {k: np.where(_rows(done, v), final_info[k], v) for k, v in infos.items()
                           if k in final_info}
            states = np.where(done[:, None, None], venv.final_true_states, states)
            reasons[done] = np.asarray(final_info["termination_reason"])[done]
        rec.rows["rew"].append(reward)
        rec.rows["ct"].append(wall)
        rec.rows["cpu"].append(cpu)
        rec.rows["act"].append(actions.copy())
        rec.record(shown_obs, shown_infos, states)
        steps[flying] += 1
        if progress is not None:
            progress(int(flying.sum()))
        flying &= ~done
    return [rec.trajectory(e, int(steps[e]), int(reasons[e])) for e in range(e_count)]


def _rows(mask: np.ndarray, like: np.ndarray) -> np.ndarray:
    """``mask`` (E,) shaped to broadcast against ``like`` (E, ...)."""
    return mask.reshape((-1,) + (1,) * (np.ndim(like) - 1))
