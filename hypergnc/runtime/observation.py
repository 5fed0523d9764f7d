"""Build the policy observation from a robot state and a mission, in NumPy, exactly as the torch tasks do.

State: position (world), attitude (6-DOF: quaternion w, x, y, z, body → world; 3-DOF: yaw [rad]), linear velocity
(world frame) and angular velocity (body frame). Mission: the task and its goal(s), targets or obstacles. The spec
says which slots a task fills; every other slot is zero (aligned layout).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hypergnc.spec import PolicySpec


def quat_mul(q: np.ndarray, p: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = q
    w2, x2, y2, z2 = p
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def quat_conj(q: np.ndarray) -> np.ndarray:
    return np.array([q[0], -q[1], -q[2], -q[3]])


def quat_rotate_inverse(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """World → body."""
    w, u = q[0], -q[1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def rot_cols(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q
    return np.array([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y),
                     2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x)])


def heading_error(dof: int, att, goal_att) -> float:
    """Attitude error [rad]: |wrapped yaw difference| (3-DOF) or the rotation angle of q⁻¹⊗q_goal (6-DOF)."""
    if dof == 3:
        return abs(math.atan2(math.sin(goal_att - att), math.cos(goal_att - att)))
    q = quat_mul(quat_conj(np.asarray(att)), np.asarray(goal_att))
    return 2.0 * math.atan2(float(np.linalg.norm(q[1:])), abs(float(q[0])))


INSPECTION_TOLERANCE_M = 0.1  # a goal counts as reached within this distance ...
INSPECTION_TOLERANCE_RAD = math.pi / 20  # ... and heading error (the task's own rule)


def advance_inspection(mission, dof: int, pos, att, tol_m: float = INSPECTION_TOLERANCE_M,
                       tol_rad: float = INSPECTION_TOLERANCE_RAD) -> bool:
    """Inspection: step to the next goal when the current one is reached. True if it stepped."""
    if mission.task != "inspection" or mission.goal_index >= len(mission.goals):
        return False
    gp, ga = mission.goals[mission.goal_index]
    if np.linalg.norm(np.asarray(gp) - pos) < tol_m and heading_error(dof, att, ga) < tol_rad:
        mission.goal_index += 1
        return True
    return False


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
        width = 4 if self.dof == 6 else 3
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
        used = self.task_slots[mission.task]
        obs = np.zeros(self.spec.obs_dim)
        pos = np.asarray(state.pos_w, dtype=np.float64)
        att = state.att if self.dof == 3 else np.asarray(state.att, dtype=np.float64)
        lin_b = self._to_body(att, np.asarray(state.lin_vel_w, dtype=np.float64))
        ang_b = np.asarray(state.ang_vel_b, dtype=np.float64).reshape(-1)
        self._put(obs, "vel", np.concatenate((lin_b, ang_b)))
        self._put(obs, "prev_actions", np.asarray(prev_action, dtype=np.float64))
        task = mission.task
        if task == "inspection":
            if not mission.goals:
                raise ValueError("inspection mission needs goals")
            idx = min(mission.goal_index, len(mission.goals) - 1)
            gp, ga = mission.goals[idx]
            self._put(obs, "goal_pos", self.pos_obs(att, pos, gp))
            self._put(obs, "goal_att", self.att_obs(att, ga))
            blocks = []
            for j in range(1, self.spec.num_next_goals + 1):
                k = mission.goal_index + j
                if k < len(mission.goals):
                    p, a = mission.goals[k]
                    blocks.append(np.concatenate((self.pos_obs(att, pos, p), self.att_obs(att, a))))
                else:
                    blocks.append(np.zeros(3 + (6 if self.dof == 6 else 2)))
            self._put(obs, "next_goals", np.concatenate(blocks))
            return obs
        if "goal_pos" in used:
            if mission.goal_pos_w is None:
                raise ValueError(f"{task} mission needs goal_pos_w")
            self._put(obs, "goal_pos", self.pos_obs(att, pos, mission.goal_pos_w))
        if "goal_att" in used:
            if mission.goal_att is None:
                raise ValueError(f"{task} mission needs goal_att")
            self._put(obs, "goal_att", self.att_obs(att, mission.goal_att))
        if "vel_error" in used:
            if task == "stabilization":
                self._put(obs, "vel_error", -np.concatenate((lin_b, ang_b)))
            else:
                if mission.target_lin_vel_b is None or mission.target_ang_vel_b is None:
                    raise ValueError(f"{task} mission needs target_lin_vel_b and target_ang_vel_b")
                self._put(obs, "vel_error", np.concatenate((
                    np.asarray(mission.target_lin_vel_b, dtype=np.float64) - lin_b,
                    np.asarray(mission.target_ang_vel_b, dtype=np.float64).reshape(-1) - ang_b)))
        if "obstacles" in used:
            ob, hit = self.obstacle_obs(att, pos, mission.obstacles)
            self._put(obs, "obstacles", ob)
            self._put(obs, "collision", np.array([1.0 if hit else 0.0]))
        return obs

    def _put(self, obs: np.ndarray, name: str, value: np.ndarray) -> None:
        s = self.slots[name]
        if value.shape != (s.size,):
            raise ValueError(f"slot {name}: expected {s.size} values, got {value.shape}")
        obs[s.offset : s.offset + s.size] = value
