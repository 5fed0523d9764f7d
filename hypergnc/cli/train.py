"""``hypergnc train``, ``eval`` and ``export``: a policy from PPO to a verified bundle."""

from __future__ import annotations

import json

import click

from hypergnc.cli.options import (
    DEFAULT_ROBOT,
    EMBEDDING_METAVAR,
    METHOD_CHOICE,
    RECIPE_CHOICE,
    TASK_CHOICE,
    device_option,
    json_option,
    parse_embedding,
    robot_option,
    seed_option,
    task_option,
    write_json,
)
from hypergnc.errors import UserError


@click.command()
@robot_option(default=DEFAULT_ROBOT, help="The robot (its recipe, or the --method preset for it).")
@click.option("--method", type=METHOD_CHOICE, default="hypergnc", show_default=True,
              help="hypergnc (hypernet actor), the paper's baselines, or their combinations (hypergnc/train/"
                   "methods.py).")
@task_option("Train on this one task only (method 'single').")
@click.option("--num-envs", type=click.IntRange(min=1), help="Total envs, split over the tasks (default 4096).")
@click.option("--iterations", type=click.IntRange(min=1), help="PPO iterations (default 4000, the paper's).")
@seed_option
@device_option("cpu or cuda[:N]; under torchrun, one GPU a rank.")
@click.option("--run-dir", type=click.Path(file_okay=False), help="Where checkpoints, logs and config go "
              "(default runs/ROBOT_METHOD_sSEED).")
@click.option("--resume", is_flag=True, help="Continue the run in --run-dir from its last checkpoint.")
@click.option("--init", "init_ckpt", type=click.Path(exists=True, dir_okay=False), metavar="CHECKPOINT",
              help="Fine-tune: start a new run in --run-dir from this full checkpoint (networks, optimizer, "
              "environment state, iteration count) with its config, or --config, changed by -o. --iterations is "
              "the final iteration number, as with --resume.")
@click.option("--save-interval", type=click.IntRange(min=1), help="Checkpoint every N iterations (default 50).")
@click.option("--no-compile", is_flag=True, help="Do not torch.compile the simulator and models.")
@click.option("--config", "config_file", type=click.Path(exists=True, dir_okay=False),
              help="Start from this config (a run's config.yaml) instead of the method's preset; -o applies on top.")
@click.option("--recipe", "recipe_name", type=RECIPE_CHOICE,
              help="Train this named recipe (hypergnc/train/recipes.py): the shipped model's settings, budget and "
                   "options for its robot. Default for --method hypergnc without --task: the --robot's recipe.")
@click.option("-o", "--set", "overrides", multiple=True, metavar="KEY=VALUE",
              help="Override a config field, e.g. -o ppo.learning_rate=1e-3 -o env.embedding_sampling=episode.")
@click.pass_context
def train(ctx, robot, method, task, num_envs, iterations, seed, device, run_dir, resume, init_ckpt, save_interval,
          no_compile, config_file, recipe_name, overrides) -> None:
    """Train a policy with PPO (rsl-rl-lib) on the multitask env.

    Shows iteration, env steps/s, mean return per task and ETA; logs to TensorBoard; writes atomic checkpoints
    every --save-interval iterations and on Ctrl-C; --resume continues exactly where the run stopped.
    Fine-tune with changed options: hypergnc train --init RUN/checkpoints/model_001726.pt --run-dir runs/ft
    --iterations 1876 -o env.embedding_sampling=episode.
    Watch the zero-shot compositions while training: -o probe_interval=50 flies them every 50 iterations as
    hypergnc eval does (-o probe_episodes=32) and logs probe/TASK/METRIC.
    Several GPUs: torchrun --nproc_per_node=N $(which hypergnc) train --device cuda ...
    """
    from click.core import ParameterSource

    from hypergnc.cli.train_run import run_train

    given = {name for name in ("robot", "method", "task", "num_envs", "seed", "config_file", "overrides",
                               "recipe_name")
             if ctx.get_parameter_source(name) not in (ParameterSource.DEFAULT, None)}
    run_train(robot, method, task, num_envs, iterations, seed, device, run_dir, resume, overrides,
              not no_compile, save_interval, config_file=config_file, given=given, init=init_ckpt,
              recipe_name=recipe_name)


