"""Build the policy observation from a robot state and a mission, in NumPy, exactly as the torch tasks do.

State: position (world), attitude (6-DOF: quaternion w, x, y, z, body → world; 3-DOF: yaw [rad]), linear velocity
(world frame) and angular velocity (body frame). Mission: the task and its goal(s), targets or obstacles. The spec
says which slots a task fills; every other slot is zero (aligned layout). The builder writes the slots every task
has (velocity, previous action) and the encodings; the task's own NumPy writer (``TaskInfo.write_obs`` in
``hypergnc/tasks/``) fills the rest.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hypergnc.rotation import quat_conj, quat_mul, quat_rotate_inverse, rot_cols
from hypergnc.spec import PolicySpec
from hypergnc.tasks import TASKS


@dataclass
class RobotState:
    pos_w: np.ndarray  # (3,) or (2,) [m]
    att: np.ndarray | float  # quaternion (4,) w,x,y,z, or yaw [rad]
    lin_vel_w: np.ndarray  # (3,) or (2,) [m/s], world frame
    ang_vel_b: np.ndarray  # (3,) or (1,) [rad/s], body frame


@dataclass
class Mission:
    """What the robot is asked to do. Fill what the task needs; the builder says what is missing."""

    task: str
    goal_pos_w: np.ndarray | None = None  # docking, navigation, point navigation, stabilization (hold point)
    goal_att: np.ndarray | float | None = None  # docking: quaternion or yaw
    goals: list[tuple[np.ndarray, np.ndarray | float]] = field(default_factory=list)  # inspection, in order
    goal_index: int = 0  # inspection: the current goal
    target_lin_vel_b: np.ndarray | None = None  # track velocities, body frame
    target_ang_vel_b: np.ndarray | None = None
    obstacles: list[tuple[np.ndarray, float]] = field(default_factory=list)  # (centre, radius [m])


class ObservationBuilder:
    def __init__(self, spec: PolicySpec) -> None:
        self.spec = spec
        self.dof = spec.dof
        self.slots = {s.name: s for s in spec.obs_slots}
        self.task_slots = {t.name: set(t.slots) for t in spec.tasks}

    # -------------------------------------------------------------- encodings
    def _to_body(self, att, v):
        if self.dof == 6:
            return quat_rotate_inverse(np.asarray(att, dtype=np.float64), v)
        c, s = math.cos(att), math.sin(att)
        return np.array([c * v[0] + s * v[1], -s * v[0] + c * v[1]])

    def pos_obs(self, att, pos_w, goal_w) -> np.ndarray:
        err_b = self._to_body(att, np.asarray(goal_w, dtype=np.float64) - pos_w)
        if self.dof == 6:
            return err_b
        d = float(np.linalg.norm(err_b))
        unit = err_b / max(d, 1e-6) if d > 1e-6 else np.array([1.0, 0.0])
        return np.array([d, unit[0], unit[1]])

    def att_obs(self, att, goal_att) -> np.ndarray:
        if self.dof == 6:
            return rot_cols(quat_mul(quat_conj(np.asarray(att, dtype=np.float64)), np.asarray(goal_att, float)))
        err = float(goal_att) - float(att)
        return np.array([math.cos(err), math.sin(err)])

    def obstacle_obs(self, att, pos_w, obstacles) -> tuple[np.ndarray, bool]:
        k = self.spec.num_obstacles_observed
        width = self.slots["obstacles"].size // max(k, 1)  # the spec's encoding: proximity + bearing
        out = np.zeros(k * width)
        if not obstacles:
            return out, False
        rel = np.array([np.asarray(p, dtype=np.float64) - pos_w for p, _ in obstacles])
        radius = np.array([float(r) for _, r in obstacles])
        gap = np.linalg.norm(rel, axis=-1) - radius - self.spec.robot_radius
        order = np.argsort(gap, kind="stable")[:k]
        for slot, j in enumerate(order):
            prox = min(max(1.0 - gap[j] / self.spec.obstacle_range, 0.0), 1.0)
            rel_b = self._to_body(att, rel[j])
            unit = rel_b / max(float(np.linalg.norm(rel_b)), 1e-6) if prox > 0 else np.zeros_like(rel_b)
            out[slot * width : (slot + 1) * width] = np.concatenate(([prox], unit))
        return out, bool((gap < 0).any())

    # -------------------------------------------------------------- build
    def build(self, state: RobotState, mission: Mission, prev_action) -> np.ndarray:
        if mission.task not in self.task_slots:
            raise ValueError(f"mission task {mission.task!r} is not one of this policy's tasks: "
                             f"{', '.join(self.task_slots)}")
        info = TASKS.get(mission.task)
        if info is None:
            raise ValueError(f"mission task {mission.task!r} is in the bundle but unknown to this hypergnc "
                             f"(tasks: {', '.join(TASKS)})")
        obs = np.zeros(self.spec.obs_dim)
        pos = np.asarray(state.pos_w, dtype=np.float64)
        att = state.att if self.dof == 3 else np.asarray(state.att, dtype=np.float64)
        lin_b = self._to_body(att, np.asarray(state.lin_vel_w, dtype=np.float64))
        ang_b = np.asarray(state.ang_vel_b, dtype=np.float64).reshape(-1)
        self.put(obs, "vel", np.concatenate((lin_b, ang_b)))
        self.put(obs, "prev_actions", np.asarray(prev_action, dtype=np.float64))
        info.write_obs(self, obs, Frame(pos, att, lin_b, ang_b), mission, self.task_slots[mission.task])
        return obs

    def put(self, obs: np.ndarray, name: str, value: np.ndarray) -> None:
        s = self.slots[name]
        if value.shape != (s.size,):
            raise ValueError(f"slot {name}: expected {s.size} values, got {value.shape}")
        obs[s.offset : s.offset + s.size] = value


@dataclass
class Frame:
    """The state as the writers need it: position, attitude, body-frame linear and angular velocity."""

    pos: np.ndarray
    att: np.ndarray | float
    lin_b: np.ndarray
    ang_b: np.ndarray
