"""The ``hypergnc`` command line. Each command is a thin wrapper; heavy packages are imported inside commands."""

from __future__ import annotations

import json

import click

from hypergnc import __version__
from hypergnc.links import LINKS
from hypergnc.robots import ROBOTS
from hypergnc.tasks import TASKS

ROBOT_NAMES = tuple(ROBOTS)


def _write_json(path: str | None, payload) -> None:
    if path:
        with open(path, "w") as fh:
            json.dump(payload, fh, indent=2)
        click.echo(f"wrote {path}")


# The optional packages the commands import, by top-level module: (distribution, the extra in pyproject.toml that
# installs it). A command that needs a missing one says which extra to install instead of printing a traceback.
EXTRAS = {
    "torch": ("torch", "train"), "rsl_rl": ("rsl-rl-lib", "train"), "tensordict": ("rsl-rl-lib", "train"),
    "tensorboard": ("tensorboard", "train"), "rich": ("rich", "train"),
    "onnx": ("onnx", "export"), "onnxruntime": ("onnxruntime", "export"),
    "mujoco": ("mujoco", "twin"), "gymnasium": ("gymnasium", "twin"), "imageio": ("imageio", "twin"),
    "pymavlink": ("pymavlink", "flight"), "can": ("python-can", "flight"), "cantools": ("cantools", "flight"),
    "mcap": ("mcap", "log"), "matplotlib": ("matplotlib", "log"), "cyclonedds": ("cyclonedds", "ros2"),
    "foxglove": ("foxglove-sdk", "live"),
}


def _foxglove_options(f):
    """--foxglove [PORT] and --foxglove-host, the live view (``hypergnc.runtime.liveview``) of `run` and `hil`."""
    f = click.option("--foxglove-host", default="127.0.0.1", show_default=True,
                     help="The live view's address (0.0.0.0: every interface; anyone who reaches it can watch, "
                          "no one can send).")(f)
    return click.option("--foxglove", "foxglove_port", type=click.IntRange(0, 65535), is_flag=False,
                        flag_value=8765, default=None, metavar="[PORT]",
                        help="Serve the flight log's topics live over the Foxglove WebSocket protocol (Foxglove: "
                             "Open connection, ws://HOST:PORT) on PORT (default 8765; 0: any free port). A server "
                             "that cannot start is reported and the flight goes on; needs the 'live' extra.")(f)


def missing_extra(module: str, command: str | None = None) -> click.ClickException:
    """The error for a command run without the extra that installs ``module``."""
    dist, extra = EXTRAS[module]
    what = f"`hypergnc {command}`" if command else "this command"
    return click.ClickException(f"{what} needs {dist}, which the '{extra}' extra installs: "
                                f"pip install 'hypergnc[{extra}]'")


class _LinkChoice(click.Choice):
    """A link of ``LINKS``, read when the command line is parsed: a link added to the registry is a choice."""

    def __init__(self) -> None:
        super().__init__(tuple(LINKS))

    @property
    def choices(self):
        return tuple(LINKS)

    @choices.setter
    def choices(self, _value) -> None:
        pass


class _RunCommand(click.Command):
    """`hypergnc run`: one option per flight link (``LinkInfo.option``), read from ``LINKS`` when the command line
    is parsed, so a link added to the registry is flown with no edit here. Its value reaches the callback as
    ``link_<name>``."""

    def get_params(self, ctx):
        params = super().get_params(ctx)
        links = [click.Option([info.flag, f"link_{name}"], metavar=info.metavar, is_flag=info.metavar is None,
                              help=info.help) for name, info in LINKS.items()]
        return params[:1] + links + params[1:]  # after --model


def _require(*modules: str) -> None:
    """Fail early, naming the extra, when one of ``modules`` is not installed."""
    import importlib.util

    for m in modules:
        if importlib.util.find_spec(m) is None:
            raise ModuleNotFoundError(f"No module named {m!r}", name=m)


class _Main(click.Group):
    def parse_args(self, ctx, args):
        ctx.meta["hypergnc.argv"] = list(args)
        return super().parse_args(ctx, args)

    def _command_path(self, ctx) -> str:
        """The command's words (``twin run``) from the arguments, for the message."""
        words, cmd = [], self
        for arg in ctx.meta.get("hypergnc.argv", []):
            if isinstance(cmd, click.Group) and arg in cmd.commands:
                words.append(arg)
                cmd = cmd.commands[arg]
        return " ".join(words) or None

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except ModuleNotFoundError as exc:
            top = (exc.name or "").split(".")[0]
            if top not in EXTRAS:
                raise
            raise missing_extra(top, self._command_path(ctx)) from None
        except (ImportError, RuntimeError) as exc:  # a module's own "needs X (pip install hypergnc[extra])"
            if "pip install hypergnc[" not in str(exc):
                raise
            raise click.ClickException(str(exc)) from None


@click.group(cls=_Main, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="hypergnc")
@click.option("--log-level", type=click.Choice(("debug", "info", "warning", "error")), default=None,
              help="Python logging of the hypergnc.* loggers to stderr (the daemon's events: info; failsafes: "
                   "warning), as journald expects (no timestamps under systemd).")
def main(log_level) -> None:
    """hypergnc: train one hypernetwork policy for many GNC tasks on thruster-driven space robots, export it to a
    verified static bundle, and fly it (runtime daemon, MAVLink/CAN bridges, MuJoCo twin).

    Robots: intball2 (6-DOF free flyer, 8 propellers) and floating_platform (3-DOF air bearing, 8 binary thrusters).
    """
    if log_level:
        import logging
        import os

        fmt = "%(levelname)s %(name)s: %(message)s" if os.environ.get("INVOCATION_ID") else \
            "%(asctime)s %(levelname)s %(name)s: %(message)s"
        handler = logging.StreamHandler()
        handler.setFormatter(logging.Formatter(fmt))
        root = logging.getLogger("hypergnc")
        root.addHandler(handler)
        root.setLevel(log_level.upper())


METHOD_NAMES = ("hypergnc", "mtrl", "mtrl_taskid", "mtrl_sememb", "pcgrad", "multicritic", "single", "hypergnc_mtcr",
                "hypergnc_pcgrad", "hypergnc_mtcr_pcgrad")