@click.command("eval")
@click.argument("checkpoints", nargs=-1, required=True, type=click.Path(exists=True, dir_okay=False))
@click.option("--seeds", type=click.IntRange(min=1), default=5, show_default=True,
              help="Evaluation seeds per checkpoint (paper: 5), held out from training (10,000 + s).")
@click.option("--episodes", type=click.IntRange(min=1), default=128, show_default=True,
              help="Episodes per seed and task (paper: 128).")
@click.option("--tasks", "tasks", multiple=True, type=TASK_CHOICE,
              help="Only these tasks (repeat); default: the four training tasks and the three zero-shot tasks.")
@device_option()
@json_option("the metrics")
@click.option("--plot", "plot_dir", type=click.Path(file_okay=False),
              help="Write PNGs: return curves, example trajectories, thruster activations (first checkpoint).")
def eval_cmd(checkpoints, seeds, episodes, tasks, device, json_path, plot_dir) -> None:
    """Evaluate checkpoints with the paper's protocol and print the paper's tables (mean ± std).

    One checkpoint: mean ± std over its episodes. Several (one per training seed, e.g. runs/intball2_s*/
    checkpoints/model_001526.pt): a row per checkpoint and the mean ± std across them (the spread between training
    seeds); the JSON keeps both."""
    import sys

    from hypergnc.progress import Progress
    from hypergnc.tasks import TRAINING_TASKS, ZERO_SHOT_TASKS
    from hypergnc.train.evaluate import across_seeds, evaluate, format_seed_tables, format_tables, to_json, write_plots

    reports = []
    units = len(checkpoints) * len(tasks or TRAINING_TASKS + ZERO_SHOT_TASKS) * seeds  # one unit: a task's seed
    with Progress(units, "eval", stream=sys.stderr) as shown:  # on stderr: stdout carries the tables
        for k, checkpoint in enumerate(checkpoints):
            def progress(task, seed, k=k):
                where = f"checkpoint {k + 1}/{len(checkpoints)}, " if len(checkpoints) > 1 else ""
                shown.advance(f"{where}{task}: seed {seed + 1}/{seeds} done")

            shown.notice(f"evaluating {checkpoint}: {seeds} seeds x {episodes} episodes per task")
            try:
                reports.append(evaluate(checkpoint, seeds, episodes, tuple(tasks) or None, device, progress=progress,
                                        record=plot_dir is not None and k == 0))
            except UserError as exc:  # which of several checkpoints it was
                raise click.ClickException(f"{checkpoint}: {exc}") from None
    m = reports[0]["meta"]
    if len(reports) == 1:
        click.echo(f"{m['method']} on {m['robot']}, iteration {m['iteration']}: {seeds} seeds x {episodes} episodes")
        click.echo(format_tables(reports[0]["results"], paper=m["robot"] == "intball2"))
        write_json(json_path, to_json(reports[0]))
    else:
        agg = across_seeds(reports)
        for i, r in enumerate(reports):
            click.echo(f"ckpt {i + 1}: {r['meta']['checkpoint']} (iteration {r['meta']['iteration']})")
        click.echo(f"{m['method']} on {m['robot']}: {len(reports)} checkpoints, each {seeds} seeds x {episodes} "
                   "episodes")
        click.echo(format_seed_tables(reports, paper=m["robot"] == "intball2"))
        write_json(json_path, {"across_seeds": agg, "checkpoints": [to_json(r) for r in reports]})
    if plot_dir:
        for path in write_plots(reports[0], plot_dir, checkpoints[0]):
            click.echo(f"wrote {path}")


