"""The training runner: rsl_rl's PPO (or our PCGrad subclass) on the multitask env, with a live progress display,
TensorBoard logs, atomic checkpoints, Ctrl-C safety and bit-identical resume.

A checkpoint holds the models, the optimizer, the iteration, the full env state (sim, tasks, generators) and the
torch RNG state as they were at the *start* of the iteration it names, so resuming from it replays exactly what an
uninterrupted run would have done — also after Ctrl-C in the middle of an iteration.
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import signal
import sys
import time
import types
import warnings
from pathlib import Path

import torch

from hypergnc.envs import MultiTaskEnv
from hypergnc.train.checkpoint import CHECKPOINT_VERSION, TrainError, checkpoint_task_cfgs, load_checkpoint  # noqa: F401 - the checkpoint names, re-exported for callers of old
from hypergnc.train.config import LOGGERS, METHODS, PAPER_PARAMETERS, TrainCfg, load_yaml, rsl_rl_cfg, to_yaml
from hypergnc.train.models import count_parameters

PROBE_SEED = 20_000  # the probe's episodes (hypergnc eval flies seeds 10,000 + s)


def distributed_setup(device: str) -> tuple[dict | None, str]:
    """rsl_rl's torch.distributed path under torchrun (WORLD_SIZE > 1): NCCL, one GPU per rank, on CUDA; gloo on the
    CPU (one process per rank; torchrun sets OMP_NUM_THREADS=1). Gradients, the KL schedule and the observation
    normalizers are reduced across ranks by rsl_rl; rank 0 alone writes logs and checkpoints."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return None, device
    local = int(os.environ.get("LOCAL_RANK", "0"))
    rank = int(os.environ.get("RANK", str(local)))
    if device.startswith("cuda"):
        if not torch.cuda.is_available():
            raise TrainError(f"--device {device} under torchrun (WORLD_SIZE={world}) but no CUDA device is "
                             "available; pass --device cpu to train the ranks on the CPU (gloo)")
        if local >= torch.cuda.device_count():
            raise TrainError(f"LOCAL_RANK={local} but only {torch.cuda.device_count()} CUDA devices are visible")
        torch.cuda.set_device(local)
        backend, device = "nccl", f"cuda:{local}"
    elif device == "cpu":
        backend = "gloo"
    else:
        raise TrainError(f"--device {device}: distributed training runs on 'cpu' (gloo) or 'cuda' (nccl)")
    if not torch.distributed.is_initialized():
        torch.distributed.init_process_group(backend=backend, rank=rank, world_size=world)
    return {"global_rank": rank, "local_rank": local, "world_size": world}, device