TASK_NAMES = tuple(TASKS)  # the registry in hypergnc/tasks/ (torch-free)
RECIPE_NAMES = ROBOT_NAMES  # one recipe per robot (hypergnc/train/recipes.py; a test keeps the two lists equal)


@main.command()
@click.option("--robot", type=click.Choice(ROBOT_NAMES), default="floating_platform", show_default=True)
@click.option("--method", type=click.Choice(METHOD_NAMES), default="hypergnc", show_default=True,
              help="hypergnc (hypernet actor), the paper's baselines, or their combinations.")
@click.option("--task", type=click.Choice(TASK_NAMES), help="Train on this one task only (method 'single').")
@click.option("--num-envs", type=click.IntRange(min=1), help="Total envs, split over the tasks (default 4096).")
@click.option("--iterations", type=click.IntRange(min=1), help="PPO iterations (default 4000, the paper's).")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--device", default="cpu", show_default=True, help="cpu or cuda[:N]; under torchrun, one GPU a rank.")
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
@click.option("--recipe", "recipe_name", type=click.Choice(RECIPE_NAMES),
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

    from hypergnc.train.cli_train import run_train

    given = {name for name in ("robot", "method", "task", "num_envs", "seed", "config_file", "overrides",
                               "recipe_name")
             if ctx.get_parameter_source(name) not in (ParameterSource.DEFAULT, None)}
    run_train(robot, method, task, num_envs, iterations, seed, device, run_dir, resume, overrides,
              not no_compile, save_interval, config_file=config_file, given=given, init=init_ckpt,
              recipe_name=recipe_name)


@main.command("eval")
@click.argument("checkpoints", nargs=-1, required=True, type=click.Path(exists=True, dir_okay=False))
@click.option("--seeds", type=click.IntRange(min=1), default=5, show_default=True,
              help="Evaluation seeds per checkpoint (paper: 5), held out from training (10,000 + s).")
@click.option("--episodes", type=click.IntRange(min=1), default=128, show_default=True,
              help="Episodes per seed and task (paper: 128).")
@click.option("--tasks", "tasks", multiple=True, type=click.Choice(TASK_NAMES),
              help="Only these tasks (repeat); default: the four training tasks and the three zero-shot tasks.")
@click.option("--device", default="cpu", show_default=True)
@click.option("--json", "json_path", type=click.Path(dir_okay=False), help="Write the metrics as JSON.")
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
    from hypergnc.train.runner import TrainError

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
            except (TrainError, ValueError) as exc:
                raise click.ClickException(f"{checkpoint}: {exc}") from None
    m = reports[0]["meta"]
    if len(reports) == 1:
        click.echo(f"{m['method']} on {m['robot']}, iteration {m['iteration']}: {seeds} seeds x {episodes} episodes")
        click.echo(format_tables(reports[0]["results"], paper=m["robot"] == "intball2"))
        _write_json(json_path, to_json(reports[0]))
    else:
        try:
            agg = across_seeds(reports)
        except ValueError as exc:
            raise click.ClickException(str(exc)) from None
        for i, r in enumerate(reports):
            click.echo(f"ckpt {i + 1}: {r['meta']['checkpoint']} (iteration {r['meta']['iteration']})")
        click.echo(f"{m['method']} on {m['robot']}: {len(reports)} checkpoints, each {seeds} seeds x {episodes} "
                   "episodes")
        click.echo(format_seed_tables(reports, paper=m["robot"] == "intball2"))
        _write_json(json_path, {"across_seeds": agg, "checkpoints": [to_json(r) for r in reports]})
    if plot_dir:
        for path in write_plots(reports[0], plot_dir, checkpoints[0]):
            click.echo(f"wrote {path}")


def _parse_embedding(text: str | None):
    if text is None:
        return None
    try:
        values = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise click.BadParameter(f"{text!r}: expected 5 comma-separated numbers, e.g. 1,1,0,1,0") from None
    if len(values) != 5:
        raise click.BadParameter(f"{text!r}: expected 5 numbers [pos, att, vel, brake, safe], got {len(values)}")
    return values


@main.command("export")
@click.argument("checkpoint", type=click.Path(exists=True))
@click.option("--out", "--output", "out_dir", type=click.Path(file_okay=False), required=True,
              help="Bundle directory to write.")
@click.option("--embedding", help="Also write policy_fixed.onnx with this embedding baked in: e1,e2,e3,e4,e5.")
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
        from hypergnc.bundle import BundleError, read_key_file, sign_manifest

        try:
            click.echo(f"signed: {sign_manifest(out_dir, read_key_file(sign_key))}")
        except BundleError as exc:
            raise click.ClickException(str(exc)) from None
    report = verify_bundle(out_dir)
    for engine, r in report["engines"].items():
        click.echo(f"  {engine:18s} max |delta| {r['max_abs_diff']:.2e} (tolerance {r['tolerance']:.0e})  "
                   f"{'ok' if r['ok'] else 'FAILED'}")
    if not report["ok"]:
        raise click.ClickException("the exported bundle does not reproduce the checkpoint's actions")


def _export_compact(source, out_dir, tasks, force, embedding, eval_json) -> None:
    """A compact bundle from a full bundle folder, or from a checkpoint (exported in full first, then compacted)."""
    import tempfile
    from pathlib import Path

    from hypergnc.bundle import BundleError
    from hypergnc.export.compact import CompactError, compact_bundle

    if embedding:
        raise click.UsageError("--embedding (policy_fixed.onnx) is for full bundles; a compact one bakes --embeddings")
    selected = tasks if tasks in ("validated", "all") else [t.strip() for t in tasks.split(",") if t.strip()]
    with tempfile.TemporaryDirectory() as tmp:
        if not Path(source).is_dir():
            _export_full(source, tmp, None, True, eval_json)
            source = tmp
        elif eval_json:
            raise click.UsageError("--eval marks tasks when a checkpoint is exported; a bundle has its marks")
        try:
            manifest = compact_bundle(source, out_dir, selected, overwrite=force)
        except (CompactError, BundleError, ValueError) as exc:
            raise click.ClickException(str(exc)) from None
    size = sum(f["bytes"] for f in manifest["files"].values())
    click.echo(f"wrote {out_dir} (compact): {len(manifest['files'])} files, {size / 1024:.0f} KiB")


def _export_int8(source, out_dir, tasks, force, embedding, eval_json, seeds, episodes) -> None:
    """An int8 bundle from a full bundle folder, or from a checkpoint (exported in full first), with its
    closed-loop check (``hypergnc.export.closed_loop``) unless ``seeds`` is 0."""
    import tempfile
    from pathlib import Path

    from hypergnc.bundle import BundleError
    from hypergnc.export.quantize import QuantizeError, int8_bundle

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
        if not Path(source).is_dir():
            _export_full(source, tmp, None, True, eval_json)
            source = tmp
        elif eval_json:
            raise click.UsageError("--eval marks tasks when a checkpoint is exported; a bundle has its marks")
        try:
            manifest = int8_bundle(source, out_dir, selected, overwrite=force, validate=validate)
        except (QuantizeError, BundleError, ValueError) as exc:
            raise click.ClickException(str(exc)) from None
    if seeds:
        from hypergnc.spec import PolicySpec

        click.echo(closed_loop.format_table(json.loads((Path(out_dir) / "closed_loop.json").read_text()),
                                            PolicySpec.from_json((Path(out_dir) / "spec.json").read_text()).robot))
    else:
        click.echo("no closed-loop check (--closed-loop-seeds 0): no task is marked validated")
    size = sum(f["bytes"] for f in manifest["files"].values())
    click.echo(f"wrote {out_dir} (int8): {len(manifest['files'])} files, {size / 1024:.0f} KiB")


def _export_full(checkpoint, out_dir, embedding, force, eval_json) -> None:
    from hypergnc.export.bake import ExportError, export_bundle
    from hypergnc.train.runner import TrainError

    validated = None
    if eval_json:
        from pathlib import Path

        from hypergnc.tasks import validated_tasks

        try:
            validated = validated_tasks(json.loads(Path(eval_json).read_text()))
        except (ValueError, AttributeError) as exc:
            raise click.ClickException(f"--eval {eval_json}: not an eval result ({exc})") from None
        click.echo("validated: " + ", ".join(f"{t} {'yes' if ok else 'NO'}" for t, ok in validated.items()))
    else:
        click.echo("warning: no --eval: the bundle marks no task validated, so the flight side (`hypergnc run`, "
                   "`hil`) refuses every task without --allow-unvalidated; evaluate first (`hypergnc eval CKPT "
                   "--json E.json`) and export with --eval E.json", err=True)
    try:
        manifest = export_bundle(checkpoint, out_dir, _parse_embedding(embedding), overwrite=force,
                                 validated=validated)
    except (ExportError, TrainError, ValueError) as exc:
        raise click.ClickException(str(exc)) from None
    size = sum(f["bytes"] for f in manifest["files"].values())
    click.echo(f"wrote {out_dir}: {len(manifest['files'])} files, {size / 1024:.0f} KiB")


def _bundle_arg(positional, option):
    """BUNDLE as an argument or as --model (the name every other command uses), not both."""
    if positional and option and positional != option:
        raise click.UsageError("give the bundle once: as BUNDLE or as --model")
    if not (positional or option):
        raise click.UsageError("missing the bundle: BUNDLE or --model B (a bundle or a model folder)")
    return positional or option


@main.command("verify")
@click.argument("bundle", required=False, type=click.Path(file_okay=False))
@click.option("--model", "model", type=click.Path(file_okay=False), help="The bundle (or model folder), as BUNDLE.")
@click.option("--json", "json_path", type=click.Path(dir_okay=False), help="Write the report as JSON.")
def verify_cmd(bundle, model, json_path) -> None:
    """Check a bundle's manifest and run its golden vectors through every available engine."""
    from hypergnc.bundle import BundleError
    from hypergnc.export.verify import verify_bundle

    bundle = _bundle_arg(bundle, model)
    try:
        report = verify_bundle(bundle)
    except (BundleError, ValueError) as exc:
        raise click.ClickException(str(exc)) from None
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
    _write_json(json_path, report)
    if not report["ok"]:
        raise SystemExit(1)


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
@click.option("--with-eager", "eager", is_flag=True, help="Also time the eager (not compiled) simulator.")
@click.option("--json", "json_path", type=click.Path(dir_okay=False, writable=True),
              help="Write the figures to this JSON file.")
def bench_sim(robot: str, num_envs: tuple[int, ...], steps: int, substeps: int, device: str, eager: bool,
              json_path: str | None) -> None:
    """Control steps per second of the batched simulator (all substeps included)."""
    from hypergnc.bench import bench_mujoco_reference
    from hypergnc.bench import bench_sim as run
    from hypergnc.progress import Progress

    results = []
    runs = [(n, compiled) for n in num_envs or (1024, 4096, 16384)
            for compiled in ((True, False) if eager else (True,))]
    # one unit per configuration; no ETA: the env counts differ too much for one to predict the next
    with Progress(len(runs), f"bench sim {robot}", every=None, eta=False) as shown:
        for k, (n, compiled) in enumerate(runs):
            shown.notice(f"[{k + 1}/{len(runs)}] num_envs={n}: "
                         + ("compiling, then " if compiled else "eager, ") + f"{steps} timed steps")
            r = run(robot, n, steps=steps, substeps=substeps, device=device, compile=compiled)
            results.append(r)
            shown.echo(
                f"{robot:18s} num_envs={n:6d} substeps={substeps:2d} {'compiled' if compiled else 'eager   '} "
                f"{r['control_steps_per_s']:>12,.0f} control steps/s  ({r['device']})"
            )
            shown.update(k + 1)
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
@click.option("--no-compile", "eager", is_flag=True, help="Use the eager (not compiled) simulator.")
@click.option("--json", "json_path", type=click.Path(dir_okay=False, writable=True),
              help="Write the figures to this JSON file.")
def bench_env_cmd(robot: str, num_envs: int, steps: int, device: str, eager: bool, json_path: str | None) -> None:
    """Full multitask env steps per second: simulator, tasks, observations and resets."""
    from hypergnc.bench import bench_env
    from hypergnc.progress import Progress

    with Progress(1, f"bench env {robot}", every=None, eta=False) as shown:
        shown.notice(("eager" if eager else "compiling") + f", then {steps} timed env steps")
        r = bench_env(robot, num_envs // 4, steps=steps, device=device, compile=not eager)
        shown.update(1)
    click.echo(f"{robot}: {r['num_envs']} envs ({', '.join(r['tasks'])}): {r['env_steps_per_s']:,.0f} env steps/s "
               f"({r['step_ms']:.2f} ms per step, {r['device']})")
    _write_json(json_path, r)


@bench.command("train")
@click.option("--robot", type=click.Choice(ROBOT_NAMES), required=True)
@click.option("--method", "methods", multiple=True, type=click.Choice(METHOD_NAMES),
              help="Methods to time in one run (default: hypergnc and mtrl, and their ratio).")
@click.option("--num-envs", type=click.IntRange(min=4), default=4096, show_default=True)
@click.option("--iterations", type=click.IntRange(min=1), default=5, show_default=True,
              help="Timed iterations (three more run first as warm-up: compilation).")
@click.option("--precision", "precisions", multiple=True, type=click.Choice(["fp32", "bf16", "auto"]),
              help="Training precision(s) to time (repeatable; default: auto, i.e. bf16 where the hardware has "
                   "native bf16 matrix units).")
@click.option("--reference/--no-reference", default=True, show_default=True,
              help="Also time the bare fp32 PPO reference (plain MLPs written directly in torch, same env and "
                   "sizes) and report each method against it.")
@click.option("--profile", is_flag=True,
              help="Instead of timing methods, break one iteration of the first method down: simulator, env, "
                   "actor, critic, generators, distribution, optimizer.")
@click.option("--embedding-sampling", type=click.Choice(["step", "episode"]), default="step", show_default=True)
@click.option("--no-compile", is_flag=True, help="Eager simulator and models.")
@click.option("--device", default="cpu", show_default=True)
@click.option("--json", "json_path", type=click.Path(dir_okay=False), help="Write the figures as JSON.")
def bench_train_cmd(robot, methods, num_envs, iterations, precisions, reference, profile, embedding_sampling,
                    no_compile, device, json_path):
    """Env steps/s of whole PPO iterations (rollout + update), split into rollout and update seconds."""
    from hypergnc.bench import bench_bare_ppo, bench_train, profile_train

    methods = methods or ("hypergnc", "mtrl")
    precisions = precisions or ("auto",)
    if profile:
        payload = []
        for precision in precisions:
            p = profile_train(robot, methods[0], num_envs, not no_compile, precision, device)
            click.echo(f"{p['method']} on {robot}, {p['num_envs']} envs, {p['precision']}, "
                       f"{'compiled' if p['compiled'] else 'eager'}: iteration {p['iteration_s']:.2f} s  "
                       f"(CPU: {p['cpu']} [{p['cpu_family']}], {p['torch_threads']} threads)")
            for part, key in (("rollout", "rollout_s"), ("update", "update_s")):
                click.echo(f"  {part:52s} {p[key]:6.2f} s  ({100 * p[key] / p['iteration_s']:4.1f} %)")
                for name, sec in p[part].items():
                    click.echo(f"    {name:50s} {sec:6.2f} s  ({100 * sec / p['iteration_s']:4.1f} %)")
            payload.append(p)
        _write_json(json_path, payload[0] if len(payload) == 1 else payload)
        return
    results = []
    from hypergnc.bench import cpu_info

    cpu = cpu_info()
    click.echo(f"CPU: {cpu['cpu']}  [{cpu['cpu_family']}: {' '.join(cpu['cpu_flags']) or 'no AVX2'}]  "
               f"{cpu['torch_threads']} torch threads")
    from hypergnc.bench import WARMUP_ITERATIONS
    from hypergnc.progress import Progress

    runs = [(m, p) for p in precisions for m in methods] + ([("bare_ppo_fp32", "fp32")] if reference else [])
    for k, (method, precision) in enumerate(runs):
        # per run: its iterations, the warm-up ones (compilation) apart, so the ETA is the timed iterations'
        with Progress(iterations + WARMUP_ITERATIONS, f"bench train [{k + 1}/{len(runs)}] {method} {precision}",
                      warmup=WARMUP_ITERATIONS) as shown:
            shown.notice(f"{WARMUP_ITERATIONS} warm-up iterations{'' if no_compile else ' (compiling)'}, "
                         f"then {iterations} timed")

            def step(done, steps_per_s, shown=shown):
                shown.update(done, f"{steps_per_s:,.0f} env steps/s" if steps_per_s else "")

            if method == "bare_ppo_fp32":
                results.append(bench_bare_ppo(robot, num_envs, iterations, not no_compile, device, progress=step))
            else:
                results += bench_train(robot, (method,), num_envs, iterations, not no_compile, embedding_sampling,
                                       device, precision, progress=step)
    ref = results[-1] if reference else None
    for r in results:
        if ref is not None:
            r["vs_reference"] = r["env_steps_per_s"] / ref["env_steps_per_s"]
        against = f"  {r['vs_reference']:.2f}x the bare reference" if ref is not None and r is not ref else ""
        click.echo(f"{r['method']:14s} {r['precision']:5s} {r['env_steps_per_s']:>9,.0f} env steps/s  "
                   f"rollout {r['rollout_s']:.2f} s  update {r['update_s']:.2f} s  ({r['parameters']:,} parameters, "
                   f"{r['num_envs']} envs){against}")
    for precision in {r["precision"] for r in results if r["method"] == "hypergnc"}:
        by = {r["method"]: r for r in results if r["precision"] == precision}
        if "hypergnc" in by and "mtrl" in by:
            ratio = by["mtrl"]["env_steps_per_s"] / by["hypergnc"]["env_steps_per_s"]
            click.echo(f"{precision}: hypergnc costs {ratio:.2f}x mtrl (paper: 423/291 min = 1.45x)")
            for r in by.values():
                r["cost_vs_mtrl"] = by["mtrl"]["env_steps_per_s"] / r["env_steps_per_s"]
    _write_json(json_path, results[0] if len(results) == 1 else results)


@bench.command("runtime")
@click.argument("bundle", required=False, type=click.Path(file_okay=False))
@click.option("--model", "model", type=click.Path(file_okay=False), help="The bundle (or model folder), as BUNDLE.")
@click.option("--calls", type=click.IntRange(min=100), default=20000, show_default=True)
@click.option("--no-torch", is_flag=True, help="Skip the torch eager hypernet forward.")
@click.option("--json", "json_path", type=click.Path(dir_okay=False), help="Write the figures as JSON.")
def bench_runtime_cmd(bundle, model, calls, no_torch, json_path) -> None:
    """Latency of act() per engine and of set_embedding(), a torch eager forward, bundle size, runtime RSS."""
    from hypergnc.bench import bench_runtime
    from hypergnc.bundle import bundle_dir

    bundle = str(bundle_dir(_bundle_arg(bundle, model)))
    r = bench_runtime(bundle, calls, torch_eager=not no_torch)
    for engine in r["engines"]:
        click.echo(f"act {engine:12s} p50 {r['act_p50_us'][engine]:7.2f} us  p99 {r['act_p99_us'][engine]:7.2f} us  "
                   f"max {r['act_max_us'][engine]:8.1f} us")
    click.echo(f"set_embedding   p50 {r['set_embedding_p50_us']:7.1f} us  p99 {r['set_embedding_p99_us']:7.1f} us")
    if r.get("torch_eager_p50_us") is not None:
        click.echo(f"torch eager hypernet forward p50 {r['torch_eager_p50_us']:.1f} us")
    click.echo(f"bundle {r['bundle_bytes'] / 1024:.0f} KiB; numpy runtime process RSS {r['rss_mb']:.1f} MB")
    _write_json(json_path, r)


@main.command()
@click.option("--model", "bundle", type=click.Path(file_okay=False),
              help="Bundle to fly (default: the shipped Floating Platform policy).")
@click.option("--mission", "mission_file", type=click.Path(dir_okay=False),
              help="Mission file (JSON/YAML list of phases; default docking -> inspection -> stabilization, "
                   "without the tasks the bundle does not mark validated, named, unless --allow-unvalidated).")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--nominal", is_flag=True,
              help="Fly the nominal robot (default: randomized as the policy was trained, from its spec).")
@click.option("--json", "json_path", type=click.Path(dir_okay=False), help="Write the phase results as JSON.")
@click.option("--scripted", is_flag=True, help="Instead: the scripted PD controller docks both robots.")
@click.option("--allow-unvalidated", is_flag=True,
              help="Fly tasks that the bundle does not mark as validated (never evaluated, or failed evaluation).")
def demo(bundle, mission_file, seed, nominal, json_path, scripted, allow_unvalidated) -> None:
    """Fly a shipped policy through a mission with the NumPy runtime in the simulator, switching the mission
    embedding between phases; print each phase's final errors."""
    from hypergnc.bundle import BundleError
    from hypergnc.demo import fly_mission, run_demo, shipped_bundle
    from hypergnc.runtime.mission import MissionError, load_mission_file

    if scripted:
        for name in ROBOT_NAMES:
            run_demo(name, 8, seed, echo=click.echo)
        return
    bundle = bundle or shipped_bundle("floating_platform")
    if bundle is None:
        click.echo("no shipped model found under models/: flying the scripted PD controller instead")
        for name in ROBOT_NAMES:
            run_demo(name, 8, seed, echo=click.echo)
        return
    try:
        phases = load_mission_file(mission_file) if mission_file else None
        result = fly_mission(bundle, phases, seed, echo=click.echo, randomize=not nominal,
                             allow_unvalidated=allow_unvalidated)
    except (BundleError, MissionError, ValueError) as exc:
        raise click.ClickException(str(exc)) from None
    _write_json(json_path, result)



# ---------------------------------------------------------------------------------------------- flight and HIL
def _mission_arg(mission_file):
    from hypergnc.runtime.mission import MissionError, load_mission_file

    try:
        return load_mission_file(mission_file) if mission_file else None
    except MissionError as exc:
        raise click.ClickException(str(exc)) from None


def _default_bundle(bundle):
    from hypergnc.bundle import bundle_dir
    from hypergnc.demo import shipped_bundle

    bundle = bundle or shipped_bundle("floating_platform")
    if bundle is None:
        raise click.ClickException("no --model given and no shipped model under models/")
    return bundle_dir(bundle)


@main.command("hil")
@click.option("--model", "bundle", type=click.Path(file_okay=False),
              help="Bundle to fly (default: the shipped Floating Platform policy).")
@click.option("--can-channel", help="--link can: a SocketCAN interface (vcan0, can0) instead of the in-process "
              "virtual bus, so candump can watch; needs --can-interface socketcan.")
@click.option("--can-interface", "can_interface", type=click.Choice(("virtual", "socketcan")), default="virtual",
              show_default=True, help="--link can: python-can interface.")
@click.option("--link", type=_LinkChoice(), default="mavlink", show_default=True,
              help="The flight link (hypergnc.links.LINKS), its rig end on a loopback: MAVLink 2 over UDP, CAN on a "
                   "python-can virtual bus, ROS 2 (or px4_msgs) over DDS.")
@click.option("--plant", type=click.Choice(("twin", "sim")), default="twin", show_default=True,
              help="The robot on the far side: the MuJoCo twin or the torch simulator.")
@click.option("--mission", "mission_file", type=click.Path(dir_okay=False),
              help="Mission file (JSON/YAML phases; default docking -> inspection -> stabilization).")
@click.option("--fault", "faults", multiple=True, metavar="KIND:START_S:DURATION_S[:ARG]",
              help="Inject a fault (mission time): link_drop, corrupt[:fraction], delay[:seconds], "
                   "stuck_thruster[:index]. Repeatable, e.g. --fault link_drop:10:2.")
@click.option("--time-scale", type=click.FloatRange(min=0.1, max=20), default=1.0, show_default=True,
              help="Run the mission this many times faster than real time (1 = real time, as on hardware).")
@click.option("--rate", "rate_hz", type=click.FloatRange(min=0.5, max=100), help="Loop rate [Hz] (default: spec).")
@click.option("--key", "key_file", type=click.Path(dir_okay=False), help="MAVLink signing key file (both ends).")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--nominal", is_flag=True,
              help="Nominal robot (default: randomized as the policy was trained, from its spec).")
