"""The policy spec: the contract every layer downstream of training reads (numpy only, tier 0).

A ``PolicySpec`` says which robot a policy flies, at which control period, what each observation number means
(named, aligned slots with units and frames), what each action number means and how it is scaled, the embedding's
dimensions and each task's sampling ranges (paper Table "Semantic Embedding"), and the normalizer. It is written as
``spec.json`` beside every checkpoint and inside every bundle. Nothing downstream re-derives these facts: export
and eval read the checkpoint's spec (``hypergnc.train.evaluate.LoadedPolicy``), the runtime, the twin and the HIL
rig read the bundle's. Version 2 adds typed fields for what version 1 kept in the untyped ``extra`` (the network,
the method and iteration) and for what only ``config.yaml`` held (the domain randomization, each task's parameters);
version 1 files still read (their ``extra`` is mapped onto the typed fields).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from hypergnc.errors import UserError
from hypergnc.randomization import RandomizationCfg

SPEC_VERSION = 2
READABLE_VERSIONS = (1, 2)
NETWORK_KINDS = ("hyper", "mlp")
ACTIVATION_NAMES = ("tanh", "elu", "relu", "identity")
EMBEDDING_DIMS = ("pos", "att", "vel", "brake", "safe")


class SpecError(UserError, ValueError):
    """A spec file that is malformed or of an unknown version; the message names the field."""


def validate_embedding(e) -> np.ndarray:
    """5 finite values in [0, 1], else SpecError (a ValueError) naming the bad entry."""
    try:
        arr = np.asarray(e, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise SpecError(f"embedding must be {len(EMBEDDING_DIMS)} numbers, got {e!r}") from None
    if arr.shape != (len(EMBEDDING_DIMS),):
        raise SpecError(f"embedding must have {len(EMBEDDING_DIMS)} values {list(EMBEDDING_DIMS)}, got {arr.size}")
    for name, v in zip(EMBEDDING_DIMS, arr):
        if not math.isfinite(v):
            raise SpecError(f"embedding {name} is not finite ({v})")
        if not 0.0 <= v <= 1.0:
            raise SpecError(f"embedding {name} = {v} is outside [0, 1]")
    return arr


@dataclass(frozen=True)
class ObsSlot:
    """One named block of the observation vector."""

    name: str
    offset: int
    size: int
    unit: str
    frame: str
    description: str


@dataclass(frozen=True)
class TaskSpec:
    """A task the policy knows: its embedding sampling ranges (lo, hi) per dimension and the slots it fills."""

    name: str
    embedding_low: tuple[float, ...]
    embedding_high: tuple[float, ...]
    slots: tuple[str, ...]
    trained: bool = True  # False: a zero-shot composition task, never seen in training
    params: dict[str, Any] = field(default_factory=dict)
    """The task's configuration the policy was trained / evaluated with (its ``Cfg`` in ``hypergnc/tasks/``)."""
    validated: bool | None = None  # passed TaskInfo.validation in `hypergnc eval` (None: not evaluated at export)

    def embedding_mean(self) -> tuple[float, ...]:
        return tuple(0.5 * (lo + hi) for lo, hi in zip(self.embedding_low, self.embedding_high))

    def embedding_in_range(self, embedding) -> bool:
        """Whether ``embedding`` lies inside this task's range (each dimension, 1e-9 slack)."""
        return all(lo - 1e-9 <= e <= hi + 1e-9 for e, lo, hi in zip(embedding, self.embedding_low,
                                                                      self.embedding_high))

    def range_text(self) -> str:
        """``name [lo-hi, ...]``, for messages."""
        return f"{self.name} [" + ", ".join(f"{lo:g}-{hi:g}" for lo, hi in zip(self.embedding_low,
                                                                              self.embedding_high)) + "]"


@dataclass(frozen=True)
class ActionSpec:
    """Meaning of the action vector: one command per thruster in [0, 1]."""

    num_thrusters: int
    kind: str  # "continuous": thrust = command * max_thrust; "binary": valve open when command > threshold
    max_thrust: float  # [N]
    threshold: float = 0.5
    distribution: str = "beta"  # the training distribution: "beta" (samples in [0,1]) or "gaussian" (clipped)


@dataclass(frozen=True)
class NetworkSpec:
    """How to read ``weights.npz`` (``hypergnc.runtime.network.Network``)."""

    kind: str  # "hyper": rank-1 modulated layers with generators; "mlp": plain layers
    num_layers: int
    output: str  # "beta" (mean of the Beta head, in [0, 1]) or "gaussian" (mean, clipped to [0, 1])
    activation: str  # hidden layers
    generator_activation: str = "elu"
    head_scale: float = 1.0  # the rank-1 heads' scale s


