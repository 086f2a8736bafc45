"""Click commands ``demos`` and ``imitate`` (registered lazily on the ``formation-env`` group by ``baselines.cli``).

``formation-env demos --controller nmpc --scenario paper-2 --conditions nominal,random-start,random-path
--episodes N --out DIR`` records demonstrations (``baselines.imitation.demos``) and writes their Minari datasets
(``baselines.imitation.dataset``; skipped with a note when Minari is not installed).

``formation-env imitate --expert nmpc --algorithm bc|dagger --agent follower --out RUN`` distils the expert into an
SB3 follower policy ``RUN/policy.zip`` (``bc``: from ``--dataset DIR``, a folder of ``formation-env demos``;
``dagger``: the expert relabels the learner's own states, ``baselines.imitation.dagger``).
"""

from __future__ import annotations

import csv
import json
import shlex
import sys
import time
import zipfile
from pathlib import Path

import click

from baselines.cli_options import check_scenario, finite_float
from baselines.imitation.seeds import DAGGER_SEED_BASE, DEMO_SEED_BASE, TRAINING_SEED_LIMIT


def _command_line() -> str:
    return "formation-env " + " ".join(shlex.quote(a) for a in sys.argv[1:])


@click.command("demos")
@click.option("--controller", default="nmpc", show_default=True,
              help="Registered controller flying the followers (baselines.controllers; name or name:PATH).")
@click.option("--leader", default="nmpc", show_default=True, help="Leading controller flying the leader.")
@click.option("--scenario", default="paper-2", show_default=True, callback=check_scenario)
@click.option("--conditions", default="nominal", show_default=True,
              help="Comma-separated conditions of the robustness suite (baselines.suite).")
@click.option("--episodes", type=click.IntRange(min=1), default=10, show_default=True, help="Episodes per condition.")
@click.option("--seed", type=click.IntRange(min=0, max=TRAINING_SEED_LIMIT - 1), default=DEMO_SEED_BASE,
              show_default=True,
              help=f"First seed (episode i: seed + i, in every condition); below {TRAINING_SEED_LIMIT}, where the "
                   "evaluation seeds start.")
@click.option("--max-cycles", type=click.IntRange(min=1), default=None,
              help="Episode length (default: the scenario's).")