@click.option("--json", "json_path", type=click.Path(dir_okay=False), help="Write the report as JSON.")
@click.option("--log", "log_path", type=click.Path(dir_okay=False),
              help="Flight log of the daemon: FILE.mcap (a ROS 2 bag: state, command, goal, cycle, timing, events; "
                   "`hypergnc plot` draws it) or a CSV.")
@click.option("--events/--no-events", "show_log", default=True, show_default=True,
              help="Print the daemon's events as they happen.")
@_foxglove_options
@click.option("--allow-unvalidated", is_flag=True,
              help="Fly mission phases whose task the bundle does not mark as validated (the report says which).")
def hil_cmd(bundle, can_channel, can_interface, link, plant, mission_file, faults, time_scale, rate_hz, key_file,
            seed, nominal, json_path,
            log_path, show_log, allow_unvalidated, foxglove_port, foxglove_host) -> None:
    """Hardware-in-the-loop: the flight daemon flies a bundle over a real link (MAVLink UDP loopback or a CAN
    virtual bus) against a simulated robot and thruster board, with optional faults; prints the daemon's events as
    they happen, then the report (task metrics, latency, loop timing, each fault's time to all-off and recovery,
    frames rejected). --foxglove serves the flight live to Foxglove, --log writes it."""
    from hypergnc.bundle import BundleError
    from hypergnc.hil.harness import HilError, format_report, parse_fault, run_hil
    from hypergnc.runtime.mission import MissionError

    if foxglove_port is not None:
        _require("foxglove")
    bundle = _default_bundle(bundle)
    phases = _mission_arg(mission_file)
    key = None
    try:
        if key_file:
            from hypergnc.links import read_key

            key = read_key(key_file)
        parsed = [parse_fault(f) for f in faults]
        if phases is None:
            from hypergnc.demo import default_phases
            from hypergnc.runtime import Policy

            phases = default_phases(Policy.load(bundle).spec, allow_unvalidated, click.echo)
        result = run_hil(bundle, link, plant, phases, parsed, seed, time_scale, key, randomize=not nominal,
                         allow_unvalidated=allow_unvalidated, rate_hz=rate_hz, echo=click.echo, log_path=log_path,
                         events=show_log, foxglove_port=foxglove_port, foxglove_host=foxglove_host,
                         can_bus=(can_interface, can_channel) if link == "can" and
                         (can_channel or can_interface != "virtual") else None)
    except (BundleError, MissionError, HilError, ValueError, RuntimeError) as exc:
        raise click.ClickException(str(exc)) from None
    click.echo(format_report(result))
    _write_json(json_path, result)