@dataclass(frozen=True)
class PolicySpec:
    robot: str
    dof: int
    control_dt: float  # [s]
    obs_slots: tuple[ObsSlot, ...]
    action: ActionSpec
    tasks: tuple[TaskSpec, ...]
    embedding_dims: tuple[str, ...] = EMBEDDING_DIMS
    num_next_goals: int = 2
    num_obstacles_observed: int = 4
    obstacle_range: float = 3.0  # [m] proximity encoding range, see tasks/obstacles.py
    robot_radius: float = 0.0  # [m] collision radius (obstacle clearance is measured from it)
    normalizer: dict[str, list[float]] | None = None  # {"mean": [...], "std": [...]} of the policy observation
    normalizer_eps: float | None = None  # (x - mean) / (std + eps)
    network: NetworkSpec | None = None  # exported bundles: the actor
    method: str | None = None  # the training method (hypergnc, mtrl, ...)
    iteration: int | None = None  # the checkpoint's PPO iteration
    randomization: RandomizationCfg | None = None  # the domain randomization it was trained with
    episode_length_s: float | None = None  # [s] the episode length it was trained and evaluated with
    version: int = SPEC_VERSION
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def obs_dim(self) -> int:
        return sum(s.size for s in self.obs_slots)

    def slot(self, name: str) -> ObsSlot:
        for s in self.obs_slots:
            if s.name == name:
                return s
        raise KeyError(f"no observation slot {name!r}; slots: {', '.join(s.name for s in self.obs_slots)}")

    def task(self, name: str) -> TaskSpec:
        for t in self.tasks:
            if t.name == name:
                return t
        raise KeyError(f"unknown task {name!r}; tasks: {', '.join(t.name for t in self.tasks)}")

    @property
    def trained_tasks(self) -> tuple[str, ...]:
        return tuple(t.name for t in self.tasks if t.trained)

    # ----------------------------------------------------------------- JSON
    def to_dict(self) -> dict:
        return asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    def save(self, path) -> None:
        with open(path, "w") as fh:
            fh.write(self.to_json())

    @classmethod
    def from_dict(cls, data: Any) -> PolicySpec:
        if not isinstance(data, dict):
            raise SpecError("spec: expected a JSON object at the top level")
        version = _get(data, "version", int, "spec")
        if version not in READABLE_VERSIONS:
            raise SpecError(f"spec.version: unknown format version {version} (this hypergnc reads "
                            f"{', '.join(map(str, READABLE_VERSIONS))})")
        slots = []
        offset = 0
        for i, s in enumerate(_get(data, "obs_slots", list, "spec")):
            where = f"spec.obs_slots[{i}]"
            slot = ObsSlot(
                name=_get(s, "name", str, where),
                offset=_get(s, "offset", int, where),
                size=_get(s, "size", int, where),
                unit=_get(s, "unit", str, where),
                frame=_get(s, "frame", str, where),
                description=_get(s, "description", str, where),
            )
            if slot.offset != offset or slot.size < 1:
                raise SpecError(f"{where}.offset: slots must be contiguous (expected offset {offset})")
            offset += slot.size
            slots.append(slot)
        a = _get(data, "action", dict, "spec")
        action = ActionSpec(
            num_thrusters=_get(a, "num_thrusters", int, "spec.action"),
            kind=_get(a, "kind", str, "spec.action"),
            max_thrust=float(_get(a, "max_thrust", (int, float), "spec.action")),
            threshold=float(_get(a, "threshold", (int, float), "spec.action")),
            distribution=_get(a, "distribution", str, "spec.action"),
        )
        if action.kind not in ("continuous", "binary"):
            raise SpecError(f"spec.action.kind: must be 'continuous' or 'binary', got {action.kind!r}")
        if not 0.0 < action.threshold < 1.0:
            raise SpecError(f"spec.action.threshold: must be in (0, 1) (a valve opens above it), "
                            f"got {action.threshold}")
        if not (math.isfinite(action.max_thrust) and action.max_thrust > 0):
            raise SpecError(f"spec.action.max_thrust: must be a positive number [N], got {action.max_thrust}")
        dims = tuple(_get(data, "embedding_dims", list, "spec"))
        tasks = []
        for i, t in enumerate(_get(data, "tasks", list, "spec")):
            where = f"spec.tasks[{i}]"
            lo = tuple(float(x) for x in _get(t, "embedding_low", list, where))
            hi = tuple(float(x) for x in _get(t, "embedding_high", list, where))
            if len(lo) != len(dims) or len(hi) != len(dims):
                raise SpecError(f"{where}.embedding_low/high: need {len(dims)} values")
            params = t.get("params", {})
            if not isinstance(params, dict):
                raise SpecError(f"{where}.params: expected an object")
            tasks.append(TaskSpec(name=_get(t, "name", str, where), embedding_low=lo, embedding_high=hi,
                                  slots=tuple(_get(t, "slots", list, where)), trained=bool(t.get("trained", True)),
                                  params=params, validated=_optional_bool(t, "validated", where)))
        control_dt = float(_get(data, "control_dt", (int, float), "spec"))
        if not (math.isfinite(control_dt) and 0.0 < control_dt <= 10.0):
            raise SpecError(f"spec.control_dt: must be a control period in (0, 10] s, got {control_dt}")
        dof = _get(data, "dof", int, "spec")
        if dof not in (3, 6):
            raise SpecError(f"spec.dof: must be 3 or 6, got {dof}")
        norm = data.get("normalizer")
        if norm is not None:
            for key in ("mean", "std"):
                values = _get(norm, key, list, "spec.normalizer")
                if len(values) != offset:
                    raise SpecError(f"spec.normalizer.{key}: {len(values)} values for an observation of {offset}")
        extra = data.get("extra", {}) or {}
        if not isinstance(extra, dict):
            raise SpecError("spec.extra: expected an object")
        extra = dict(extra)
        if version == 1:  # typed in version 2
            for key in ("network", "method", "iteration", "normalizer_eps"):
                if key in extra and key not in data:
                    data = dict(data, **{key: extra.pop(key)})
        return cls(
            robot=_get(data, "robot", str, "spec"),
            dof=dof,
            control_dt=control_dt,
            obs_slots=tuple(slots),
            action=action,
            tasks=tuple(tasks),
            embedding_dims=dims,
            num_next_goals=_get(data, "num_next_goals", int, "spec"),
            num_obstacles_observed=_get(data, "num_obstacles_observed", int, "spec"),
            obstacle_range=float(_get(data, "obstacle_range", (int, float), "spec")),
            robot_radius=float(_get(data, "robot_radius", (int, float), "spec")),
            normalizer=norm,
            normalizer_eps=_optional_number(data, "normalizer_eps", "spec"),
            network=_network(data.get("network")),
            method=_optional(data, "method", str, "spec"),
            iteration=_optional(data, "iteration", int, "spec"),
            randomization=_randomization(data.get("randomization")),
            episode_length_s=_optional_number(data, "episode_length_s", "spec"),
            version=SPEC_VERSION,  # read into today's format (version 1's extra is mapped above)
            extra=extra,
        )

    @classmethod
    def from_json(cls, text: str) -> PolicySpec:
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise SpecError(f"spec: not valid JSON ({exc})") from None
        return cls.from_dict(data)

    @classmethod
    def load(cls, path) -> PolicySpec:
        with open(path) as fh:
            return cls.from_json(fh.read())


