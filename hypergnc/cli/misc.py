"""``hypergnc verify`` (a bundle's manifest and golden vectors) and ``demo`` (a shipped policy flown through a
mission in the simulator)."""

from __future__ import annotations

import click

from hypergnc.cli.options import (
    bundle_arg,
    bundle_argument_and_model,
    json_option,
    model_option,
    seed_option,
    write_json,
)
from hypergnc.robots import ROBOTS


@click.command("verify")
@bundle_argument_and_model
@json_option("the report")
def verify_cmd(bundle, model, json_path) -> None:
    """Check a bundle's manifest and run its golden vectors through every available engine."""
    from hypergnc.export.verify import verify_bundle

    bundle = bundle_arg(bundle, model)
    report = verify_bundle(bundle)
    click.echo(f"{bundle}: manifest ok ({report['files']} files, {report['variant']} bundle)")
    for engine, r in report["engines"].items():
        click.echo(f"  {engine:18s} max |delta| {r['max_abs_diff']:.2e} (tolerance {r['tolerance']:.0e})  "
                   f"mismatched commands {r['command_mismatches']}  {'ok' if r['ok'] else 'FAILED'}")
    if "float_parity" in report:
        r = report["float_parity"]
        flips = "" if r["valve_flips"] is None else f", valve decisions changed {r['valve_flips']}"
        click.echo(f"  int8 vs float      command |delta| max {r['max_abs_diff']:.3f}, p99 {r['p99_abs_diff']:.3f}, "
                   f"median {r['median_abs_diff']:.4f}{flips} (golden observations)")
    if "modulate_onnx" in report:
        r = report["modulate_onnx"]
        status = "ok" if r["ok"] else "FAILED"
        click.echo(f"  modulate.onnx      max |delta W| / max|W| {r['max_rel_diff']:.2e}  {status}")
    for s in report.get("skipped", []):
        click.echo(f"  skipped: {s}")
    write_json(json_path, report)
    if not report["ok"]:
        raise SystemExit(1)



@click.command()
@model_option()
@click.option("--mission", "mission_file", type=click.Path(dir_okay=False),
              help="Mission file (JSON/YAML list of phases; default docking -> inspection -> stabilization, "
                   "without the tasks the bundle does not mark validated, named, unless --allow-unvalidated).")
@seed_option
@click.option("--nominal", is_flag=True,
              help="Fly the nominal robot (default: randomized as the policy was trained, from its spec).")
@json_option("the phase results")
@click.option("--scripted", is_flag=True, help="Instead: the scripted PD controller docks both robots.")
@click.option("--allow-unvalidated", is_flag=True,
              help="Fly tasks that the bundle does not mark as validated (never evaluated, or failed evaluation).")
def demo(bundle, mission_file, seed, nominal, json_path, scripted, allow_unvalidated) -> None:
    """Fly a shipped policy through a mission with the NumPy runtime in the simulator, switching the mission
    embedding between phases; print each phase's final errors."""
    from hypergnc.demo import fly_mission, run_demo, shipped_bundle
    from hypergnc.runtime.mission import load_mission_file

    if scripted:
        for name in ROBOTS:
            run_demo(name, 8, seed, echo=click.echo)
        return
    bundle = bundle or shipped_bundle("floating_platform")
    if bundle is None:
        click.echo("no shipped model found under models/: flying the scripted PD controller instead")
        for name in ROBOTS:
            run_demo(name, 8, seed, echo=click.echo)
        return
    phases = load_mission_file(mission_file) if mission_file else None
    result = fly_mission(bundle, phases, seed, echo=click.echo, randomize=not nominal,
                         allow_unvalidated=allow_unvalidated)
    write_json(json_path, result)