@main.command("plot")
@click.argument("log", type=click.Path(dir_okay=False))
@click.option("--out", "out_dir", type=click.Path(file_okay=False), required=True, help="Folder for the PNGs.")
def plot_cmd(log, out_dir) -> None:
    """Draw a flight log (`run --log FILE.mcap`, `hil --log FILE.mcap`): trajectory with goals and obstacles,
    distance to goal and speed per mission phase with the safe cycles, thruster commands, latency and loop timing."""
    from hypergnc.logplot import plot_log
    from hypergnc.runtime.flightlog import LogError

    try:
        written = plot_log(log, out_dir)
    except LogError as exc:
        raise click.ClickException(str(exc)) from None
    for path in written:
        click.echo(f"wrote {path}")


@main.command("run", cls=_RunCommand)
@click.option("--model", "bundle", type=click.Path(file_okay=False), required=True, help="Bundle to fly.")
@click.option("--can-interface", type=click.Choice(("socketcan", "virtual")), default="socketcan",
              show_default=True)
@click.option("--domain", type=click.IntRange(0, 232), default=0, show_default=True, help="ROS 2 / DDS domain id.")
@click.option("--namespace", default="hypergnc", show_default=True, help="ROS 2 topic namespace NS.")
@click.option("--mission", "mission_file", type=click.Path(dir_okay=False), help="Mission file (JSON/YAML phases).")
@click.option("--rate", "rate_hz", type=click.FloatRange(min=0.5, max=100), help="Loop rate [Hz] (default: spec).")
@click.option("--stale-periods", type=click.FloatRange(min=1), default=3.0, show_default=True,
              help="All thrusters off after this many periods without fresh state.")
