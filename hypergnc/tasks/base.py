"""What every task shares: its slice of the simulator, reward helpers, the observation writer.

A task owns a contiguous block of environments ``[start, stop)`` of one ``RigidBodySim``. It samples goals and
initial states (``reset``), computes reward terms, termination and per-step metric values (``step``) and writes the
observation slots it uses (``observe``); the multitask env zeroes the other slots. Resets take the local indices of
the finished envs (sampling only k rows is ~5x cheaper than a full-width masked resample on the CPU).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

from hypergnc._lazy import torch
from hypergnc.errors import ConfigError
from hypergnc.spec import EMBEDDING_DIMS, ObsSlot
from hypergnc.tasks.info import FINAL, MEAN, SUCCESS, TaskInfo

if TYPE_CHECKING:
    from hypergnc.sim import RigidBodySim
    from hypergnc.tasks.geometry import Geometry

FIELD_COUNTERS = ("num_active",)  # the obstacle field's plain counter

__all__ = ["FINAL", "MEAN", "SUCCESS", "Task", "TaskContext", "pose_terms", "velocity_penalty"]


@dataclass
class TaskContext:
    sim: RigidBodySim
    start: int
    stop: int
    geo: Geometry
    slots: dict[str, ObsSlot]
    robot_radius: float  # [m]
    num_next_goals: int = 2
    num_obstacles_observed: int = 4
    obstacle_range: float = 3.0  # [m]

    @property
    def num_envs(self) -> int:
        return self.stop - self.start


def velocity_penalty(speed: torch.Tensor, low: float, high: float) -> torch.Tensor:
    """clip(speed − low, 0, high − low) [paper reward table, "Linear/Angular Velocity"]."""
    return (speed - low).clamp(0.0, high - low)


def pose_terms(cfg, d_p: torch.Tensor, d_h: torch.Tensor, prev_dist: torch.Tensor, lin_vel_w: torch.Tensor,
               ang_vel_b: torch.Tensor, w_pos=1.0, w_att=1.0, w_brake=1.0) -> dict[str, torch.Tensor]:
    """The terms docking and inspection share [paper reward tables (a), (c)]: pose, velocity penalties, boundary
    and progress, with the weights and scales of ``cfg`` (same field names in both configs). The progress term is
    α·Δd·(d_max − d) where ``cfg.progress_distance_factor`` (the paper's tables; docking) and α·Δd otherwise (the
    authors' inspection code). ``w_*`` are the priority weights (``Task.w``; 1 unless ``env.augment.priority_rewards``):
    the attitude error counts ``w_att`` times inside the pose term, progress is scaled by ``w_pos`` and the velocity
    penalties by ``w_brake``."""
    v = torch.linalg.vector_norm(lin_vel_w, dim=-1)
    w = torch.linalg.vector_norm(ang_vel_b, dim=-1)
    return {
        "pose": cfg.pose_weight * torch.exp(-d_p / cfg.pos_scale) * torch.exp(-w_att * d_h / cfg.att_scale),
        "lin_vel": w_brake * cfg.lin_vel_weight * velocity_penalty(v, *cfg.lin_vel_range),
        "ang_vel": w_brake * cfg.ang_vel_weight * velocity_penalty(w, *cfg.ang_vel_range),
        "boundary": cfg.boundary_weight * torch.exp(-(cfg.max_distance - d_p) / cfg.boundary_scale),
        "progress": w_pos * cfg.progress_weight * (prev_dist - d_p) * (
            (cfg.max_distance - d_p) if cfg.progress_distance_factor else 1.0),
    }


def tensor_state(obj, counters: tuple[str, ...] = (), config: tuple[str, ...] = ()) -> dict:
    """The state an exact resume needs of ``obj``: its tensors (cloned), generator states, dicts of tensor dicts
    (per-task metric accumulators) and the plain counters named in ``counters``. Attributes named in ``config`` are
    built from the config and never saved (a run resumed with a changed config must use the new one)."""
    out: dict = {}
    for key, value in vars(obj).items():
        if key in config:
            continue
        if isinstance(value, torch.Tensor):
            out[key] = value.detach().clone()
        elif isinstance(value, torch.Generator):
            out[key] = value.get_state()
        elif isinstance(value, dict) and value and all(isinstance(v, dict) for v in value.values()):
            out[key] = {k: {m: t.clone() for m, t in d.items()} for k, d in value.items()}
        elif key in counters:
            out[key] = value
    return out


def load_tensor_state(obj, state: dict, where: str, counters: tuple[str, ...] = (),
                      config: tuple[str, ...] = ()) -> None:
    """Put ``tensor_state``'s output back (in place: views into the simulator's tensors stay views); entries named
    in ``config`` (saved by older checkpoints) are skipped."""
    for key, value in state.items():
        if key in config:
            continue
        if not hasattr(obj, key):
            raise ConfigError(f"env state: {where}.{key} does not belong to this env (different tasks or robot?)")
        current = getattr(obj, key)
        if isinstance(current, torch.Tensor):
            if current.shape != value.shape:
                raise ConfigError(f"env state: {where}.{key} has shape {tuple(value.shape)}, env has "
                                  f"{tuple(current.shape)}")
            current.copy_(value)
        elif isinstance(current, torch.Generator):
            current.set_state(value)
        elif isinstance(current, dict):
            for k, d in value.items():
                for m, t in d.items():
                    current[k][m].copy_(t)
        elif key in counters or not isinstance(current, (int, float)):
            setattr(obj, key, value)
        else:
            raise ConfigError(f"env state: {where}.{key} is not part of the saved state")


# ``priority`` is a view into the env's priority weights when ``env.augment.priority_rewards`` is on, None when off: the
# config decides, so a resume never restores it (a saved snapshot would freeze the weights, or switch them back on).
TASK_CONFIG_STATE = ("priority",)


class Task:
    """Base class. A subclass is bound to its description with ``@INFO.implemented_by(Cfg)`` (which sets ``info``,
    ``name``, ``slots``, ``metric_kinds`` and ``uses_obstacles`` from it) and implements the hooks."""

    info: ClassVar[TaskInfo]
    name: ClassVar[str] = ""
    slots: ClassVar[tuple[str, ...]] = ()
    metric_kinds: ClassVar[dict[str, str]] = {}
    uses_obstacles: ClassVar[bool] = False
    completed: torch.Tensor | None = None
    """Envs (n,) whose task was completed this step (set by ``step``; None: never): the episode ends as a
    truncation, bootstrapped, as the authors' ``task_completed`` is (``rans`` multitask env ``_get_dones``)."""

    def __init__(self, cfg, ctx: TaskContext) -> None:
        self.cfg = cfg
        self.ctx = ctx
        self.geo = ctx.geo
        self.n = ctx.num_envs
        self.device = ctx.sim.device
        sl = slice(ctx.start, ctx.stop)
        sim = ctx.sim
        self._sl = sl
        self.pos_w = sim.pos_w[sl]
        self.lin_vel_w = sim.lin_vel_w[sl]
        self.ang_vel_b = sim.ang_vel_b[sl]
        self.att = sim.quat_w[sl] if sim.dof == 6 else sim.yaw[sl]
        # Priority weights (n, 5), one per embedding dimension: set by the multitask env when
        # ``env.augment.priority_rewards`` is on, None (every weight 1) otherwise.
        self.priority: torch.Tensor | None = None

    def w(self, dim: str):
        """The priority weight of embedding dimension ``dim`` for each env (n,), or 1.0 when priorities are off:
        the env's embedding value over the task's table mean where the task uses the dimension, 1 where it does
        not. At the table mean every weight is 1, i.e. the reward is the task's unweighted reward."""
        if self.priority is None:
            return 1.0
        return self.priority[:, EMBEDDING_DIMS.index(dim)]

    # ----------------------------------------------------------- state helpers
    @property
    def lin_vel_b(self) -> torch.Tensor:
        return self.geo.to_body(self.att, self.lin_vel_w)

    def write_state(self, ids: torch.Tensor, pos_w=None, att=None, lin_vel_w=None, ang_vel_b=None) -> None:
        """Overwrite the state of the envs ``ids`` (local indices (k,)); values have k rows."""
        if pos_w is not None:
            self.pos_w[ids] = pos_w
        if lin_vel_w is not None:
            self.lin_vel_w[ids] = lin_vel_w
        if ang_vel_b is not None:
            self.ang_vel_b[ids] = ang_vel_b
        if att is not None:
            self.att[ids] = att

    def zeros_k(self, k: int, *shape: int) -> torch.Tensor:
        return torch.zeros(k, *shape, device=self.device, dtype=self.ctx.sim.dtype)

    def zeros(self, *shape: int) -> torch.Tensor:
        return torch.zeros(self.n, *shape, device=self.device, dtype=self.ctx.sim.dtype)

    def put(self, obs: torch.Tensor, slot: str, value: torch.Tensor) -> None:
        """Write ``value`` (n, size) into the named slot of ``obs`` (n, obs_dim)."""
        s = self.ctx.slots[slot]
        obs[:, s.offset : s.offset + s.size] = value.reshape(self.n, -1)

    # ----------------------------------------------------------- hooks
    def reset(self, ids: torch.Tensor) -> None:
        """Start new episodes for the envs ``ids`` (local indices (k,), k ≥ 1): goals and initial states."""
        raise NotImplementedError

    def step(self) -> tuple[torch.Tensor, torch.Tensor, dict[str, torch.Tensor]]:
        """After physics: (reward (n,), terminated (n,), reward terms {name: (n,)})."""
        raise NotImplementedError

    def observe(self, obs: torch.Tensor) -> None:
        raise NotImplementedError

    def metric_values(self) -> dict[str, torch.Tensor]:
        """Per-step values of this task's metrics {name: (n,)}; the env aggregates them per ``metric_kinds``."""
        raise NotImplementedError

    def state_dict(self) -> dict:
        """This task's resumable state (and its obstacle field's, as ``field.<name>``)."""
        out = tensor_state(self, config=TASK_CONFIG_STATE)
        field = getattr(self, "field", None)
        if field is not None:
            out.update({f"field.{k}": v for k, v in tensor_state(field, FIELD_COUNTERS).items()})
        return out

    def load_state_dict(self, state: dict) -> None:
        own = {k: v for k, v in state.items() if not k.startswith("field.")}
        load_tensor_state(self, own, f"task.{self.name}", config=TASK_CONFIG_STATE)
        rest = {k[6:]: v for k, v in state.items() if k.startswith("field.")}
        if rest:
            load_tensor_state(self.field, rest, f"field.{self.name}", FIELD_COUNTERS)

    def set_curriculum(self, progress: float) -> None:
        """Training progress x in [0, 1] (obstacle curriculum); tasks without a curriculum ignore it."""
