"""The ``hypergnc`` command line. Each command is a thin wrapper; heavy packages are imported inside commands."""

from __future__ import annotations

import json
import sys

import click

from hypergnc import __version__

ROBOT_NAMES = ("intball2", "floating_platform")


def _write_json(path: str | None, payload) -> None:
    if path:
        with open(path, "w") as fh:
            json.dump(payload, fh, indent=2)
        click.echo(f"wrote {path}")


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="hypergnc")
def main() -> None:
    """hypergnc: train one hypernetwork policy for many GNC tasks on thruster-driven space robots, export it to a
    verified static bundle, and fly it (runtime daemon, MAVLink/CAN bridges, MuJoCo twin).

    Robots: intball2 (6-DOF free flyer, 8 propellers) and floating_platform (3-DOF air bearing, 8 binary thrusters).
    """


@main.group()
def bench() -> None:
    """Measure speed and print figures (optionally as JSON). Nothing here asserts a goal."""


@bench.command("sim")
@click.option("--robot", type=click.Choice(ROBOT_NAMES), required=True, help="Robot to simulate.")
@click.option("--num-envs", "num_envs", type=click.IntRange(min=1), multiple=True,
              help="Env count; repeat for several (default: 1024, 4096, 16384).")
@click.option("--steps", type=click.IntRange(min=1), default=100, show_default=True,
              help="Timed control steps per env count.")
@click.option("--substeps", type=click.IntRange(min=1), default=12, show_default=True,
              help="Physics substeps per 0.2 s control step.")
@click.option("--device", default="cpu", show_default=True, help="torch device (cpu, cuda, cuda:1, ...).")
@click.option("--eager", is_flag=True, help="Also time the eager (not compiled) simulator.")
@click.option("--json", "json_path", type=click.Path(dir_okay=False, writable=True),
              help="Write the figures to this JSON file.")
def bench_sim(robot: str, num_envs: tuple[int, ...], steps: int, substeps: int, device: str, eager: bool,
              json_path: str | None) -> None:
    """Control steps per second of the batched simulator (all substeps included)."""
    from hypergnc.bench import bench_mujoco_reference, bench_sim as run

    results = []
    for n in num_envs or (1024, 4096, 16384):
        for compiled in ((True, False) if eager else (True,)):
            r = run(robot, n, steps=steps, substeps=substeps, device=device, compile=compiled)
            results.append(r)
            click.echo(
                f"{robot:18s} num_envs={n:6d} substeps={substeps:2d} {'compiled' if compiled else 'eager   '} "
                f"{r['control_steps_per_s']:>12,.0f} control steps/s  ({r['device']})"
            )
    ref = bench_mujoco_reference(robot)
    if ref is not None:
        click.echo(f"MuJoCo reference: one env, {ref:,.0f} mj_step/s ({ref / substeps:,.0f} control steps/s)")
    _write_json(json_path, results[0] if len(results) == 1 else results)


@bench.command("env")
@click.option("--robot", type=click.Choice(ROBOT_NAMES), required=True, help="Robot to simulate.")
@click.option("--num-envs", "num_envs", type=click.IntRange(min=4), default=4096, show_default=True,
              help="Total envs, split evenly over the four training tasks.")
@click.option("--steps", type=click.IntRange(min=1), default=100, show_default=True, help="Timed env steps.")
@click.option("--device", default="cpu", show_default=True, help="torch device.")
@click.option("--eager", is_flag=True, help="Use the eager (not compiled) simulator.")
@click.option("--json", "json_path", type=click.Path(dir_okay=False, writable=True),
              help="Write the figures to this JSON file.")
def bench_env_cmd(robot: str, num_envs: int, steps: int, device: str, eager: bool, json_path: str | None) -> None:
    """Full multitask env steps per second: simulator, tasks, observations and resets."""
    from hypergnc.bench import bench_env

    r = bench_env(robot, num_envs // 4, steps=steps, device=device, compile=not eager)
    click.echo(f"{robot}: {r['num_envs']} envs ({', '.join(r['tasks'])}): {r['env_steps_per_s']:,.0f} env steps/s "
               f"({r['step_ms']:.2f} ms per step, {r['device']})")
    _write_json(json_path, r)


@main.command()
@click.option("--robot", type=click.Choice(ROBOT_NAMES), multiple=True, help="Robot (default: both).")
@click.option("--episodes", type=click.IntRange(min=1), default=8, show_default=True, help="Parallel episodes.")
@click.option("--seed", type=int, default=0, show_default=True)
def demo(robot: tuple[str, ...], episodes: int, seed: int) -> None:
    """Fly a short docking demo in the simulator with the scripted PD controller and print the errors."""
    from hypergnc.demo import run_demo

    for name in robot or ROBOT_NAMES:
        run_demo(name, episodes, seed, echo=click.echo)


def _run() -> None:  # pragma: no cover - entry point helper
    sys.exit(main())