@click.command("export")
@click.argument("checkpoint", type=click.Path(exists=True))
@click.option("--out", "--output", "out_dir", type=click.Path(file_okay=False), required=True,
              help="Bundle directory to write.")
@click.option("--embedding", metavar=EMBEDDING_METAVAR,
              help="Also write policy_fixed.onnx with this embedding baked in (one number per dimension).")
@click.option("--force", is_flag=True, help="Replace a non-empty output directory.")
@click.option("--eval", "eval_json", type=click.Path(exists=True, dir_okay=False),
              help="`hypergnc eval --json` result of this checkpoint: marks each task validated or not in spec.json "
                   "(criteria: each task's TaskInfo.validation); the flight side refuses unvalidated tasks.")
@click.option("--sign-key", type=click.Path(exists=True, dir_okay=False),
              help="Sign the manifest with this key (HMAC-SHA256, manifest.sig); `run --bundle-key` then requires it.")
@click.option("--embeddings", "compact_tasks",
              help="Write a compact bundle instead: only these tasks' embeddings, no generators on the device "
                   "(`validated`, `all`, or task names a,b,c). CHECKPOINT may then be a full bundle folder.")
@click.option("--quantize", type=click.Choice(["int8"]),
              help="Write an int8 bundle: the tasks of --embeddings (default all) with int8 weights and activations, "
                   "flown in closed loop against the float bundle; a task stays validated only if it passes there. "
                   "CHECKPOINT may be a full bundle folder.")
@click.option("--closed-loop-seeds", type=click.IntRange(min=0), default=2, show_default=True,
              help="--quantize: seeds of the closed-loop check (0: none; every task's flag is then null).")
@click.option("--closed-loop-episodes", type=click.IntRange(min=1), default=64, show_default=True,
              help="--quantize: episodes per seed and task of the closed-loop check.")
def export_cmd(checkpoint, out_dir, embedding, force, eval_json, sign_key, compact_tasks, quantize,
               closed_loop_seeds, closed_loop_episodes) -> None:
    """Bake a checkpoint into a verified bundle: spec.json, weights.npz, modulate.onnx, policy.onnx,
    [policy_fixed.onnx], policy.h, golden.npz and manifest.json (SHA-256 of every file)."""
    from pathlib import Path

    from hypergnc.export.verify import verify_bundle

    if quantize:
        _export_int8(checkpoint, out_dir, compact_tasks or "all", force, embedding, eval_json, closed_loop_seeds,
                     closed_loop_episodes)
    elif compact_tasks:
        _export_compact(checkpoint, out_dir, compact_tasks, force, embedding, eval_json)
    elif Path(checkpoint).is_dir():
        raise click.UsageError(f"{checkpoint} is a folder: a bundle is re-exported only with --embeddings")
    else:
        _export_full(checkpoint, out_dir, embedding, force, eval_json)
    if sign_key:
        from hypergnc.bundle import read_key_file, sign_manifest

        click.echo(f"signed: {sign_manifest(out_dir, read_key_file(sign_key))}")
    report = verify_bundle(out_dir)
    for engine, r in report["engines"].items():
        click.echo(f"  {engine:18s} max |delta| {r['max_abs_diff']:.2e} (tolerance {r['tolerance']:.0e})  "
                   f"{'ok' if r['ok'] else 'FAILED'}")
    if not report["ok"]:
        raise click.ClickException("the exported bundle does not reproduce the checkpoint's actions")


def _full_bundle_source(source, tmp, eval_json):
    """The full bundle a compact or int8 one is made from: ``source`` itself when it is a bundle folder, else the
    checkpoint ``source`` exported in full into ``tmp`` (marked by ``eval_json``)."""
    from pathlib import Path

    if not Path(source).is_dir():
        _export_full(source, tmp, None, True, eval_json)
        return tmp
    if eval_json:
        raise click.UsageError("--eval marks tasks when a checkpoint is exported; a bundle has its marks")
    return source