@click.option("--key", "key_file", type=click.Path(dir_okay=False),
              help="Link key (32 bytes raw or 64 hex). MAVLink: sign out, drop unsigned commands. CAN: act only on "
                   "ground commands with a valid HGNC_COMMAND_AUTH (counter + HMAC under the loop's challenge). "
                   "ROS 2: commands only on /NS/command, authenticated (docs: hypergnc.links.ros2).")
@click.option("--system-id", type=click.IntRange(1, 255), default=1, show_default=True,
              help="This daemon's MAVLink system id: COMMAND_LONG must target it.")
@click.option("--component-id", type=click.IntRange(1, 255), default=1, show_default=True,
              help="This daemon's MAVLink component id (commands target it or 0).")
@click.option("--ground-system", "ground_systems", type=click.IntRange(1, 255), multiple=True,
              help="Accept MAVLink commands only from this system id (repeatable; default: any, with a warning).")
@click.option("--sign-state", is_flag=True,
              help="With --key: also drop unsigned or badly signed state messages (default: state may be unsigned).")
@click.option("--signing-state", type=click.Path(),
              help="MAVLink with --key: the replay state kept across restarts (default: the key file + '.state'). "
                   "CAN needs none (its challenge is new every run).")
@click.option("--new-key", is_flag=True,
              help="With --key: this key was never used, start its replay state afresh. Without it a missing, empty "
                   "or unsealed replay state refuses every ARM (a captured command could be replayed).")
