"""Missions: a list of phases (task, goal(s), embedding, duration) flown one after the other (numpy only).

A mission file is JSON or YAML::

    phases:
      - {task: docking, goal: [1.5, 0.5], goal_att: 1.57, duration_s: 30}
      - {task: point_navigation, goal: [-1.0, -1.0], duration_s: 25}
      - {task: stabilization, duration_s: 10}          # hold where the phase starts, come to rest
      - {task: docking, goal: [0, 0], goal_att: 0, embedding: [1, 1, 0, 1, 0], duration_s: 20}

Goals are world-frame positions (2 numbers for the platform, 3 for Int-Ball2); ``goal_att`` is a yaw [rad] (3-DOF)
or a quaternion w, x, y, z (6-DOF). ``embedding`` defaults to the middle of the task's range in the spec. Inspection
takes ``goals: [{goal: [...], goal_att: ...}, ...]``; track velocities ``target_lin_vel_b`` and ``target_ang_vel_b``;
obstacle tasks ``obstacles: [{pos: [...], radius: 0.15}, ...]``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hypergnc.runtime.observation import Mission
from hypergnc.spec import PolicySpec


class MissionError(ValueError):
    pass


@dataclass
class Phase:
    mission: Mission
    duration_s: float
    embedding: tuple[float, ...] | None = None
    hold_here: bool = False  # stabilization: the goal is where the phase starts
    raw: dict = field(default_factory=dict)


def default_mission(spec: PolicySpec) -> list[dict]:
    """Docking → inspection → stabilization, the HIL issue's default, sized for the robot."""
    if spec.dof == 3:
        return [
            {"task": "docking", "goal": [1.5, 0.5], "goal_att": 1.57, "duration_s": 30},
            {"task": "inspection", "goals": [{"goal": [0.5, -1.0], "goal_att": 0.0},
                                             {"goal": [-1.0, -0.5], "goal_att": 3.14},
                                             {"goal": [-0.5, 1.0], "goal_att": -1.57}], "duration_s": 40},
            {"task": "stabilization", "duration_s": 15},
        ]
    return [
        {"task": "docking", "goal": [1.0, 0.5, -0.5], "goal_att": [1, 0, 0, 0], "duration_s": 30},
        {"task": "inspection", "goals": [{"goal": [0.5, -1.0, 0.0], "goal_att": [0.7071, 0, 0, 0.7071]},
                                         {"goal": [-1.0, -0.5, 0.5], "goal_att": [0, 0, 0, 1]},
                                         {"goal": [-0.5, 1.0, 0.0], "goal_att": [1, 0, 0, 0]}], "duration_s": 40},
        {"task": "stabilization", "duration_s": 15},
    ]


def load_mission_file(path: str | Path) -> list[dict]:
    path = Path(path)
    if not path.exists():
        raise MissionError(f"mission file {path} does not exist")
    text = path.read_text()
    try:
        if path.suffix in (".yaml", ".yml"):
            import yaml

            data = yaml.safe_load(text)
        else:
            data = json.loads(text)
    except Exception as exc:  # noqa: BLE001 - any parse error
        raise MissionError(f"{path}: cannot parse ({exc})") from None
    if isinstance(data, dict):
        data = data.get("phases")
    if not isinstance(data, list) or not data:
        raise MissionError(f"{path}: expected a non-empty list of phases (or a 'phases' key)")
    return data