@click.option("--out", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Output folder (run again to continue an interrupted run).")
@click.option("--minari/--no-minari", "write_minari", default=True, show_default=True,
              help="Also write the Minari datasets (the 'demos' extra).")
@click.option("--progress/--no-progress", default=True, show_default=True)
def demos_command(controller, leader, scenario, conditions, episodes, seed, max_cycles, out, write_minari, progress):
    """Record expert demonstrations of every agent (resumable), and their Minari datasets."""
    from baselines import controllers
    from baselines.imitation.dataset import minari_missing
    from baselines.imitation.dataset import write_minari as write
    from baselines.imitation.demos import DemoConfig, record_demos

    name = controller.split(":")[0]
    try:
        controllers.get(name)
        controllers.get_leader(leader)
        cfg = DemoConfig(scenario=scenario, controller=controller, leader=leader,
                         conditions=tuple(c.strip() for c in conditions.split(",") if c.strip()), episodes=episodes,
                         seed=seed, max_cycles=max_cycles)
        result = record_demos(cfg, out, progress=progress, log=lambda m: click.echo(m, err=True),
                              command=_command_line())
    except (ValueError, RuntimeError) as exc:
        raise click.ClickException(str(exc)) from exc
    click.echo(f"{result.episodes} episodes in {out} ({result.new} new, {result.seconds:.0f} s)")
    if result.interrupted:
        raise click.exceptions.Exit(130)
    if write_minari:
        problem = minari_missing()
        if problem is not None:
            click.echo(f"Minari datasets not written: {problem}", err=True)
        else:
            for ident in write(out, log=lambda m: click.echo(m, err=True)):
                click.echo(f"minari: {ident}")
            click.echo(f"load with MINARI_DATASETS_PATH={(out / 'minari').resolve()} and minari.load_dataset(ID)")


def _write_csv(path: Path, rows: list[dict]) -> None:
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


@click.command("imitate")
@click.option("--expert", default="nmpc", show_default=True, help="Leading controller used as the expert (labels).")
@click.option("--algorithm", type=click.Choice(["bc", "dagger"]), default="dagger", show_default=True)
@click.option("--agent", type=click.Choice(["follower", "leader", "team"]), default="follower", show_default=True,
              help="What is distilled: the follower policy (shared by every follower); the leader (dagger), its "
              "followers flown by --followers; or a team: the leader beside the distilled followers (dagger).")
@click.option("--followers", default=None,
              help="--agent leader|team: the controller flying the followers in the rollouts and in the team, name "
              "or name:PATH (default: leader: the expert's followers; team: distilled, the shipped follower).")
@click.option("--leader", default="nmpc", show_default=True, help="dagger: leading controller flying the leader.")
@click.option("--scenario", default="paper-2", show_default=True, callback=check_scenario)
@click.option("--conditions", default="nominal,random-start,random-path", show_default=True,
              help="dagger: conditions of the rollouts; bc: the dataset's conditions to use (default: all of it).")
@click.option("--dataset", default=None, type=click.Path(file_okay=False, exists=True, path_type=Path),
              help="bc: a folder of `formation-env demos`, or a DAgger run folder of this command (its aggregated, "
              "expert-labelled dagger_data.npz: a refit of that run's data).")
@click.option("--iterations", type=click.IntRange(min=1), default=6, show_default=True, help="dagger: iterations.")
@click.option("--n-envs", type=click.IntRange(min=1), default=2, show_default=True,
              help="dagger: formations per condition and iteration (one episode each).")
@click.option("--beta", type=click.FloatRange(0.0, 1.0), default=0.5, show_default=True,
              help="dagger: the expert acts with probability beta ** iteration.")
@click.option("--max-cycles", type=click.IntRange(min=1), default=None, help="dagger: rollout episode length.")
@click.option("--epochs", type=click.IntRange(min=1), default=20, show_default=True,
              help="Epochs of each fit (dagger: of each refit on the aggregated data).")
@click.option("--slot-error-floor", type=finite_float(0.0, 1.0, min_open=True), default=None,
              help="Follower students: weight each sample by 1 / max(|e|, FLOOR) [m], e its own slot error "
              "(bc.slot_error_weights; default: unweighted).")
@click.option("--lr-final-fraction", type=finite_float(0.0, 1.0, min_open=True), default=1.0, show_default=True,
              help="Each fit's learning rate decays on a cosine to this fraction of it (1: constant).")
@click.option("--net-arch", default="128,128", show_default=True, help="Hidden layer sizes of the student.")
@click.option("--activation", type=click.Choice(["tanh", "relu", "elu"]), default="tanh", show_default=True)
@click.option("--features", type=click.Choice(["relative", "relative-leader"]), default="relative", show_default=True,
              help="The follower student's input (baselines.training.features; relative-leader adds the broadcast "
              "leader attitude and body rates). The leader's student always uses LeaderFeatures.")
@click.option("--seed", type=click.IntRange(min=0, max=TRAINING_SEED_LIMIT - 1), default=DAGGER_SEED_BASE,
              show_default=True, help="dagger: first rollout seed; the seed of the fits.")
@click.option("--time-budget", type=click.FloatRange(min=0.0, min_open=True), default=None,
              help="dagger: stop after the iteration that passes this many seconds.")
@click.option("--out", required=True, type=click.Path(file_okay=False, path_type=Path), help="Run folder.")
def imitate_command(expert, algorithm, agent, followers, leader, scenario, conditions, dataset, iterations, n_envs,
                    beta, max_cycles, epochs, slot_error_floor, lr_final_fraction, net_arch, activation, features,
                    seed, time_budget, out):
    """Distil an expert (the NMPC) into an SB3 policy: behaviour cloning or DAgger of the followers (RUN/policy.zip),
    or DAgger of the leader (RUN/leader_policy.zip and RUN/team.json, flown by distilled-team:RUN)."""
    import torch

    import formation_env
    from baselines import controllers
    from baselines.imitation import bc
    from baselines.imitation import team as team_lib
    from baselines.imitation.dagger import DaggerConfig, dagger, student_features
    from baselines.suite import select_conditions

    torch.set_num_threads(1)
    try:
        arch = tuple(int(n) for n in net_arch.split(",") if n.strip())
        if not arch or min(arch) < 1:
            raise ValueError
    except ValueError:
        raise click.BadParameter(f"not a list of positive integers: {net_arch!r}", param_hint="--net-arch") from None
    try:
        controllers.get_leader(expert)
        controllers.get_leader(leader)
    except ValueError as exc:
        raise click.BadParameter(str(exc)) from exc
    learns_leader = agent in ("leader", "team")
    if learns_leader and algorithm != "dagger":
        raise click.UsageError(f"--agent {agent} is distilled with --algorithm dagger (the demonstrations' BC is for "
                               "the followers)")
    if followers is not None and not learns_leader:
        raise click.UsageError("--followers is for --agent leader|team (the follower student flies the followers)")
    if learns_leader and features != "relative":
        raise click.UsageError(f"--features is the follower student's input; the leader's student (--agent {agent}) "
                               "uses LeaderFeatures")
    if learns_leader and slot_error_floor is not None:
        raise click.UsageError("--slot-error-floor weights follower samples by their slot error; the leader's student "
                               f"(--agent {agent}) has none")
    student_agent = "leader" if learns_leader else "follower"
    follower_file = None
    if learns_leader:
        followers = followers or ("distilled" if agent == "team" else expert)
        try:
            controllers.get(followers.partition(":")[0])
            follower_file = controllers.policy_file(followers)
        except (ValueError, FileNotFoundError) as exc:
            raise click.BadParameter(str(exc), param_hint="--followers") from exc
    out.mkdir(parents=True, exist_ok=True)
    start = time.time()
    first = select_conditions(conditions.split(","))[0]
    env = formation_env.parallel_env(scenario, max_cycles=max_cycles, **first.env_options)
    feature_kind = "leader" if learns_leader else features
    features = student_features(env, student_agent, feature_kind)
    env.close()
    model = bc.make_student(features, arch, activation, seed=seed)
    policy_path = out / (team_lib.LEADER_POLICY if learns_leader else "policy.zip")
    training: dict = {"algorithm": algorithm, "expert": expert, "agent": agent, "command": _command_line(),
                      "net_arch": list(arch), "activation": activation, "features": feature_kind}
    if algorithm == "bc":
        if dataset is None:
            raise click.UsageError("--algorithm bc needs --dataset DIR (a folder of `formation-env demos`, or a DAgger "
                                   "run folder)")
        chosen = None if click.get_current_context().get_parameter_source("conditions").name == "DEFAULT" \
            else [c.strip() for c in conditions.split(",") if c.strip()]
        x, y, source = _bc_samples(dataset, features, feature_kind, chosen)
        weights = None if slot_error_floor is None else bc.slot_error_weights(x, slot_error_floor)
        fit = bc.fit_policy(model.policy, x, y, epochs=epochs, seed=seed, log=lambda m: click.echo(m, err=True),
                            standardize=True, sample_weight=weights, lr_final_fraction=lr_final_fraction)
        training.update(dataset=str(dataset), samples=len(x), fit=fit, slot_error_floor=slot_error_floor,
                        lr_final_fraction=lr_final_fraction, **source)
        leader = source["leader"]
    else:
        cfg = DaggerConfig(scenario=scenario, conditions=tuple(c.strip() for c in conditions.split(",") if c.strip()),
                           iterations=iterations, n_envs=n_envs, beta=beta, max_cycles=max_cycles, seed=seed,
                           epochs=epochs, time_budget=time_budget, agent=student_agent,
                           followers=followers if learns_leader else None, slot_error_floor=slot_error_floor,
                           lr_final_fraction=lr_final_fraction)
        training.update(config=dict(cfg.__dict__), leader=expert if learns_leader else leader)
        if learns_leader:
            training["team"] = team_lib.write_team(out, followers, follower_file)

        def save(i: int, row: dict) -> None:
            bc.save_student(model, policy_path, scenario, training["leader"], feature_kind, activation,
                            {**training, "iterations_done": i + 1, "wall_s": time.time() - start},
                            agent=student_agent)

        try:
            history = dagger(cfg, model, expert=expert, leader=leader, features=feature_kind,
                             log=lambda m: click.echo(m, err=True), on_iteration=save,
                             data_path=out / "dagger_data.npz")
        except KeyboardInterrupt:
            click.echo(f"interrupted; the policy of the last finished iteration is in {policy_path}", err=True)
            sys.exit(130)
        _write_csv(out / "dagger.csv", history)
        training["history"] = history
    training["wall_s"] = time.time() - start
    if "dataset_wall_s" in training:  # a refit of a DAgger run: its own time and the run's
        training["total_wall_s"] = training["dataset_wall_s"] + training["wall_s"]
    path = bc.save_student(model, policy_path, scenario, training.get("leader", leader), feature_kind, activation,
                           training, agent=student_agent)
    (out / "imitation.json").write_text(json.dumps(training, indent=1, default=float))
    name = f"distilled-team:{out}" if learns_leader else f"distilled:{path}"
    total = f", {training['total_wall_s']:.0f} s with the DAgger run" if "total_wall_s" in training else ""
    click.echo(f"policy: {path} ({training['wall_s']:.0f} s{total}); evaluate with --controllers {name}")


def _bc_samples(dataset: Path, features, feature_kind: str, conditions: list[str] | None) -> tuple:
    """BC's ``(x, y, provenance)`` from a demonstration folder (the features of its observations) or from a DAgger
    run folder of ``imitate`` (its aggregated ``dagger_data.npz``, whose features must be the student's)."""
    import numpy as np

    from baselines.imitation.demos import CONFIG_NAME, follower_samples, read_config

    if (dataset / CONFIG_NAME).exists():
        info = read_config(dataset)
        try:
            x, y = follower_samples(dataset, features, conditions)
        except ValueError as exc:
            raise click.ClickException(str(exc)) from exc
        return x, y, {"dataset_config": info["config"], "leader": info["config"]["leader"]}
    run_file, data_file = dataset / "imitation.json", dataset / "dagger_data.npz"
    if not (run_file.exists() and data_file.exists()):
        raise click.BadParameter(f"{dataset} holds neither {CONFIG_NAME} (`formation-env demos`) nor imitation.json "
                                 "and dagger_data.npz (a DAgger run of `formation-env imitate`)",
                                 param_hint="--dataset")
    if conditions is not None:
        raise click.UsageError("--conditions selects a demonstration folder's conditions; a DAgger run's data is "
                               "one aggregate (use all of it)")
    try:
        run = json.loads(run_file.read_text())
        with np.load(data_file) as data:
            x, y = np.asarray(data["x"]), np.asarray(data["y"])
    except (OSError, ValueError, KeyError, zipfile.BadZipFile) as exc:
        raise click.ClickException(f"{dataset}: cannot read the DAgger run ({type(exc).__name__}: {exc})") from exc
    if run.get("algorithm") != "dagger" or run.get("agent", "follower") != "follower":
        raise click.ClickException(f"{dataset}: not a follower DAgger run (algorithm {run.get('algorithm')!r}, "
                                   f"agent {run.get('agent')!r})")
    if run.get("features", "relative") != feature_kind or x.ndim != 2 or x.shape[1] != features.size:
        raise click.ClickException(f"{dataset}: its samples are {run.get('features', 'relative')!r} features of "
                                   f"shape {x.shape}; the student's are {feature_kind!r} ({features.size})")
    if y.shape != (len(x), 4) or not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise click.ClickException(f"{dataset}: labels of shape {y.shape} for {len(x)} samples, or non-finite values")
    return x, y, {"dataset_run": run.get("command"), "dataset_wall_s": float(run.get("wall_s", 0.0)),
                  "leader": run.get("leader", "nmpc")}