@click.option("--peer", metavar="HOST:PORT",
              help="MAVLink UDP: send thruster commands and replies to this address only (default for udpin: the "
                   "sender of the last valid signed message with --key, the first accepted sender without).")
@click.option("--bundle-key", type=click.Path(exists=True, dir_okay=False),
              help="Refuse the bundle unless its manifest is signed with this key (export --sign-key).")
@click.option("--arm", is_flag=True, help="Arm at start (default: wait for an arm command).")
@click.option("--allow-unvalidated", is_flag=True,
              help="Fly tasks that the bundle marks as not validated (they failed `hypergnc eval`).")
@click.option("--duration", type=click.FloatRange(min=0), help="Stop after this many seconds (default: run on).")
@click.option("--log", "log_path", type=click.Path(dir_okay=False),
              help="Flight log, one record per cycle: FILE.mcap (a ROS 2 bag: state, command, goal, cycle, timing, "
                   "events; rosbags, ros2 bag, Foxglove and PlotJuggler open it, `hypergnc plot` draws it; never "
                   "overwritten) or a CSV (appended).")
@_foxglove_options
@click.option("--json", "json_path", type=click.Path(dir_okay=False), help="Write the final report as JSON.")
def run_cmd(bundle, can_interface, domain, namespace, mission_file, rate_hz,
            stale_periods, key_file, system_id, component_id, ground_systems, sign_state, signing_state, new_key,
            peer, bundle_key, arm, allow_unvalidated, duration, log_path, foxglove_port, foxglove_host,
            json_path, **links) -> None:
    """The flight daemon: fixed-rate loop, state in, thruster commands out, mission switch by command, failsafes.
    Stops on SIGTERM/SIGINT with all thrusters off. Under systemd use Type=notify and WatchdogSec
    (docs/hypergnc.service is an example)."""
    import signal

    from hypergnc.bundle import BundleError
    from hypergnc.runtime import Policy
    from hypergnc.runtime.daemon import Daemon, DaemonCfg
    from hypergnc.runtime.mission import MissionError

    chosen = [(LINKS[name], links.get(f"link_{name}")) for name in LINKS if links.get(f"link_{name}")]
    if len(chosen) != 1:
        raise click.UsageError("give exactly one link: " + ", ".join(i.option for i in LINKS.values()))
    ((link, target),) = chosen
    _require(*link.requires)
    if foxglove_port is not None:
        _require("foxglove")
    phases = _mission_arg(mission_file)
    try:
        from hypergnc.bundle import read_key_file

        policy = Policy.load(bundle, key=read_key_file(bundle_key) if bundle_key else None)
        spec = policy.spec
        transport = link.open(spec, target, dict(
            key_file=key_file, sign_state=sign_state, system_id=system_id, component_id=component_id,
            ground_systems=ground_systems, signing_state=signing_state, new_key=new_key, peer=peer, domain=domain,
            namespace=namespace, can_interface=can_interface))
        for warning in getattr(transport, "warnings", []):
            click.echo(f"warning: {warning}", err=True)
        if phases is None:
            from hypergnc.demo import default_phases

            phases = default_phases(spec, allow_unvalidated, click.echo)
        daemon = Daemon(policy, transport, phases, DaemonCfg(rate_hz=rate_hz, stale_periods=stale_periods,
                                                             arm_on_start=arm, log_path=log_path,
                                                             foxglove_port=foxglove_port, foxglove_host=foxglove_host,
                                                             allow_unvalidated=allow_unvalidated),
                        echo=click.echo)
    except (BundleError, MissionError, ValueError, RuntimeError) as exc:
        raise click.ClickException(str(exc)) from None
    for warning in daemon.warnings:
        click.echo(f"warning: {warning}", err=True)
    click.echo(f"{policy.describe()}; link {transport.name}; {'armed' if arm else 'waiting for an arm command'}")

    def _stop(signum, _frame):
        click.echo(f"signal {signum}: stopping")
        daemon.stop()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    try:
        report = daemon.run(duration_s=duration)
    finally:
        transport.close()
    if report.get("log_path"):
        click.echo(f"flight log: {report['log_path']}")
    live = report.get("live_view")
    if live and live["url"]:
        click.echo(f"live view: {live['published']} messages published, {live['dropped']} dropped"
                   + (f", {live['error']}" if live["error"] else ""))
    c = report["counters"]
    click.echo(f"stopped after {c.get('cycles', 0)} cycles: overruns {c.get('overruns', 0)}, slips "
               f"{c.get('cycle_slips', 0)}, safe cycles {c.get('safe_cycles', 0)}, bad states "
               f"{c.get('bad_states', 0)}, frames rejected {report['link_counters'].get('frames_rejected', 0)}")
    _write_json(json_path, report)