def _vec(value, n: int, where: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise MissionError(f"{where}: expected {n} numbers, got {value!r}") from None
    if arr.shape != (n,) or not np.isfinite(arr).all():
        raise MissionError(f"{where}: expected {n} finite numbers, got {value!r}")
    return arr


def _att(value, spec: PolicySpec, where: str):
    if spec.dof == 3:
        try:
            return float(value)
        except (TypeError, ValueError):
            raise MissionError(f"{where}: expected a yaw angle [rad], got {value!r}") from None
    q = _vec(value, 4, where)
    n = np.linalg.norm(q)
    if n < 1e-6:
        raise MissionError(f"{where}: the quaternion has zero norm")
    return q / n


def unvalidated_reason(spec: PolicySpec, task: str, embedding=None) -> str | None:
    """Why flying ``task`` (with ``embedding``, or the task's own) is refused, or None. Only a task the bundle marks
    ``validated: true`` (it passed `hypergnc eval`, see ``hypergnc.spec.VALIDATION_CRITERIA``) flies, or a phase
    whose embedding lies inside the range of such a task (that embedding is what was shown to fly)."""
    ts = spec.task(task)
    if ts.validated:
        return None
    if embedding is not None:
        for other in spec.tasks:
            if other.validated and all(lo - 1e-9 <= e <= hi + 1e-9 for e, lo, hi in
                                       zip(embedding, other.embedding_low, other.embedding_high)):
                return None
    why = ("did not pass evaluation in this bundle (spec.json validated: false)" if ts.validated is False else
           "was never evaluated for this bundle (export it with --eval)")
    return f"task {task!r} {why}; fly it only with --allow-unvalidated"


def parse_phases(raw: list[dict], spec: PolicySpec, allow_unvalidated: bool = False) -> list[Phase]:
    from hypergnc.runtime.policy import validate_embedding

    dim = 3 if spec.dof == 6 else 2
    tasks = {t.name for t in spec.tasks}
    phases = []
    for i, p in enumerate(raw):
        where = f"mission phase {i + 1}"
        if not isinstance(p, dict):
            raise MissionError(f"{where}: expected a mapping, got {p!r}")
        task = p.get("task")
        if task not in tasks:
            raise MissionError(f"{where}: task {task!r} is not one of this policy's tasks ({', '.join(sorted(tasks))})")
        try:
            duration = float(p.get("duration_s", 0))
        except (TypeError, ValueError):
            raise MissionError(f"{where}.duration_s: not a number") from None
        if not duration > 0:
            raise MissionError(f"{where}.duration_s: must be > 0")
        m = Mission(task=task)
        slots = set(spec.task(task).slots)
        hold = task == "stabilization"
        if task == "inspection":
            goals = p.get("goals")
            if not isinstance(goals, list) or not goals:
                raise MissionError(f"{where}.goals: inspection needs a list of goals")
            m.goals = [(_vec(g.get("goal"), dim, f"{where}.goals[{k}].goal"),
                        _att(g.get("goal_att", 0.0 if dim == 2 else [1, 0, 0, 0]), spec, f"{where}.goals[{k}]"))
                       for k, g in enumerate(goals)]
        elif "goal_pos" in slots and not hold:
            m.goal_pos_w = _vec(p.get("goal"), dim, f"{where}.goal")
        if "goal_att" in slots and task != "inspection":
            m.goal_att = _att(p.get("goal_att", 0.0 if dim == 2 else [1, 0, 0, 0]), spec, f"{where}.goal_att")
        if task == "track_velocities":
            m.target_lin_vel_b = _vec(p.get("target_lin_vel_b"), dim, f"{where}.target_lin_vel_b")
            m.target_ang_vel_b = _vec(p.get("target_ang_vel_b"), 3 if dim == 3 else 1, f"{where}.target_ang_vel_b")
        if "obstacles" in slots:
            m.obstacles = [(_vec(o.get("pos"), dim, f"{where}.obstacles[{k}].pos"), float(o.get("radius", 0.15)))
                           for k, o in enumerate(p.get("obstacles", []))]
        emb = p.get("embedding")
        if emb is not None:
            try:
                emb = tuple(validate_embedding(emb))
            except ValueError as exc:
                raise MissionError(f"{where}.embedding: {exc}") from None
        refused = None if allow_unvalidated else unvalidated_reason(spec, task, emb)
        if refused:
            raise MissionError(f"{where}: {refused}")
        phases.append(Phase(m, duration, emb, hold, p))
    return phases
