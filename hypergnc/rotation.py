"""Rotations in NumPy (tier 0): the one home of the flight side's quaternion and yaw helpers.

Quaternions are (w, x, y, z), unit, body → world. The torch simulator has its batched twins in
``hypergnc.sim.math`` (same formulas; ``tests/runtime/test_observation.py`` checks the heading error against the
torch tasks).
"""

from __future__ import annotations

import math

import numpy as np


def quat_mul(q: np.ndarray, p: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = q
    w2, x2, y2, z2 = p
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def quat_conj(q: np.ndarray) -> np.ndarray:
    return np.array([q[0], -q[1], -q[2], -q[3]])


def quat_rotate(q, v) -> np.ndarray:
    """Body → world."""
    w, u = q[0], np.asarray(q[1:])
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def quat_rotate_inverse(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """World → body."""
    w, u = q[0], -q[1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def rot_cols(q: np.ndarray) -> np.ndarray:
    """The first two columns of the rotation matrix of ``q`` (column-major): the 6-D attitude encoding."""
    w, x, y, z = q
    return np.array([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y),
                     2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x)])


def yaw_quat(yaw: float) -> list[float]:
    """The quaternion of a rotation by ``yaw`` about z."""
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


def quat_yaw(q) -> float:
    """The yaw (rotation about z, ZYX convention) of a quaternion."""
    w, x, y, z = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def heading_error(dof: int, att, goal_att) -> float:
    """Attitude error [rad]: |wrapped yaw difference| (3-DOF) or the rotation angle of q⁻¹⊗q_goal (6-DOF)."""
    if dof == 3:
        return abs(math.atan2(math.sin(goal_att - att), math.cos(goal_att - att)))
    q = quat_mul(quat_conj(np.asarray(att)), np.asarray(goal_att))
    return 2.0 * math.atan2(float(np.linalg.norm(q[1:])), abs(float(q[0])))
