"""The checkpoint: its format and version, reading it with clear errors, the spec and task parameters it carries,
and the actor rebuilt from it (``LoadedPolicy``) — the one home that the runner, eval and export read.

A checkpoint is a ``torch.save`` dict: ``version`` (``CHECKPOINT_VERSION``), ``config_yaml`` (the run's resolved
config), ``spec_json`` (the PolicySpec it was trained to), ``iteration``, ``alg`` (the actor's and critic's state
dicts, the optimizer's), ``state`` (the env's and the RNGs' state for an exact resume; absent in a shipped slim
checkpoint) and ``history``. The runner writes it (``Runner.save``) atomically.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
from pathlib import Path

import torch

from hypergnc.errors import UserError
from hypergnc.spec import PolicySpec

CHECKPOINT_VERSION = 1


class TrainError(UserError, RuntimeError):
    pass


def load_checkpoint(path: str | Path, map_location="cpu") -> dict:
    """Read a checkpoint file with a clear error for anything else."""
    path = Path(path)
    if not path.exists():
        raise TrainError(f"checkpoint {path} does not exist")
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=False)
    except Exception as exc:  # noqa: BLE001 - any unreadable file
        raise TrainError(f"cannot read checkpoint {path}: {exc}") from None
    if not isinstance(ckpt, dict) or ckpt.get("version") != CHECKPOINT_VERSION or "config_yaml" not in ckpt:
        raise TrainError(f"{path}: not a hypergnc checkpoint of version {CHECKPOINT_VERSION}")
    return ckpt


def checkpoint_task_cfgs(ckpt: dict) -> dict:
    """The task parameters a checkpoint's run trained with (from its spec), as ``EnvCfg.task_cfgs``: a resumed or
    fine-tuned run keeps them even where this hypergnc's defaults have changed since (the env state it restores has
    their shapes, e.g. inspection's goal buffers). Empty for a checkpoint without a spec."""
    from hypergnc.spec import PolicySpec
    from hypergnc.tasks import TASKS

    text = ckpt.get("spec_json")
    if not text:
        return {}
    return {t.name: TASKS[t.name].cfg_from_params(t.params) for t in PolicySpec.from_json(text).tasks
            if t.params and t.name in TASKS and TASKS[t.name].trained}


CONTRACT_FIELDS = ("robot", "dof", "control_dt", "obs_slots", "action", "embedding_dims", "num_next_goals",
                   "num_obstacles_observed", "obstacle_range", "robot_radius")


def checkpoint_spec(ckpt: dict, built: PolicySpec, path) -> PolicySpec:
    """The checkpoint's own spec (``spec_json``, written when it was trained): the contract export and eval work
    to. Fields a spec of an older format lacks (randomization, task parameters) are taken from ``built`` (what this
    hypergnc builds for the checkpoint's config); where both say something they must agree, else the checkpoint is
    refused (today's code would feed its policy a different observation or action)."""
    text = ckpt.get("spec_json")
    if not text:
        return built
    stored = PolicySpec.from_json(text)
    problems = [f for f in CONTRACT_FIELDS if getattr(stored, f) != getattr(built, f)]
    ours = {t.name: t for t in built.tasks}
    for t in stored.tasks:
        b = ours.get(t.name)
        if b is None:
            problems.append(f"tasks.{t.name} (unknown to this hypergnc)")
        elif (t.embedding_low, t.embedding_high, t.slots) != (b.embedding_low, b.embedding_high, b.slots):
            problems.append(f"tasks.{t.name} (embedding range or slots)")
    if problems:
        raise TrainError(f"{path}: its spec differs from what this hypergnc builds for its config in "
                         f"{', '.join(problems)}; evaluate or export it with the hypergnc version that trained it")
    tasks = tuple(dataclasses.replace(t, params=t.params or ours[t.name].params) for t in stored.tasks)
    extra_tasks = tuple(b for name, b in ours.items() if name not in {t.name for t in stored.tasks})
    return dataclasses.replace(stored, tasks=tasks + extra_tasks,
                               randomization=stored.randomization or built.randomization)


class LoadedPolicy:
    """The actor of a checkpoint, rebuilt as an rsl_rl model from its config, its spec and its state dict alone (no
    environment is built: export and eval need the network, not a simulator), with its configs."""

    def __init__(self, path: str | Path, device: str = "cpu") -> None:
        from rsl_rl.utils import resolve_class, resolve_obs_groups
        from tensordict import TensorDict

        from hypergnc.envs.config import build_spec
        from hypergnc.robots import load_robot
        from hypergnc.spec import EMBEDDING_DIMS
        from hypergnc.train.config import load_yaml, rsl_rl_cfg

        self.path = Path(path)
        self.ckpt = load_checkpoint(path, map_location=device)
        self.cfg = load_yaml(self.ckpt["config_yaml"])
        self.device = device
        robot = load_robot(self.cfg.robot)
        self.spec = checkpoint_spec(self.ckpt, build_spec(self.cfg.env), self.path)
        # The observation groups the env hands the actor (MultiTaskEnv.get_observations), one row each: what the
        # rsl_rl constructor reads for the sizes.
        id_tasks = self.cfg.env.task_id_tasks if self.cfg.env.task_id_tasks is not None else self.cfg.env.tasks
        obs_row = torch.zeros(1, self.spec.obs_dim, device=device)
        obs = TensorDict({"policy": obs_row, "critic": obs_row.clone(),
                          "embedding": torch.zeros(1, len(EMBEDDING_DIMS), device=device),
                          "task_id": torch.zeros(1, len(id_tasks), device=device)}, batch_size=[1], device=device)
        train_cfg = rsl_rl_cfg(self.cfg, robot.action_type == "continuous")
        actor_cls, actor_kw = resolve_class(train_cfg["actor"])
        with contextlib.redirect_stdout(io.StringIO()):  # rsl_rl prints the resolved groups and the model
            groups = resolve_obs_groups(obs, train_cfg["obs_groups"], ["actor", "critic"])
            self.actor = actor_cls(obs, groups, "actor", robot.num_thrusters, **actor_kw).to(device)
        self.actor.load_state_dict(self.ckpt["alg"]["actor_state_dict"])
        self.actor.eval()
        self.obs_groups = groups

    def make_env(self, task: str, episodes: int, seed: int, randomization=None, **kw):
        """The evaluation env of one task (``evaluation_cfg`` of the checkpoint's training env)."""
        from hypergnc.envs import MultiTaskEnv
        from hypergnc.envs.config import evaluation_cfg

        if randomization is not None:
            kw["randomization"] = randomization
        return MultiTaskEnv(evaluation_cfg(self.cfg.env, task, episodes, seed, **kw), device=self.device)

    @torch.inference_mode()
    def act(self, obs) -> torch.Tensor:
        return self.actor(obs)