@bench.command("fuzz")
@click.option("--cases", type=click.IntRange(min=1), default=10000, show_default=True,
              help="Cases per interface.")
@click.option("--interface", "interfaces", multiple=True,
              type=click.Choice(("mavlink", "can", "board", "bundle", "flood", "junkflood", "authflood", "hijack")),
              help="Only these (repeat); default: all.")
@click.option("--tries", type=click.IntRange(min=1), default=100, show_default=True,
              help="flood / authflood: operator DISARMs tried under the flood.")
@click.option("--flood-rate", type=click.FloatRange(min=1), default=100_000, show_default=True,
              help="flood: empty UDP datagrams per second.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--json", "json_path", type=click.Path(dir_okay=False), help="Write the counts as JSON.")
def bench_fuzz(cases, interfaces, tries, flood_rate, seed, json_path) -> None:
    """Structured fuzzing of the flight interfaces with a shadow-model oracle: valid traffic mixed with its
    mutations (forged signatures, replays, fragments, foreign targets, bad states, extended ids, tampered bundles).
    Prints crashes and violations (a non-zero thruster command the daemon should not have sent); exits 1 on any.
    Attack scenarios over the running loop: flood (a signed DISARM under an empty-datagram flood), junkflood (the
    same under 1,500 random 8 KB datagrams/s, 12 MB/s), authflood (an
    authenticated CAN DISARM under a 10 % bus-load authenticator flood; a violation: not acted on within one control
    period) and hijack (unsigned HEARTBEATs from a stranger on udpin; a violation: anything reaching it)."""
    import time
    from pathlib import Path

    from hypergnc.hil import fuzz
    from hypergnc.progress import Progress
    from hypergnc.runtime import Policy

    policy = Policy.load(fuzz.DEFAULT_BUNDLE)
    # name: (its cases or tries, its run given a progress(done) callback)
    runs = {"mavlink": (cases, lambda p: fuzz.fuzz_mavlink(cases, policy, seed, progress=p)),
            "can": (cases, lambda p: fuzz.fuzz_can(cases, policy, seed, progress=p)),
            "board": (cases, lambda p: fuzz.fuzz_board(cases, seed, progress=p)),
            "bundle": (cases, lambda p: fuzz.fuzz_bundle(cases, seed=seed, progress=p)),
            "flood": (tries, lambda p: fuzz.fuzz_flood(tries, policy, seed, flood_rate, progress=p)),
            "junkflood": (tries, lambda p: fuzz.fuzz_flood(tries, policy, seed, 1500.0, 8000, progress=p)),
            "authflood": (tries, lambda p: fuzz.fuzz_authflood(tries, policy, seed, progress=p)),
            "hijack": (1, lambda p: fuzz.fuzz_hijack(3.0, policy, seed))}  # one 3 s attack
    out, bad = {}, 0
    for name in interfaces or runs:
        total, run = runs[name]
        t0 = time.perf_counter()
        with Progress(total, f"fuzz {name}", every=None, every_s=30.0) as progress:
            r = run(progress.update)
            progress.update(total)
            r["seconds"] = round(time.perf_counter() - t0, 2)
            out[name] = r
            bad += r.get("crashes", 0) + r.get("violations", 0)
            shown = {k: v for k, v in r.items()
                     if k not in ("daemon_counters", "crash_examples", "violation_examples")}
            progress.echo(f"{name:8s} " + "  ".join(f"{k} {v}" for k, v in shown.items()))
            for ex in r.get("crash_examples", [])[:5] + r.get("violation_examples", [])[:5]:
                progress.echo(f"         {ex}")
    if json_path:
        Path(json_path).write_text(json.dumps(out, indent=2))
    if bad:
        raise SystemExit(1)