def _export_compact(source, out_dir, tasks, force, embedding, eval_json) -> None:
    """A compact bundle from a full bundle folder, or from a checkpoint (exported in full first, then compacted)."""
    import tempfile

    from hypergnc.export.compact import compact_bundle

    if embedding:
        raise click.UsageError("--embedding (policy_fixed.onnx) is for full bundles; a compact one bakes --embeddings")
    selected = tasks if tasks in ("validated", "all") else [t.strip() for t in tasks.split(",") if t.strip()]
    with tempfile.TemporaryDirectory() as tmp:
        source = _full_bundle_source(source, tmp, eval_json)
        manifest = compact_bundle(source, out_dir, selected, overwrite=force)
    size = sum(f["bytes"] for f in manifest["files"].values())
    click.echo(f"wrote {out_dir} (compact): {len(manifest['files'])} files, {size / 1024:.0f} KiB")


def _export_int8(source, out_dir, tasks, force, embedding, eval_json, seeds, episodes) -> None:
    """An int8 bundle from a full bundle folder, or from a checkpoint (exported in full first), with its
    closed-loop check (``hypergnc.export.closed_loop``) unless ``seeds`` is 0."""
    import tempfile
    from pathlib import Path

    from hypergnc.export.quantize import int8_bundle

    if embedding:
        raise click.UsageError("--embedding (policy_fixed.onnx) is for full bundles; an int8 one bakes --embeddings")
    selected = tasks if tasks in ("validated", "all") else [t.strip() for t in tasks.split(",") if t.strip()]
    validate = None
    if seeds:
        import sys

        from hypergnc.export import closed_loop
        from hypergnc.progress import Progress

        def validate(qnet, net, spec, names):
            with Progress(len(names) * seeds, "closed loop", stream=sys.stderr) as shown:
                return closed_loop.validate(
                    qnet, net, spec, names, seeds=seeds, episodes=episodes,
                    progress=lambda task, seed: shown.advance(f"{task}: seed {seed + 1}/{seeds} done"))
    with tempfile.TemporaryDirectory() as tmp:
        source = _full_bundle_source(source, tmp, eval_json)
        manifest = int8_bundle(source, out_dir, selected, overwrite=force, validate=validate)
    if seeds:
        from hypergnc.spec import PolicySpec

        click.echo(closed_loop.format_table(json.loads((Path(out_dir) / "closed_loop.json").read_text()),
                                            PolicySpec.from_json((Path(out_dir) / "spec.json").read_text()).robot))
    else:
        click.echo("no closed-loop check (--closed-loop-seeds 0): no task is marked validated")
    size = sum(f["bytes"] for f in manifest["files"].values())
    click.echo(f"wrote {out_dir} (int8): {len(manifest['files'])} files, {size / 1024:.0f} KiB")


def _export_full(checkpoint, out_dir, embedding, force, eval_json) -> None:
    from hypergnc.export.bake import export_bundle

    validated = None
    if eval_json:
        from pathlib import Path

        from hypergnc.tasks import validated_tasks

        try:
            validated = validated_tasks(json.loads(Path(eval_json).read_text()))
        except (ValueError, AttributeError) as exc:  # not JSON, or JSON of another shape: the file is wrong
            raise click.ClickException(f"--eval {eval_json}: not an eval result ({exc})") from None
        click.echo("validated: " + ", ".join(f"{t} {'yes' if ok else 'NO'}" for t, ok in validated.items()))
    else:
        click.echo("warning: no --eval: the bundle marks no task validated, so the flight side (`hypergnc run`, "
                   "`hil`) refuses every task without --allow-unvalidated; evaluate first (`hypergnc eval CKPT "
                   "--json E.json`) and export with --eval E.json", err=True)
    manifest = export_bundle(checkpoint, out_dir, parse_embedding(embedding), overwrite=force, validated=validated)
    size = sum(f["bytes"] for f in manifest["files"].values())
    click.echo(f"wrote {out_dir}: {len(manifest['files'])} files, {size / 1024:.0f} KiB")
