"""Task registry (torch-free). A new task is one file here plus its line in ``_MODULES``.

Each task file holds the task's description (``INFO``, a ``TaskInfo``: embedding ranges, slots, metrics, criteria,
mission fields, the NumPy observation writer) and the torch ``Task`` that trains on it. Importing this package does
not import torch (the task files use torch lazily), so the spec, the CLI, the runtime, the twin and the HIL harness
read the descriptions from here and nothing outside this package names a task.

Training tasks (paper): docking, track_velocities, inspection, navigation_obstacles. Zero-shot composition tasks,
evaluated with a new embedding and never trained: docking_obstacles, stabilization, point_navigation.
"""

from __future__ import annotations

from hypergnc.tasks import (
    docking,
    docking_obstacles,
    inspection,
    navigation_obstacles,
    point_navigation,
    stabilization,
    track_velocities,
)
from hypergnc.tasks.info import FINAL, MEAN, PHASE_WINDOW_S, SUCCESS, TaskInfo

_MODULES = (docking, track_velocities, inspection, navigation_obstacles, docking_obstacles, stabilization,
            point_navigation)
TASKS: dict[str, TaskInfo] = {m.INFO.name: m.INFO for m in _MODULES}
"""name -> description, in the paper's order (training tasks, then zero-shot)."""
TRAINING_TASKS = tuple(name for name, info in TASKS.items() if info.trained)
ZERO_SHOT_TASKS = tuple(name for name, info in TASKS.items() if not info.trained)
POSE_TASK = next(n for n in TRAINING_TASKS if {"goal", "goal_att"} <= set(TASKS[n].mission_fields)
                 and "obstacles" not in TASKS[n].mission_fields)
"""The training task that flies to one goal pose (docking): the default of single-task training, the scripted
controller's task, and the phase the link and fuzz rigs hold."""
DEFAULT_MISSION = ("docking", "inspection", "stabilization")
"""The HIL and demo default mission: a pose, a sequence of poses, then holding still."""


def task_info(name: str) -> TaskInfo:
    """The description of a task, with the known names in the error."""
    try:
        return TASKS[name]
    except (KeyError, TypeError):
        raise KeyError(f"unknown task {name!r}; tasks: {', '.join(TASKS)}") from None


def embedding_table() -> dict[str, tuple[tuple[float, ...], tuple[float, ...]]]:
    """The paper's semantic embedding table: (low, high) per task over (pos, att, vel, brake, safe)."""
    return {name: info.embedding_range() for name, info in TASKS.items()}


def validated_tasks(eval_result: dict) -> dict[str, bool]:
    """{task: passed its ``validation`` criteria} for every task of an ``hypergnc eval --json`` result."""
    return {name: info.passes(eval_result[name]) for name, info in TASKS.items()
            if info.validation and isinstance(eval_result.get(name), dict)}


def policy_spec(robot: str, trained=TRAINING_TASKS, control_dt: float = 0.2, num_next_goals: int = 2,
                num_obstacles_observed: int = 4, obstacle_range: float = 3.0, randomization=None,
                episode_length_s: float | None = 60.0, task_cfgs: dict | None = None):
    """The PolicySpec of a policy trained on ``trained`` on ``robot`` (zero-shot tasks always listed), without torch:
    the training env (``envs.build_spec``) and the twin's Gymnasium env both build it here."""
    import dataclasses

    from hypergnc.randomization import RandomizationCfg
    from hypergnc.robots import load_robot
    from hypergnc.spec import ActionSpec, PolicySpec, TaskSpec, observation_slots

    rob = load_robot(robot)
    task_cfgs = task_cfgs or {}
    names = list(trained) + [t for t in TASKS if t not in trained]
    tasks = tuple(
        TaskSpec(name=t, embedding_low=TASKS[t].embedding_range()[0], embedding_high=TASKS[t].embedding_range()[1],
                 slots=TASKS[t].slots, trained=t in trained,
                 params=_jsonable(dataclasses.asdict(task_cfgs.get(t) or TASKS[t].cfg_cls())))
        for t in names
    )
    return PolicySpec(
        robot=rob.name, dof=rob.dof, control_dt=control_dt,
        obs_slots=observation_slots(rob.dof, rob.num_thrusters, num_next_goals, num_obstacles_observed),
        action=ActionSpec(num_thrusters=rob.num_thrusters, kind=rob.action_type, max_thrust=rob.max_thrust,
                          distribution="beta" if rob.action_type == "continuous" else "gaussian"),
        tasks=tasks, num_next_goals=num_next_goals, num_obstacles_observed=num_obstacles_observed,
        obstacle_range=obstacle_range, robot_radius=rob.radius,
        randomization=randomization if randomization is not None else RandomizationCfg(),
        episode_length_s=episode_length_s,
    )


def _jsonable(value):
    """Task config values as JSON types (tuples as lists), so that a spec read back from JSON compares equal."""
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    return value


def default_mission(dof: int) -> list[dict]:
    """``DEFAULT_MISSION`` as mission phases for a robot of ``dof`` 3 or 6."""
    return [dict(TASKS[name].example_phase[dof]) for name in DEFAULT_MISSION]


def hold_pose_phase(dof: int, goal, duration_s: float) -> dict:
    """A ``POSE_TASK`` phase that holds the pose ``goal`` (identity attitude) for ``duration_s``."""
    return {"task": POSE_TASK, "goal": list(goal), "goal_att": 0.0 if dof == 3 else [1, 0, 0, 0],
            "duration_s": duration_s}


__all__ = ["DEFAULT_MISSION", "FINAL", "MEAN", "PHASE_WINDOW_S", "POSE_TASK", "SUCCESS", "TASKS", "TRAINING_TASKS",
           "ZERO_SHOT_TASKS", "TaskInfo", "default_mission", "embedding_table", "hold_pose_phase", "policy_spec",
           "task_info", "validated_tasks"]
