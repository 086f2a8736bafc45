"""Figures of section 5 (figs. 2-6) from recorded trajectories. Needs matplotlib (the ``render`` extra)."""

from __future__ import annotations

from pathlib import Path

from baselines.rollout import FORMATION_THRESHOLD, Trajectory


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _labels(traj: Trajectory) -> list[str]:
    return ["L"] + [f"F{i}" for i in range(1, len(traj.agents))]


def plot_xy(traj: Trajectory, path: str | Path, title: str = "") -> Path:
    """Formation trajectory in the inertial XY plane (figs. 2 and 5), with start and final formation marked."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.5))
    labels = _labels(traj)
    for j, label in enumerate(labels):
        xy = traj.positions[:, j, :2]
        line, = ax.plot(xy[:, 0], xy[:, 1], lw=1.5 if j == 0 else 1.0, label=label)
        ax.plot(*xy[0], "o", color=line.get_color(), ms=4)
        ax.plot(*xy[-1], "s", color=line.get_color(), ms=5)
    final = traj.positions[-1]
    for j in range(1, len(labels)):
        ax.plot([final[0, 0], final[j, 0]], [final[0, 1], final[j, 1]], "k:", lw=0.6)
    ax.plot(traj.slots[-1, :, 0], traj.slots[-1, :, 1], "kx", ms=6, label="slots (final)")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=4, loc="best")
    ax.set_title(title or "Formation trajectory (XY)")
    return _save(fig, path)


def plot_follower_errors(traj: Trajectory, path: str | Path, title: str = "") -> Path:
    """Bearing error ||beta_hat - beta|| and formation error ||chi_hat - chi|| of every follower (fig. 3)."""
    plt = _pyplot()
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    for i, label in enumerate(_labels(traj)[1:]):
        ax1.plot(traj.t, traj.bearing_error[:, i], label=label)
        ax2.plot(traj.t, traj.formation_error[:, i], label=label)
    ax2.axhline(FORMATION_THRESHOLD, color="k", ls="--", lw=0.8, label=f"{FORMATION_THRESHOLD} m")
    ax1.set_ylabel("bearing error [-]")
    ax2.set_ylabel("formation error [m]")
    ax2.set_xlabel("t [s]")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=3)
    ax1.set_title(title or "Followers: bearing and formation error")
    return _save(fig, path)


def plot_velocity_errors(traj: Trajectory, path: str | Path, title: str = "", v_max: float = 0.1) -> Path:
    """Velocity error ||e_v|| of every agent and speeds against v_max (fig. 4)."""
    plt = _pyplot()
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    for j, label in enumerate(_labels(traj)):
        ax1.plot(traj.t, traj.velocity_error[:, j], label=label)
        ax2.plot(traj.t, traj.speed[:, j], label=label)
    ax2.axhline(v_max, color="k", ls="--", lw=0.8, label="v_max (eq. 3)")
    ax1.set_ylabel("velocity error [m/s]")
    ax2.set_ylabel("speed [m/s]")
    ax2.set_xlabel("t [s]")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=4)
    ax1.set_title(title or "Velocity error")
    return _save(fig, path)


def plot_leader_errors(traj: Trajectory, path: str | Path, title: str = "") -> Path:
    """The leader's bearing-error norm ||e_LF|| (eq. 9a) and its velocity error ||v_hat - v_L|| (fig. 6)."""
    plt = _pyplot()
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    ax1.plot(traj.t, traj.leader_error, color="C0")
    ax1.set_ylabel("||e_LF|| [m] (eq. 9a)")
    ax2.plot(traj.t, traj.velocity_error[:, 0], color="C1")
    ax2.set_ylabel("||e_vL|| [m/s]")
    ax2.set_xlabel("t [s]")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
    ax1.set_title(title or "Leader: bearing-error norm and velocity error")
    return _save(fig, path)


def _save(fig, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path

