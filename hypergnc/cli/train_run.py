"""Implementation of ``hypergnc train``: kept apart from ``cli/train.py`` (the command and its options) so that
``--help`` never imports torch."""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from pathlib import Path

import click


class Progress:
    """The training run's progress (``hypergnc.progress``): a live bar on a terminal; elsewhere one line per ``every``
    iterations (and the first and last) in the training log's format, ``it    70/1526     1,564 steps/s (fp32)  lr
    3.0e-03  return: docking 463.21 ...  ETA 16h57m``. The ETA comes from the iterations after the first one of this
    process (it compiles: minutes); ``notice_compile`` says so while it runs."""

    def __init__(self, total: int, start: int, every: int = 10, window: int = 100, **kw) -> None:
        from hypergnc.progress import Progress as Display

        self.total, self.start = total, start
        self.last_returns: dict[str, float] = {}
        self.display = Display(total, "train", start=start, warmup=1, window=window, every=every,
                               line=self._line, **kw)

    @staticmethod
    def _line(description: str, done: int, total: int, status: str, eta: str | None) -> str:
        return f"it {done:5d}/{total}  {status}  ETA {eta}"

    def notice_compile(self, compiled: bool) -> None:
        """Before the first iteration: it compiles the simulator and networks (minutes), or warms up eager ones."""
        what = ("compiling the simulator and networks: the first iteration takes minutes" if compiled
                else "first iteration (warm-up)")
        self.display.notice(f"iteration {self.start + 1}/{self.total}: {what}; the ETA follows from the next ones")

    def __call__(self, runner, record: dict, total: int) -> None:
        it = record["iteration"]
        for k, v in record["returns"].items():  # tasks whose episodes did not end this iteration keep their last
            if not math.isnan(v):
                self.last_returns[k] = v
        rets = " ".join(f"{k[:12]} {v:8.2f}" for k, v in self.last_returns.items())
        mode = f"{getattr(runner, 'precision', 'fp32')}{'' if runner.cfg.compile_models else ' eager'}"
        self.display.update(it, f"{record['env_steps_per_s']:8,.0f} steps/s ({mode})  "
                                f"lr {record['learning_rate']:.1e}  return: {rets or '(no episode finished yet)'}")
        if "probe" in record:  # the zero-shot probe (probe_interval): one line whenever it ran
            self.display.echo(f"probe it {it}: " + " | ".join(
                f"{task} " + " ".join(f"{m} {v:.3f}" for m, v in metrics.items())
                for task, metrics in record["probe"].items()))

    def close(self) -> None:
        self.display.close()