def _optional(data: dict, key: str, kind, where: str):
    return None if data.get(key) is None else _get(data, key, kind, where)


def _optional_number(data: dict, key: str, where: str) -> float | None:
    value = _optional(data, key, (int, float), where)
    if value is not None and not math.isfinite(value):
        raise SpecError(f"{where}.{key}: must be finite, got {value}")
    return None if value is None else float(value)


def _network(data) -> NetworkSpec | None:
    if data is None:
        return None
    where = "spec.network"
    kind = _get(data, "kind", str, where)
    if kind not in NETWORK_KINDS:
        raise SpecError(f"{where}.kind: must be one of {', '.join(NETWORK_KINDS)}, got {kind!r}")
    output = _get(data, "output", str, where)
    if output not in ("beta", "gaussian"):
        raise SpecError(f"{where}.output: must be 'beta' or 'gaussian', got {output!r}")
    acts = {}
    for key in ("activation", "generator_activation"):
        acts[key] = data.get(key, "elu") if key == "generator_activation" else _get(data, key, str, where)
        if acts[key] not in ACTIVATION_NAMES:
            raise SpecError(f"{where}.{key}: must be one of {', '.join(ACTIVATION_NAMES)}, got {acts[key]!r}")
    num_layers = _get(data, "num_layers", int, where)
    if num_layers < 1:
        raise SpecError(f"{where}.num_layers: must be >= 1, got {num_layers}")
    scale = _optional_number(data, "head_scale", where)
    return NetworkSpec(kind, num_layers, output, acts["activation"], acts["generator_activation"],
                       1.0 if scale is None else scale)


