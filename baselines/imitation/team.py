"""A distilled team: a learned leader (the NMPC leader of eqs. 11-15 distilled by DAgger) and the followers it was
trained beside, in one run folder that the controller ``distilled-team:RUN`` flies.

Run folder of ``formation-env imitate --agent leader|team``::

    RUN/leader_policy.zip     the leader student (``baselines.ppo.policy`` format, metadata ``agent: "leader"``;
                              input ``LeaderFeatures`` of the leader's own observation)
    RUN/follower_policy.zip   the follower policy file the team flies (copied, when the followers are a policy file:
                              ``baselines.controllers.policy_file``)
    RUN/team.json             ``{"followers": SPEC}``: who flies the followers (``SPEC`` is a registry name, e.g.
                              ``nmpc``, when there is no follower file)

The leader sees only what the leader observes (its own state, the reference velocity v_hat_L and its preview, eq. 19,
the followers' range and bearing inside its radius, eqs. 5-7); the followers see only theirs, as every controller.
The registry (``baselines.controllers``) builds the team from these files; this module does not import it.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from baselines.ppo.policy import NumpyActor, PPOFollowerPolicy, policy_file_problem, read_meta
from baselines.training.features import LeaderFeatures

LEADER_POLICY = "leader_policy.zip"
FOLLOWER_POLICY = "follower_policy.zip"
TEAM_FILE = "team.json"
SHIPPED_TEAM = Path(__file__).resolve().parent / "shipped" / "team"


class LeaderStudentPolicy(PPOFollowerPolicy):
    """``policy(obs) -> action`` for the leader from a distilled actor over ``LeaderFeatures``: the follower policy's
    runtime (``last_stats["solve_time"]``; ``batch(obs (n, D))`` gives the same action per row, stateless) with the
    leader's features."""

    def __init__(self, actor: NumpyActor, features: LeaderFeatures) -> None:
        super().__init__(actor, features)


def write_team(out: Path, followers: str, source: Path | None) -> dict:
    """``RUN/team.json`` naming ``followers`` (a controller spec) and, if they are one policy file (``source``, from
    ``baselines.controllers.policy_file``), its copy ``RUN/follower_policy.zip``."""
    from baselines.files import write_atomic

    if source is not None:
        write_atomic(out / FOLLOWER_POLICY, source.read_bytes())
    team = {"followers": followers, "follower_policy": None if source is None else FOLLOWER_POLICY}
    write_atomic(out / TEAM_FILE, json.dumps(team, indent=1).encode())
    return team


def team_folder(path: str | Path | None) -> Path:
    """``None`` / ``"shipped"`` -> the shipped team; else a run folder holding ``leader_policy.zip``."""
    folder = SHIPPED_TEAM if path is None or str(path) == "shipped" else Path(path)
    if not (folder / LEADER_POLICY).is_file():
        raise FileNotFoundError(f"no {LEADER_POLICY} in {folder} (a run folder of `formation-env imitate --agent "
                                "team`)")
    if not (folder / TEAM_FILE).is_file():
        raise FileNotFoundError(f"no {TEAM_FILE} in {folder} (a run folder of `formation-env imitate --agent team`)")
    return folder


def load_leader(env: Any, path: str | Path) -> LeaderStudentPolicy:
    """The leader student of a policy file, checked against ``env``'s leader layout."""
    from stable_baselines3 import PPO

    problem = policy_file_problem(path)
    if problem is not None:
        raise ValueError(f"leader policy {path} is not a complete saved policy: {problem}")
    meta = read_meta(path)
    if meta.get("agent") != "leader":
        raise ValueError(f"{path} is not a leader policy (its metadata says agent={meta.get('agent', 'follower')!r})")
    try:
        model = PPO.load(path, device="cpu")
    except Exception as exc:  # noqa: BLE001 - whatever stops it loading (a corrupt policy.pth in a valid zip ...)
        raise ValueError(f"leader policy {path} does not load ({type(exc).__name__}: {exc})") from exc
    features = LeaderFeatures(getattr(env, "unwrapped", env).observation_layout("leader"))
    if model.observation_space.shape != (features.size,):
        raise ValueError(f"leader policy {path} expects observations of shape {model.observation_space.shape}, the "
                         f"env's leader features have shape {(features.size,)} (another scenario?)")
    return LeaderStudentPolicy(NumpyActor(model.policy), features)


def read_team(path: str | Path | None) -> tuple[Path, dict]:
    """The team folder of ``path`` (``team_folder``) and its ``team.json``."""
    folder = team_folder(path)
    try:
        team = json.loads((folder / TEAM_FILE).read_text())
    except (ValueError, UnicodeDecodeError) as exc:
        raise ValueError(f"{folder / TEAM_FILE} is not a team file ({type(exc).__name__}: {exc})") from exc
    if not isinstance(team, dict) or not isinstance(team.get("followers"), str):
        raise ValueError(f"{folder / TEAM_FILE} does not name the followers' controller: {team!r}")
    return folder, team