@bench.command("link")
@click.option("--link", type=_LinkChoice(), default="mavlink", show_default=True)
@click.option("--model", "bundle", type=click.Path(file_okay=False), help="Bundle (default: shipped platform).")
@click.option("--rate", "rate_hz", type=click.FloatRange(min=1, max=100), default=50.0, show_default=True)
@click.option("--state-rate", "state_hz", type=click.FloatRange(min=1, max=1000), default=100.0, show_default=True)
@click.option("--seconds", type=click.FloatRange(min=1), default=60.0, show_default=True)
@click.option("--json", "json_path", type=click.Path(dir_okay=False), help="Write the figures as JSON.")
def bench_link(link, bundle, rate_hz, state_hz, seconds, json_path) -> None:
    """State-to-command latency and loop lateness of the daemon over a real link at RATE Hz, fed by a light state
    pump at STATE-RATE Hz (no physics in the process: the figures are the daemon's and the link's). Real time."""
    from hypergnc.hil.harness import run_link_bench

    out = run_link_bench(_default_bundle(bundle), link, rate_hz, seconds, state_hz, echo=click.echo)
    for key in ("latency_us", "state_wait_us", "link_roundtrip_us", "loop_lateness_us", "loop_work_us"):
        d = out[key]
        if d and d.get("p50") is not None:
            click.echo(f"{key:18s} p50 {d['p50']:9.0f}  p99 {d['p99']:9.0f}  max {d['max']:9.0f}")
    c = out["counters"]
    click.echo(f"cycles {c.get('cycles', 0)}, overruns {c.get('overruns', 0)}, slips {c.get('cycle_slips', 0)}, "
               f"safe cycles {c.get('safe_cycles', 0)}")
    _write_json(json_path, out)



# ---------------------------------------------------------------------------------------------- MuJoCo twin
@main.group()
def twin() -> None:
    """The MuJoCo twin: the robots in MuJoCo from the same robot files, for offline checks of exported bundles."""


@twin.command("xml")
@click.option("--robot", type=click.Choice(ROBOT_NAMES), required=True)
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
@click.option("--model", "bundle", type=click.Path(file_okay=False), help="Bundle (default: shipped platform).")
@click.option("--task", type=click.Choice(TASK_NAMES), help="Fly episodes of one task (eval's tasks and metrics).")
@click.option("--mission", "mission_file", type=click.Path(dir_okay=False), help="Or fly a mission file.")
@click.option("--episodes", type=click.IntRange(min=1), default=4, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--json", "json_path", type=click.Path(dir_okay=False), help="Write the metrics as JSON.")
@click.option("--plot", "plot_dir", type=click.Path(file_okay=False),
              help="Write trajectory.png (path and thruster commands) into this folder.")
@click.option("--video", "video_path", type=click.Path(dir_okay=False),
              help="Offscreen MP4 (MUJOCO_GL=egl; skipped with a message where no GL is available).")
def twin_run(bundle, task, mission_file, episodes, seed, json_path, plot_dir, video_path) -> None:
    """Fly a bundle through hypergnc.runtime.Policy on the MuJoCo twin; print the metric table."""
    from pathlib import Path

    from hypergnc.bundle import BundleError
    from hypergnc.runtime.mission import MissionError

    if bool(task) == bool(mission_file):
        raise click.UsageError("give exactly one of --task T or --mission FILE")
    bundle = Path(_default_bundle(bundle))
    from hypergnc.twin.runner import plot_trajectory, render_video, run_mission, run_task

    record = bool(plot_dir or video_path)
    try:
        if task:
            r = run_task(bundle, task, episodes, seed, record=record)
            click.echo(f"twin: {task}, {r['episodes']} episodes, {bundle}")
            for k, v in r["metrics"].items():
                if not k.endswith("_std"):
                    click.echo(f"  {k:12s} {v:10.4f} ± {r['metrics'][k + '_std']:.4f}")
            click.echo(f"  return       {r['return']:10.2f}   hull contacts {r['contacts']}")
        else:
            r = run_mission(bundle, _mission_arg(mission_file), seed, record=record, echo=click.echo)
    except (BundleError, MissionError, ValueError, RuntimeError) as exc:
        raise click.ClickException(str(exc)) from None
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
    _write_json(json_path, r)


@twin.command("compare")
@click.option("--robot", type=click.Choice(ROBOT_NAMES), required=True)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--json", "json_path", type=click.Path(dir_okay=False), help="Write the gaps as JSON.")
def twin_compare(robot, seed, json_path) -> None:
    """Sim-to-sim gap: the torch simulator and the twin under the same open-loop thrust sequences (nominal and
    randomized) and one closed-loop controller; position, attitude and velocity gaps after 10 s and 60 s."""
    from hypergnc.twin.compare import compare, format_compare

    r = compare(robot, seed)
    click.echo(format_compare(r))
    _write_json(json_path, r)

if __name__ == "__main__":
    main()
