"""``hypergnc twin``: the robots in MuJoCo from the same robot files (MJCF, a bundle flown in the twin, the sim-to-sim
gap against the torch simulator)."""

from __future__ import annotations

import click

from hypergnc.cli.options import (
    default_bundle,
    json_option,
    mission_arg,
    model_option,
    robot_option,
    seed_option,
    task_option,
    write_json,
)


@click.group()
def twin() -> None:
    """The MuJoCo twin: the robots in MuJoCo from the same robot files, for offline checks of exported bundles."""


@twin.command("xml")
@robot_option()
@click.option("--out", "--output", "output", type=click.Path(dir_okay=False),
              help="Write the MJCF here (default: stdout).")
def twin_xml(robot, output) -> None:
    """Write the robot's MJCF (opens in MuJoCo's viewer: python -m mujoco.viewer --mjcf FILE)."""
    from hypergnc.robots import load_robot
    from hypergnc.twin.mjcf import build_mjcf

    text = build_mjcf(load_robot(robot))
    if output:
        with open(output, "w") as fh:
            fh.write(text)
        click.echo(f"wrote {output}")
    else:
        click.echo(text, nl=False)


@twin.command("run")
@model_option("Bundle (default: shipped platform).")
@task_option("Fly episodes of one task (eval's tasks and metrics).")
@click.option("--mission", "mission_file", type=click.Path(dir_okay=False), help="Or fly a mission file.")
@click.option("--episodes", type=click.IntRange(min=1), default=4, show_default=True)
@seed_option
@json_option("the metrics")
@click.option("--plot", "plot_dir", type=click.Path(file_okay=False),
              help="Write trajectory.png (path and thruster commands) into this folder.")
@click.option("--video", "video_path", type=click.Path(dir_okay=False),
              help="Offscreen MP4 (MUJOCO_GL=egl; skipped with a message where no GL is available).")
def twin_run(bundle, task, mission_file, episodes, seed, json_path, plot_dir, video_path) -> None:
    """Fly a bundle through hypergnc.runtime.Policy on the MuJoCo twin; print the metric table."""
    from pathlib import Path

    if bool(task) == bool(mission_file):
        raise click.UsageError("give exactly one of --task T or --mission FILE")
    bundle = Path(default_bundle(bundle))
    from hypergnc.twin.runner import plot_trajectory, render_video, run_mission, run_task

    record = bool(plot_dir or video_path)
    if task:
        r = run_task(bundle, task, episodes, seed, record=record)
        click.echo(f"twin: {task}, {r['episodes']} episodes, {bundle}")
        for k, v in r["metrics"].items():
            if not k.endswith("_std"):
                click.echo(f"  {k:12s} {v:10.4f} ± {r['metrics'][k + '_std']:.4f}")
        click.echo(f"  return       {r['return']:10.2f}   hull contacts {r['contacts']}")
    else:
        r = run_mission(bundle, mission_arg(mission_file), seed, record=record, echo=click.echo)
    traj = r.pop("trajectory", None)
    if traj is not None:
        from hypergnc.runtime import Policy

        spec = Policy.load(bundle).spec
        if plot_dir:
            Path(plot_dir).mkdir(parents=True, exist_ok=True)
            path = plot_trajectory(traj, task or "mission", Path(plot_dir) / "trajectory.png", spec.control_dt)
            click.echo(f"wrote {path}")
        if video_path:
            path, why = render_video(bundle, traj["states"], spec.robot, video_path)
            click.echo(f"wrote {path}" if path else why)
    write_json(json_path, r)


@twin.command("compare")
@robot_option()
@seed_option
@json_option("the gaps")
def twin_compare(robot, seed, json_path) -> None:
    """Sim-to-sim gap: the torch simulator and the twin under the same open-loop thrust sequences (nominal and
    randomized) and one closed-loop controller; position, attitude and velocity gaps after 10 s and 60 s."""
    from hypergnc.twin.compare import compare, format_compare

    r = compare(robot, seed)
    click.echo(format_compare(r))
    write_json(json_path, r)