def run_train(robot: str, method: str, task: str | None, num_envs: int | None, iterations: int | None,
              seed: int, device: str, run_dir: str | None, resume: bool, overrides: tuple[str, ...],
              compile: bool, save_interval: int | None, config_file: str | None = None,
              given: set[str] | None = None, init: str | None = None, recipe_name: str | None = None) -> None:
    """``given``: the options the user set explicitly (a resumed run refuses those that would change it).
    ``init``: a checkpoint to fine-tune from (a new run with its config, or ``config_file``, and the overrides)."""
    from hypergnc.tasks import TASKS
    from hypergnc.train.config import ConfigError, apply_override, load_yaml, preset
    from hypergnc.train.runner import Runner, TrainError, checkpoint_task_cfgs, latest_checkpoint, load_checkpoint

    given = given or set()
    if init and resume:
        raise click.ClickException("--init starts a new run from a checkpoint, --resume continues one: pick one")
    if init and not run_dir:
        raise click.ClickException("--init needs --run-dir: the fine-tune is a new run")
    init_ckpt = None
    flags = {"robot": "--robot", "method": "--method", "task": "--task", "num_envs": "--num-envs", "seed": "--seed",
             "config_file": "--config", "overrides": "-o", "recipe_name": "--recipe"}
    if recipe_name and (config_file or init):
        raise click.ClickException("--recipe starts a run from the recipe; --config and --init from a file: pick one")
    if recipe_name and given & {"method", "task"}:
        raise click.ClickException(f"--recipe {recipe_name} trains its own method on all its tasks: drop "
                                   + " and ".join(flags[g] for g in ("method", "task") if g in given))
    if resume and given & set(flags):
        raise click.ClickException(
            f"--resume continues the run exactly as it was configured (its config.yaml); "
            f"{', '.join(flags[g] for g in flags if g in given)} would change it: drop them, or start a new run "
            "with --config RUN/config.yaml and another --run-dir")
    run_path = Path(run_dir) if run_dir else Path("runs") / f"{robot}_{method}_s{seed}"
    try:
        if resume:
            cfg_file = run_path / "config.yaml"
            if not cfg_file.exists():
                raise click.ClickException(f"--resume: {cfg_file} not found (nothing to resume in {run_path})")
            cfg = load_yaml(cfg_file.read_text())
            if iterations is not None:
                cfg.iterations = iterations
            if save_interval is not None:
                cfg.save_interval = save_interval
            if not compile:  # eager changes speed, not what is trained: honoured, not ignored
                cfg.compile_models = False
                cfg.env.sim.compile = False
        else:
            if init:
                init_ckpt = load_checkpoint(init, map_location=device)
                if init_ckpt.get("state") is None:
                    raise click.ClickException(
                        f"--init {init}: a slim (shipped) checkpoint has no optimizer moments or environment "
                        "state; fine-tune from a full one (models/ROBOT/run/checkpoints/)")
            if config_file or init:  # the file's config, else the checkpoint's
                cfg = load_yaml(Path(config_file).read_text() if config_file else init_ckpt["config_yaml"])
                source, option = (config_file, "--config") if config_file else (init, "--init")
                for name, value in (("robot", robot), ("method", method)):
                    if name in given and getattr(cfg, name) != value:
                        raise click.ClickException(
                            f"--{name} {value} disagrees with {source} ({name}: {getattr(cfg, name)}); "
                            + ("drop one of them" if config_file else "a fine-tune keeps it"))
                if "task" in given:
                    raise click.ClickException(f"--task with {option}: set env.tasks "
                                               + ("in the file or with -o" if config_file else "with -o"))
                if "seed" in given:
                    cfg.seed = seed
                if not run_dir:
                    run_path = Path("runs") / f"{cfg.robot}_{cfg.method}_s{cfg.seed}"
            elif recipe_name or (method == "hypergnc" and task is None):
                from hypergnc.train.recipes import recipe

                if recipe_name and "robot" in given and robot != recipe(recipe_name).robot:
                    raise click.ClickException(f"--robot {robot} disagrees with --recipe {recipe_name} (robot "
                                               f"{recipe(recipe_name).robot}): drop one of them")
                cfg = recipe(recipe_name or robot).config(seed)
                if not run_dir:
                    run_path = Path("runs") / f"{cfg.recipe}_s{seed}"
            else:
                cfg = preset(method, robot, task)
                cfg.seed = seed
            cfg.compile_models = compile
            cfg.env.sim.compile = compile
            if num_envs is not None:
                cfg.env.envs_per_task = max(1, num_envs // len(cfg.env.tasks))
            if iterations is not None:
                cfg.iterations = iterations
            if save_interval is not None:
                cfg.save_interval = save_interval
            for o in overrides:
                apply_override(cfg, o)
            if (run_path / "checkpoints").exists() and any((run_path / "checkpoints").glob("model_*.pt")):
                raise click.ClickException(f"{run_path} already holds checkpoints: pass --resume to continue it, "
                                           "or choose another --run-dir")
        source, latest = init_ckpt, latest_checkpoint(run_path) if resume else None
        if latest is not None:
            source = load_checkpoint(latest, map_location=device)
        if source is not None:  # the task parameters the checkpoint trained with, whatever today's defaults
            cfg.env.task_cfgs = checkpoint_task_cfgs(source)
            for name, kept in cfg.env.task_cfgs.items():
                default = TASKS[name].cfg_cls()
                changed = [f"{f.name} {getattr(kept, f.name)} (default now {getattr(default, f.name)})"
                           for f in dataclasses.fields(kept) if getattr(kept, f.name) != getattr(default, f.name)]
                if changed:
                    click.echo(f"{name}: keeps the checkpoint's {', '.join(changed)}")
        runner = Runner(cfg, run_path, device=device)
        if init:
            runner.load(init, fine_tune=True, ckpt=init_ckpt)
            if cfg.iterations <= runner.iteration:
                raise click.ClickException(
                    f"--init: {init} is at iteration {runner.iteration} and the run would stop at "
                    f"{cfg.iterations}; --iterations is the final iteration number, e.g. "
                    f"--iterations {runner.iteration + 150} for 150 more")
            click.echo(f"fine-tuning from {init} (iteration {runner.iteration})")
        if resume:
            if latest is None:
                raise click.ClickException(f"--resume: no checkpoint in {run_path / 'checkpoints'}")
            runner.load(latest, ckpt=source)
            click.echo(f"resumed {latest} at iteration {runner.iteration}")
    except (ConfigError, TrainError, ValueError) as exc:
        raise click.ClickException(str(exc)) from None
    lead = runner.rank == 0  # under torchrun, rank 0 alone reports (and writes logs and checkpoints)
    if lead:
        click.echo(runner.describe())
        if runner.multi_gpu:
            click.echo(f"distributed: {runner.multi_gpu['world_size']} ranks on {runner.device}")
        click.echo(f"run dir {run_path}  (TensorBoard: tensorboard --logdir {run_path / 'tensorboard'})")
    progress = Progress(cfg.iterations, runner.iteration) if lead else None
    if progress is not None and runner.iteration < cfg.iterations:
        progress.notice_compile(cfg.compile_models or cfg.env.sim.compile)
    t0 = time.perf_counter()
    try:
        runner.learn(cfg.iterations, progress=progress)
    except KeyboardInterrupt:
        if progress is not None:
            progress.close()
            click.echo(f"stopped at iteration {runner.iteration}; continue with --resume --run-dir {run_path}")
        sys.exit(130)
    except TrainError as exc:  # e.g. -o logger=neptune without its credentials
        raise click.ClickException(str(exc)) from None
    finally:
        runner.close_writer()
    if progress is None:
        return
    progress.close()
    steps = runner.iteration * runner.env.num_envs * cfg.num_steps_per_env
    click.echo(f"done: {runner.iteration} iterations, {steps:,} env steps, {time.perf_counter() - t0:.0f} s; "
               f"checkpoints in {run_path / 'checkpoints'}")
