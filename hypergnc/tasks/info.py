"""What a task is, without torch: the description every layer reads (tier 0, numpy only).

Each task file (``hypergnc/tasks/<name>.py``) defines one ``TaskInfo`` — name, embedding ranges (paper table
"Semantic Embedding"), the observation slots it fills, its metrics and how they aggregate, the paper's reference
numbers, the validation criteria a bundle must meet to fly it, the HIL end-of-phase tolerances, the mission fields a
phase needs and its NumPy observation writer — and, next to it, the torch ``Task`` that trains on it
(``@INFO.implemented_by(Cfg)``). The registry (``hypergnc.tasks.TASKS``) maps names to these descriptions; the spec,
the CLI, the runtime, the twin and the HIL harness read them from there, so a new task is one file.

Mission phases (``hypergnc.runtime.mission``): which fields a phase of a task needs follows from its slots and two
flags — ``goal_sequence`` (a list of poses visited in order, advanced when one is reached within ``reach_m`` and
``reach_rad``) and ``hold_here`` (the goal is where the phase starts and the velocity target is zero).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hypergnc.errors import ConfigError
from hypergnc.rotation import heading_error
from hypergnc.spec import EMBEDDING_DIMS

FINAL = "final"  # value at the last step of the episode
MEAN = "mean"  # mean over the steps of the episode
SUCCESS = "success"  # 1 if the episode ended with the task done, in percent when reported
PHASE_WINDOW_S = 1.0  # end-of-phase errors are the median over the phase's last second (TaskInfo.phase_result)
HIGH = (0.8, 1.0)  # the embedding range of an active dimension [paper table]


@dataclass(frozen=True)
class TaskInfo:
    name: str
    summary: str
    trained: bool
    """True: one of the paper's four training tasks; False: a zero-shot composition, never trained on."""
    embedding: dict[str, tuple[float, float]]
    """Sampling range (low, high) of each active embedding dimension; the others are 0."""
    slots: tuple[str, ...]
    """The observation slots this task fills (the aligned layout of ``hypergnc.spec.observation_slots``)."""
    metrics: dict[str, str]
    """Metric name -> FINAL, MEAN or SUCCESS (how the env aggregates the per-step values over an episode)."""
    table: tuple[str, ...] = ()
    """The metrics of the paper's results table, in its column order."""
    paper: dict[str, float] = field(default_factory=dict)
    """The paper's Int-Ball2 simulation numbers for Hyper-GNC (its results tables, Hyper-GNC row)."""
    validation: tuple[tuple[str, str, float], ...] = ()
    """(metric, "max" or "min", bound): what ``hypergnc eval`` must show for a bundle to mark the task validated —
    flight-worthy precision for these robots, not the paper's targets. The flight side refuses an unvalidated task."""
    phase_tolerance: dict[str, float] = field(default_factory=dict)
    """HIL ``mission_ok``: bounds on the end state of a mission phase (e_p [m], e_o [rad], e_v [m/s])."""
    protocol_params: tuple[str, ...] = ()
    """Config fields that belong to the evaluation protocol, not to the policy: evaluation (``hypergnc eval``,
    ``twin run``) takes them from this hypergnc's defaults, whatever the policy trained with or its spec records."""
    goal_sequence: bool = False
    hold_here: bool = False
    reach_m: float = 0.1
    reach_rad: float = math.pi / 20
    example_phase: dict[int, dict] = field(default_factory=dict)
    """A mission phase of this task per robot dof (3 or 6): the default mission and the examples use it."""
    observe: Callable | None = None
    """NumPy observation writer ``observe(builder, obs, frame, mission)`` for the task-specific slots; None: the
    standard writer (goal position/attitude, velocity error, obstacles from the mission's fields)."""
    _impl: list = field(default_factory=list, compare=False, repr=False)

    def __post_init__(self) -> None:
        bad = set(self.embedding) - set(EMBEDDING_DIMS)
        if bad:
            raise ConfigError(f"task {self.name}: unknown embedding dimension(s) {sorted(bad)}")

    # ------------------------------------------------------------ torch side
    def implemented_by(self, cfg_cls: type) -> Callable[[type], type]:
        """Class decorator binding the torch ``Task`` (and its config class) to this description."""

        def bind(cls: type) -> type:
            cls.info = self
            cls.name = self.name
            cls.slots = self.slots
            cls.metric_kinds = dict(self.metrics)
            cls.uses_obstacles = "obstacles" in self.slots
            self._impl[:] = [cls, cfg_cls]
            return cls

        return bind

    @property
    def task_cls(self) -> type:
        if not self._impl:
            raise LookupError(f"task {self.name} has no torch implementation bound")
        return self._impl[0]

    @property
    def cfg_cls(self) -> type:
        if not self._impl:
            raise LookupError(f"task {self.name} has no torch implementation bound")
        return self._impl[1]

    def cfg_from_params(self, params: dict):
        """The task's config dataclass from a spec's ``params`` (nested configs and tuples restored); unknown keys
        are an error naming them."""
        return _dataclass_from(self.cfg_cls, params, f"task {self.name} params")

    # ------------------------------------------------------------ embedding
    def embedding_range(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        lo = tuple(float(self.embedding.get(d, (0.0, 0.0))[0]) for d in EMBEDDING_DIMS)
        hi = tuple(float(self.embedding.get(d, (0.0, 0.0))[1]) for d in EMBEDDING_DIMS)
        return lo, hi

    # ------------------------------------------------------------ missions
    @property
    def mission_fields(self) -> tuple[str, ...]:
        """The fields a mission phase of this task takes (besides task, duration_s and embedding)."""
        if self.goal_sequence:
            out = ["goals"]
        else:
            out = []
            if "goal_pos" in self.slots and not self.hold_here:
                out.append("goal")
            if "goal_att" in self.slots:
                out.append("goal_att")
            if "vel_error" in self.slots and not self.hold_here:
                out += ["target_lin_vel_b", "target_ang_vel_b"]
        if "obstacles" in self.slots:
            out.append("obstacles")
        return tuple(out)

    def advance(self, mission, dof: int, pos, att, tol_m: float | None = None, tol_rad: float | None = None) -> bool:
        """A goal-sequence task steps to its next goal once the current one is reached (within ``tol_m`` and
        ``tol_rad``, default the task's own rule). True if it stepped."""
        if not self.goal_sequence or mission.goal_index >= len(mission.goals):
            return False
        tol_m = self.reach_m if tol_m is None else tol_m
        tol_rad = self.reach_rad if tol_rad is None else tol_rad
        gp, ga = mission.goals[mission.goal_index]
        if np.linalg.norm(np.asarray(gp) - np.asarray(pos)) < tol_m and heading_error(dof, att, ga) < tol_rad:
            mission.goal_index += 1
            return True
        return False

    def goal_error(self, mission, pos) -> float | None:
        """Distance [m] to the current goal (None: the task has no goal position)."""
        if self.goal_sequence and mission.goals:
            gp, _ = mission.goals[min(mission.goal_index, len(mission.goals) - 1)]
            return float(np.linalg.norm(np.asarray(gp) - pos))
        if mission.goal_pos_w is not None:
            return float(np.linalg.norm(np.asarray(mission.goal_pos_w) - pos))
        return None

    def phase_result(self, dof: int, mission, state) -> dict[str, Any]:
        """The errors at the end of a mission phase and whether ``phase_tolerance`` is met (``ok``).

        ``state`` is (pos, att, lin_vel_w, ang_vel_b), or a list of them: the phase's last ``PHASE_WINDOW_S``, and
        each error is then the median over the list. A controller on binary thrusters limit-cycles around its goal
        (the shipped platform policy swings its yaw rate by ~0.5 rad/s when docked), so one sample of that cycle
        decides pass or fail by the phase of the cycle it lands on; the median over the last second does not."""
        states = state if isinstance(state, list) else [state]
        if not states:
            raise ValueError("phase_result needs at least one state")
        rows = [self._errors(dof, mission, s) for s in states]
        out: dict[str, Any] = {"task": self.name}
        out.update({k: float(np.median([r[k] for r in rows])) for k in rows[-1]})
        if self.goal_sequence:
            out["goals_reached"] = mission.goal_index
            out["goals"] = len(mission.goals)
            out["ok"] = bool(mission.goal_index >= len(mission.goals))
            return out
        out["ok"] = bool(all(out.get(k, 0.0) <= v for k, v in self.phase_tolerance.items()))
        return out

    def _errors(self, dof: int, mission, state) -> dict[str, float]:
        pos, att, vel, rate = state
        out = {"e_v": float(np.linalg.norm(vel)), "e_w": float(np.linalg.norm(rate))}
        if not self.goal_sequence and mission.goal_pos_w is not None:
            out["e_p"] = float(np.linalg.norm(np.asarray(mission.goal_pos_w) - pos))
            if mission.goal_att is not None and "goal_att" in self.slots:
                out["e_o"] = heading_error(dof, att, mission.goal_att)
        return out

    def write_obs(self, builder, obs: np.ndarray, frame, mission, used) -> None:
        """Fill the task's slots (``used``: the bundle's slots of this task) with its NumPy writer."""
        if self.observe is not None:
            self.observe(builder, obs, frame, mission)
        else:
            write_standard_slots(self, builder, obs, frame, mission, used)

    # ------------------------------------------------------------ evaluation
    def passes(self, metrics: dict) -> bool:
        """Whether an eval result of this task meets ``validation`` (a missing or NaN metric fails)."""
        ok = True
        for metric, kind, bound in self.validation:
            v = metrics.get(metric)
            if not isinstance(v, (int, float)) or v != v:
                ok = False
            elif kind == "max":
                ok &= v <= bound
            else:
                ok &= v >= bound
        return bool(ok)


def _dataclass_from(cls, data: dict, where: str):
    import dataclasses
    import typing

    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected an object, got {data!r}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f"{where}: unknown field(s) {', '.join(unknown)}")
    hints = typing.get_type_hints(cls)
    kw = {}
    for key, value in data.items():
        kind = hints.get(key)
        if dataclasses.is_dataclass(kind):
            kw[key] = _dataclass_from(kind, value, f"{where}.{key}")
        elif isinstance(value, list):
            kw[key] = tuple(value)
        else:
            kw[key] = value
    return cls(**kw)