def _randomization(data) -> RandomizationCfg | None:
    if data is None:
        return None
    where = "spec.randomization"
    if not isinstance(data, dict):
        raise SpecError(f"{where}: expected an object")
    fields = RandomizationCfg.__dataclass_fields__
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise SpecError(f"{where}: unknown field(s) {', '.join(unknown)} (known: {', '.join(fields)})")
    values = {k: _optional_number(data, k, where) for k in data}
    cfg = RandomizationCfg(**{k: v for k, v in values.items() if v is not None})
    try:
        cfg.validate()
    except ValueError as exc:
        raise SpecError(f"spec.{exc}") from None
    return cfg


def _optional_bool(data: dict, key: str, where: str) -> bool | None:
    value = data.get(key)
    if value is not None and not isinstance(value, bool):
        raise SpecError(f"{where}.{key}: expected true, false or null, got {value!r}")
    return value


def _get(data: Any, key: str, kind, where: str):
    if not isinstance(data, dict):
        raise SpecError(f"{where}: expected an object")
    if key not in data:
        raise SpecError(f"{where}.{key}: missing")
    value = data[key]
    if isinstance(value, bool) and kind is not bool:
        raise SpecError(f"{where}.{key}: expected {_kind_name(kind)}, got a boolean")
    if not isinstance(value, kind):
        raise SpecError(f"{where}.{key}: expected {_kind_name(kind)}, got {type(value).__name__}")
    return value


def _kind_name(kind) -> str:
    if isinstance(kind, tuple):
        return " or ".join(k.__name__ for k in kind)
    return kind.__name__


# ----------------------------------------------------------------------------- layouts
def observation_slots(dof: int, num_thrusters: int = 8, num_next_goals: int = 2,
                      num_obstacles: int = 4) -> tuple[ObsSlot, ...]:
    """The aligned observation layout of a robot (DESIGN: a task fills the slots it uses, the rest are zero).

    6-DOF (Int-Ball2) and 3-DOF (Floating Platform, paper observation table (b)) use the same slot names.
    """
    if dof == 6:
        rows = [
            ("vel", 6, "m/s, rad/s", "body", "linear velocity (3) then angular velocity (3), body frame"),
            ("goal_pos", 3, "m", "body", "goal position minus robot position, rotated into the body frame"),
            ("goal_att", 6, "1", "body",
             "first two columns of the rotation matrix of q^-1 (x) q_goal (column-major)"),
            ("vel_error", 6, "m/s, rad/s", "body", "target minus current linear (3) and angular (3) velocity"),
            ("next_goals", 9 * num_next_goals, "m, 1", "body",
             "per subsequent inspection goal: position error (3) and attitude error (6) as goal_pos/goal_att"),
            ("obstacles", 4 * num_obstacles, "1", "body",
             "nearest obstacles first: proximity max(0, 1 - clearance/range), bearing unit vector (3)"),
            ("collision", 1, "1", "-", "1 while the robot touches an obstacle"),
            ("prev_actions", num_thrusters, "1", "-", "previous thruster command in [0, 1]"),
        ]
    elif dof == 3:
        rows = [
            ("vel", 3, "m/s, rad/s", "body", "linear velocity vx, vy (body frame) and yaw rate"),
            ("goal_pos", 3, "m, 1", "body", "distance d to the goal, cos and sin of its bearing in the body frame"),
            ("goal_att", 2, "1", "-", "cos and sin of goal heading minus robot heading"),
            ("vel_error", 3, "m/s, rad/s", "body", "target minus current vx, vy (body frame) and yaw rate"),
            ("next_goals", 5 * num_next_goals, "m, 1", "body",
             "per subsequent inspection goal: d, cos/sin bearing, cos/sin heading error"),
            ("obstacles", 3 * num_obstacles, "1", "body",
             "nearest obstacles first: proximity max(0, 1 - clearance/range), cos and sin of the bearing"),
            ("collision", 1, "1", "-", "1 while the robot touches an obstacle"),
            ("prev_actions", num_thrusters, "1", "-", "previous thruster command in [0, 1]"),
        ]
    else:
        raise SpecError(f"dof must be 3 or 6, got {dof}")
    slots, offset = [], 0
    for name, size, unit, frame, desc in rows:
        slots.append(ObsSlot(name, offset, size, unit, frame, desc))
        offset += size
    return tuple(slots)