def _atomic_save(obj, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def _atomic_write(text: str, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def latest_checkpoint(run_dir: Path) -> Path | None:
    ckpts = sorted((run_dir / "checkpoints").glob("model_*.pt"))
    return ckpts[-1] if ckpts else None


def _wait_past_event_files(log_dir: Path) -> None:
    """Wait, if needed, until the clock has left the second of the newest event file in ``log_dir``.

    TensorBoard reads a run's event files in name order, and a name is '…tfevents.<second>.<host>.<pid>.<counter>':
    within one second of one process the counter decides, and '10' sorts before '9'. A resumed writer opened in the
    same second as the file it continues could then be read first, and the steps it logs purged as out of order when
    the older file follows (a resume test lost iterations 3-4 that way). A file stamped more than a second ahead
    (clock skew) is not waited for.
    """
    fields = [p.name.split(".") for p in log_dir.glob("events.out.tfevents.*")]
    stamps = [int(f[3]) for f in fields if len(f) > 3 and f[3].isdigit()]
    if not stamps:
        return
    until = max(stamps) + 1
    if until - time.time() > 2.0:
        return
    while (left := until - time.time()) > 0:
        time.sleep(min(left, 0.1))


def _check_probe(cfg: TrainCfg) -> None:
    """The probe options checked before any training (a bad one would otherwise surface at the first probe)."""
    from hypergnc.tasks import TASKS

    if cfg.probe_interval < 0 or cfg.probe_episodes < 1:
        raise TrainError(f"probe_interval must be >= 0 (0: off) and probe_episodes >= 1, got {cfg.probe_interval} "
                         f"and {cfg.probe_episodes}")
    unknown = [t for t in cfg.probe_tasks if t not in TASKS]
    if unknown:
        raise TrainError(f"probe_tasks: unknown task(s) {', '.join(unknown)}; known: {', '.join(TASKS)}")


def _check_logger(cfg: TrainCfg) -> None:
    """The logger named, and its package, checked before the env is built (not after minutes of setup)."""
    if cfg.logger not in LOGGERS:
        raise TrainError(f"logger must be one of {', '.join(LOGGERS)}; got {cfg.logger!r}")
    module = _EXTRAS.get(cfg.logger, (None,))[0]
    if module is not None:
        try:
            __import__(module)
        except ImportError:
            raise TrainError(f"-o logger={cfg.logger} needs the {module} package: "
                             f"pip install 'hypergnc[{cfg.logger}]'") from None


class Runner:
    def __init__(self, cfg: TrainCfg, run_dir: str | Path | None = None, device: str = "cpu",
                 quiet: bool = False) -> None:
        from rsl_rl.algorithms import PPO

        if cfg.method not in METHODS:
            raise TrainError(f"unknown method {cfg.method!r}; choose from {', '.join(METHODS)}")
        if device.startswith("cuda") and not torch.cuda.is_available():
            raise TrainError(f"--device {device}: no CUDA device is available on this machine")
        self.multi_gpu, device = distributed_setup(device)
        self.rank = self.multi_gpu["global_rank"] if self.multi_gpu else 0
        self.cfg = cfg
        self.device = device
        self.quiet = quiet or self.rank != 0
        self.run_dir = Path(run_dir) if run_dir else None
        seed = cfg.seed + self.rank
        torch.manual_seed(seed)
        cfg.env.seed = seed
        _check_probe(cfg)
        _check_logger(cfg)
        if cfg.env.robot != cfg.robot:  # both say which robot: they must agree (no silent override)
            raise TrainError(f"env.robot is {cfg.env.robot!r} but robot is {cfg.robot!r}: set the robot with --robot "
                             "(it sets both)")
        cfg.env.curriculum_steps = cfg.num_steps_per_env * (cfg.curriculum_iterations or cfg.iterations)
        self.env = MultiTaskEnv(cfg.env, device=device)
        continuous = self.env.robot.action_type == "continuous"
        self.train_cfg = rsl_rl_cfg(cfg, continuous, self.multi_gpu)
        obs = self.env.get_observations()
        with contextlib.redirect_stdout(io.StringIO()):  # rsl_rl prints the models
            self.alg = PPO.construct_algorithm(obs, self.env, self.train_cfg, device)
        if hasattr(self.alg, "pcgrad_generator"):
            self.alg.pcgrad_generator.manual_seed(seed)
        self.alg.task_blocks = list(self.env.blocks)
        self.alg.task_names = list(self.env.task_names)
        from hypergnc.train.precision import configure, resolve_precision

        self.precision = resolve_precision(cfg.precision, device)
        if cfg.compile_models:
            # PCGrad takes one backward per task through the same graph (retain_graph=True); compiled backwards
            # donate (free) saved buffers unless told not to.
            import torch._functorch.config as functorch_config

            functorch_config.donated_buffer = False
        for model in (self.alg.actor, self.alg.critic):
            configure(model, self.precision, device, cfg.compile_models)
        self.iteration = 0
        self.writer = None
        self.history: list[dict] = []

    # ------------------------------------------------------------------ info
    def parameter_counts(self) -> dict[str, int]:
        actor = count_parameters(self.alg.actor)
        critic = count_parameters(self.alg.critic)
        return {"actor": actor, "critic": critic, "total": actor + critic}

    def describe(self) -> str:
        counts = self.parameter_counts()
        paper = PAPER_PARAMETERS.get(self.cfg.method)
        ref = f" (paper: {paper:,})" if paper else ""
        compiled = "compiled" if self.cfg.compile_models else "not compiled (eager models)"
        return (f"{self.cfg.method} on {self.cfg.robot}: {self.env.num_envs} envs "
                f"({', '.join(self.env.task_names)}), {self.precision}, {compiled}, parameters actor "
                f"{counts['actor']:,} + critic {counts['critic']:,} = {counts['total']:,}{ref}")

    # ------------------------------------------------------------------ checkpoints
    def _snapshot(self) -> dict:
        return {"env": self.env.state_dict(), "torch_rng": torch.get_rng_state(),
                "pcgrad_rng": (self.alg.pcgrad_generator.get_state()
                               if hasattr(self.alg, "pcgrad_generator") else None)}

    def checkpoint(self, snapshot: dict | None = None) -> dict:
        return {
            "version": CHECKPOINT_VERSION,
            "iteration": self.iteration,
            "alg": self.alg.save(),
            "learning_rate": self.alg.learning_rate,
            "state": snapshot or self._snapshot(),
            "config_yaml": to_yaml(self.cfg),
            "spec_json": self.env.spec.to_json(),
            "history": self.history,
        }

    def save(self, snapshot: dict | None = None) -> Path | None:
        if self.run_dir is None or self.rank != 0:
            return None
        path = self.run_dir / "checkpoints" / f"model_{self.iteration:06d}.pt"
        path.parent.mkdir(parents=True, exist_ok=True)
        _atomic_save(self.checkpoint(snapshot), path)
        return path

    def load(self, path: str | Path, fine_tune: bool = False, ckpt: dict | None = None) -> None:
        """Continue from checkpoint ``path``. ``fine_tune``: the config may differ from the checkpoint's (robot,
        method, tasks and network sizes must not); config-derived env tensors come from the new config. ``ckpt``:
        the file's contents when the caller has read them already (``path`` then only names it)."""
        if ckpt is None:
            try:
                ckpt = torch.load(path, map_location=self.device, weights_only=False)
            except (OSError, RuntimeError, EOFError) as exc:
                raise TrainError(f"cannot read checkpoint {path}: {exc}") from None
        if not isinstance(ckpt, dict) or ckpt.get("version") != CHECKPOINT_VERSION:
            raise TrainError(f"{path}: not a hypergnc checkpoint of version {CHECKPOINT_VERSION}")
        if fine_tune and "config_yaml" in ckpt:
            old = load_yaml(ckpt["config_yaml"])
            for name in ("robot", "method"):
                if getattr(old, name) != getattr(self.cfg, name):
                    raise TrainError(f"{path} was trained with {name} {getattr(old, name)}, the new config has "
                                     f"{getattr(self.cfg, name)}: a fine-tune keeps it")
            if list(old.env.tasks) != list(self.cfg.env.tasks):
                raise TrainError(f"{path} was trained on tasks {list(old.env.tasks)}, the new config has "
                                 f"{list(self.cfg.env.tasks)}: a fine-tune keeps them (and their order)")
        try:
            self.alg.load(ckpt["alg"], None, strict=True)
        except RuntimeError as exc:
            detail = str(exc).strip().splitlines()
            raise TrainError(f"{path}: its networks do not fit this config ({detail[-1].strip() if detail else exc})"
                             ) from None
        self.alg.learning_rate = ckpt["learning_rate"]
        for group in self.alg.optimizer.param_groups:
            group["lr"] = self.alg.learning_rate
        state = ckpt.get("state")
        if state is None:  # a slim (shipped) checkpoint: models and optimizer only, episodes start afresh
            warnings.warn(f"{path}: no env state in this checkpoint; training continues with new episodes",
                          stacklevel=2)
        else:
            try:
                self.env.load_state_dict(state["env"])
            except ValueError as exc:
                raise TrainError(f"{path}: {exc}") from None
            torch.set_rng_state(state["torch_rng"].cpu())
            if state.get("pcgrad_rng") is not None and hasattr(self.alg, "pcgrad_generator"):
                self.alg.pcgrad_generator.set_state(state["pcgrad_rng"])
        self.iteration = ckpt["iteration"]
        self.history = list(ckpt.get("history", []))

    # ------------------------------------------------------------------ training
    def _open_writer(self):
        if self.run_dir is None or self.rank != 0 or self.writer is not None:
            return
        log_dir = self.run_dir / "tensorboard"
        if self.cfg.logger != "tensorboard":
            self.writer = open_service_writer(self.cfg.logger, log_dir, self.run_dir, self.cfg.logger_project)
            self.writer.store_config(self.cfg.env, self.train_cfg)
            return
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:  # tensorboard not installed: train without logs
            return
        _wait_past_event_files(log_dir)
        self.writer = SummaryWriter(log_dir=str(log_dir), purge_step=self.iteration + 1)

    def close_writer(self) -> None:
        """Finish the run's log: the W&B or Neptune run ends (TensorBoard files are complete after each flush)."""
        if self.writer is not None:
            stop = getattr(self.writer, "stop", None)
            if stop is not None:
                stop()
            self.writer.close()
            self.writer = None

    def learn(self, iterations: int | None = None, progress=None) -> list[dict]:
        """Train until iteration ``iterations`` (default cfg.iterations). Returns the per-iteration history."""
        total = iterations if iterations is not None else self.cfg.iterations
        if self.run_dir is not None and self.rank == 0:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            _atomic_write(to_yaml(self.cfg), self.run_dir / "config.yaml")
            _atomic_write(self.env.spec.to_json(), self.run_dir / "spec.json")
        self._open_writer()
        alg, env = self.alg, self.env
        alg.train_mode()
        if self.multi_gpu:
            alg.broadcast_parameters()
        steps_per_iter = env.num_envs * self.cfg.num_steps_per_env
        if self.iteration == 0 and self.cfg.random_episode_start and not self.history:
            env.episode_length_buf.copy_(torch.randint(0, env.max_episode_length, env.episode_length_buf.shape,
                                                       generator=env.generator, device=env.device))
        interrupted = False
        previous = signal.getsignal(signal.SIGTERM)
        if self.rank == 0 and previous in (signal.SIG_DFL, None):
            signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
        try:
            while self.iteration < total:
                snapshot = self._snapshot() if self.run_dir is not None else None
                try:
                    record = self._iteration(steps_per_iter)
                except KeyboardInterrupt:
                    interrupted = True
                    path = self.save(snapshot)
                    if not self.quiet:
                        print(f"\ninterrupted: checkpoint of iteration {self.iteration} written to {path}",
                              file=sys.stderr)
                    break
                self.iteration += 1
                interval = self.cfg.probe_interval
                if interval and self.rank == 0 and (self.iteration % interval == 0 or self.iteration == total):
                    record["probe"] = self.probe()
                self.history.append(record)
                self._log(record)
                if progress is not None:
                    progress(self, record, total)
                if self.iteration % self.cfg.save_interval == 0 or self.iteration == total:
                    self.save()
        finally:
            if self.rank == 0 and previous in (signal.SIG_DFL, None):
                signal.signal(signal.SIGTERM, signal.SIG_DFL)
            if self.writer is not None:
                self.writer.flush()
        if interrupted:
            raise KeyboardInterrupt
        return self.history

    def _iteration(self, steps_per_iter: int) -> dict:
        alg, env = self.alg, self.env
        t0 = time.perf_counter()
        obs = env.get_observations()
        logged: dict[str, list[torch.Tensor]] = {}
        with torch.inference_mode():
            for _ in range(self.cfg.num_steps_per_env):
                actions = alg.act(obs)
                obs, rewards, dones, extras = env.step(actions)
                alg.process_env_step(obs, rewards, dones, extras)
                for k, v in extras["log"].items():
                    logged.setdefault(k, []).append(v.reshape(-1))
            alg.compute_returns(obs)
        t1 = time.perf_counter()
        losses = alg.update()
        t2 = time.perf_counter()
        returns = env.pop_episode_stats()
        return {
            "iteration": self.iteration + 1,
            "env_steps": (self.iteration + 1) * steps_per_iter,
            "rollout_s": t1 - t0,
            "update_s": t2 - t1,
            "env_steps_per_s": steps_per_iter / (t2 - t0),
            "learning_rate": alg.learning_rate,
            "losses": {k: float(v) for k, v in losses.items()},
            "returns": returns,
            "reward_terms": {k: float(torch.cat(v).mean()) for k, v in logged.items()
                             if k.startswith("reward/")},
            "task_stats": dict(getattr(alg, "task_stats", {})),
            "episode": {k: float(torch.cat(v).mean()) for k, v in logged.items()
                        if k.startswith("episode/") and sum(t.numel() for t in v) > 0},
        }

    def probe(self) -> dict[str, dict[str, float]]:
        """The current actor on ``cfg.probe_tasks`` (default: the zero-shot tasks) as ``hypergnc eval`` flies them:
        ``cfg.probe_episodes`` episodes each, fixed seed (the same starts at every probe), deterministic actions.
        Fresh envs and a forked random state, so training draws nothing it would not draw without the probe."""
        from hypergnc.envs.config import evaluation_cfg
        from hypergnc.tasks import ZERO_SHOT_TASKS
        from hypergnc.train.evaluate import rollout

        tasks = tuple(self.cfg.probe_tasks) or ZERO_SHOT_TASKS
        actor = self.alg.actor
        was_training = actor.training
        out = {}
        with torch.random.fork_rng(devices=[]), torch.inference_mode():
            actor.eval()
            try:
                for task in tasks:
                    env = MultiTaskEnv(evaluation_cfg(self.cfg.env, task, self.cfg.probe_episodes, seed=PROBE_SEED),
                                       device=self.device)
                    flown = rollout(types.SimpleNamespace(act=actor), env)
                    out[task] = {m: float(v.float().mean()) for m, v in flown["metrics"].items()}
            finally:
                actor.train(was_training)
        return out

    def _log(self, r: dict) -> None:
        w = self.writer
        if w is None:
            return
        it = r["iteration"]
        # rsl_rl's tags where rsl_rl has the quantity (its Logger: Loss/<loss>, Loss/learning_rate, Perf/*,
        # Train/mean_reward); keys holding a '/' as they are, as rsl_rl logs the env's extras
        for k, v in r["losses"].items():
            w.add_scalar(f"Loss/{k}", v, it)
        finite = [v for v in r["returns"].values() if not math.isnan(v)]
        if finite:
            w.add_scalar("Train/mean_reward", sum(finite) / len(finite), it)  # the mean of the tasks' returns
        for task, v in r["returns"].items():
            if not math.isnan(v):
                w.add_scalar(f"return/{task}", v, it)
        for k, v in r["reward_terms"].items():
            w.add_scalar(k, v, it)
        for k, v in r["episode"].items():
            w.add_scalar(k, v, it)
        for k, v in r.get("task_stats", {}).items():
            w.add_scalar(f"task/{k}", v, it)
        w.add_scalar("Perf/total_fps", r["env_steps_per_s"], it)
        w.add_scalar("Perf/collection_time", r["rollout_s"], it)
        w.add_scalar("Perf/learning_time", r["update_s"], it)
        w.add_scalar("Loss/learning_rate", r["learning_rate"], it)
        for task, metrics in r.get("probe", {}).items():
            for m, v in metrics.items():
                w.add_scalar(f"probe/{task}/{m}", v, it)


_EXTRAS = {"wandb": ("wandb", "WandbLogWriter"), "neptune": ("neptune", "NeptuneLogWriter")}


def open_service_writer(logger: str, log_dir: Path, run_dir: Path, project: str):
    """rsl_rl's writer for ``logger`` ('wandb' or 'neptune'): a TensorBoard SummaryWriter on ``log_dir`` that also
    logs every scalar to the service. W&B keeps its files under ``run_dir`` (``WANDB_DIR`` unless set)."""
    if logger not in _EXTRAS:
        raise TrainError(f"a service logger is one of {', '.join(_EXTRAS)}; got {logger!r}")
    _check_logger(types.SimpleNamespace(logger=logger))
    import rsl_rl.utils as rsl_utils

    cls = _EXTRAS[logger][1]

    if logger == "wandb":
        os.environ.setdefault("WANDB_DIR", str(run_dir))
    log_dir.mkdir(parents=True, exist_ok=True)
    try:
        writer = getattr(rsl_utils, cls)(log_dir=str(log_dir), project_name=project)
    except KeyError as exc:  # rsl_rl's Neptune writer: a credential variable not set
        raise TrainError(f"-o logger={logger}: {exc.args[0]}") from None
    if logger == "wandb":
        import wandb

        if wandb.run is not None:  # rsl_rl names the run after its log folder, here always 'tensorboard'
            wandb.run.name = run_dir.name
    return writer


def slim_checkpoint(src: str | Path, dst: str | Path) -> Path:
    """A copy without the env state and training history (for shipping): it evaluates, exports and fine-tunes."""
    ckpt = load_checkpoint(src)
    ckpt.pop("state", None)
    ckpt["history"] = [{k: h[k] for k in ("iteration", "env_steps", "returns")} for h in ckpt.get("history", [])]
    dst = Path(dst)
    _atomic_save(ckpt, dst)
    return dst