def write_standard_slots(info: TaskInfo, builder, obs: np.ndarray, frame, mission, used) -> None:
    """The standard NumPy writer: goal position and attitude, velocity error and obstacles from the mission, for the
    slots in ``used``. ``frame`` has ``pos``, ``att``, ``lin_b``, ``ang_b`` (the state, body-frame velocities)."""
    task = info.name
    if "goal_pos" in used:
        if mission.goal_pos_w is None:
            raise ValueError(f"{task} mission needs goal_pos_w")
        builder.put(obs, "goal_pos", builder.pos_obs(frame.att, frame.pos, mission.goal_pos_w))
    if "goal_att" in used:
        if mission.goal_att is None:
            raise ValueError(f"{task} mission needs goal_att")
        builder.put(obs, "goal_att", builder.att_obs(frame.att, mission.goal_att))
    if "vel_error" in used:
        if info.hold_here:
            target_lin, target_ang = np.zeros_like(frame.lin_b), np.zeros_like(frame.ang_b)
        else:
            if mission.target_lin_vel_b is None or mission.target_ang_vel_b is None:
                raise ValueError(f"{task} mission needs target_lin_vel_b and target_ang_vel_b")
            target_lin = np.asarray(mission.target_lin_vel_b, dtype=np.float64)
            target_ang = np.asarray(mission.target_ang_vel_b, dtype=np.float64).reshape(-1)
        builder.put(obs, "vel_error", np.concatenate((target_lin - frame.lin_b, target_ang - frame.ang_b)))
    if "obstacles" in used:
        ob, hit = builder.obstacle_obs(frame.att, frame.pos, mission.obstacles)
        builder.put(obs, "obstacles", ob)
        builder.put(obs, "collision", np.array([1.0 if hit else 0.0]))
