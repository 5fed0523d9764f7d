"""One robot in MuJoCo, with the torch simulator's state conventions: position of the centre of mass in the world,
attitude (quaternion w, x, y, z or yaw), linear velocity of the CoM in the world frame, angular velocity in the body
frame. ``step(cmd, duration)`` holds the thruster command for ``duration`` seconds (zero-order hold, as the
simulator does within one control period) and applies the external wrench through ``xfrc_applied``.
"""

from __future__ import annotations

import math

import numpy as np

from hypergnc.robots.base import RobotCfg
from hypergnc.twin.mjcf import TIMESTEP, build_mjcf


def _mujoco():
    try:
        import mujoco
    except ImportError:
        raise RuntimeError("the twin needs MuJoCo (pip install hypergnc[twin])") from None
    return mujoco


class Twin:
    def __init__(self, robot: RobotCfg, mass: float | None = None, com_b=None, thrust_scale=None,
                 ext_force_w=None, ext_torque_b=None, goals=None, obstacles=None, walls: bool = True) -> None:
        self.mj = _mujoco()
        self.robot = robot
        self.dof = robot.dof
        self.xml = build_mjcf(robot, mass, com_b, thrust_scale, goals, obstacles, walls, ext_torque_b)
        self.model = self.mj.MjModel.from_xml_string(self.xml)
        self.data = self.mj.MjData(self.model)
        self.body = self.mj.mj_name2id(self.model, self.mj.mjtObj.mjOBJ_BODY, "robot")
        self.hull = self.mj.mj_name2id(self.model, self.mj.mjtObj.mjOBJ_GEOM, "hull")
        d = 2 if self.dof == 3 else 3
        self.com_b = np.zeros(3)
        if com_b is not None:
            self.com_b[:d] = np.asarray(com_b, dtype=np.float64)[:d]
        self.ext_force_w = np.zeros(3)
        if ext_force_w is not None:
            self.ext_force_w[:d] = np.asarray(ext_force_w, dtype=np.float64)[:d]
        self.ext_torque_b = np.zeros(3)
        if ext_torque_b is not None:
            t = np.asarray(ext_torque_b, dtype=np.float64).reshape(-1)
            if self.dof == 3:
                self.ext_torque_b[2] = t[0]
            else:
                self.ext_torque_b[:] = t
        self.shared_supply = bool(getattr(robot, "shared_supply", False))
        self.time = 0.0
        self.mj.mj_forward(self.model, self.data)

    # ------------------------------------------------------------------ state
    def set_state(self, pos_w, att, lin_vel_w, ang_vel_b) -> None:
        """Set the state of the centre of mass (the simulator's convention)."""
        mj, m, dat = self.mj, self.model, self.data
        pos = np.asarray(pos_w, dtype=np.float64)
        v = np.asarray(lin_vel_w, dtype=np.float64)
        w_b = np.asarray(ang_vel_b, dtype=np.float64).reshape(-1)
        if self.dof == 3:
            yaw = float(att)
            c, s = math.cos(yaw), math.sin(yaw)
            off = np.array([c * self.com_b[0] - s * self.com_b[1], s * self.com_b[0] + c * self.com_b[1]])
            origin = pos - off
            wz = float(w_b[0])
            dat.qpos[:] = [origin[0], origin[1], yaw]
            # velocity of the origin = v_com - w x r_off
            dat.qvel[:] = [v[0] + wz * off[1], v[1] - wz * off[0], wz]
        else:
            q = np.asarray(att, dtype=np.float64)
            q = q / np.linalg.norm(q)
            rot = np.zeros(9)
            mj.mju_quat2Mat(rot, q)
            rot = rot.reshape(3, 3)
            off = rot @ self.com_b
            w_w = rot @ w_b
            dat.qpos[:3] = pos - off
            dat.qpos[3:7] = q
            dat.qvel[:3] = v - np.cross(w_w, off)  # free joint: linear velocity of the origin, world frame
            dat.qvel[3:6] = w_b  # free joint: angular velocity in the body frame
        dat.qacc[:] = 0
        mj.mj_forward(m, dat)

    def state(self):
        mj, dat = self.mj, self.data
        # After mj_step the derived quantities (xipos, xmat, cvel) are those of the step's start, not of the new
        # qpos/qvel; at high spin rates that mismatch reads as a wrong CoM velocity (1.2 m/s at 427 rad/s).
        mj.mj_kinematics(self.model, dat)
        mj.mj_comPos(self.model, dat)
        mj.mj_comVel(self.model, dat)
        vel = np.zeros(6)
        mj.mj_objectVelocity(self.model, dat, mj.mjtObj.mjOBJ_BODY, self.body, vel, 0)  # at the CoM, world axes
        com = dat.xipos[self.body].copy()
        rot = dat.xmat[self.body].reshape(3, 3)
        w_b = rot.T @ vel[:3]
        if self.dof == 3:
            return com[:2], float(dat.qpos[2]), vel[3:5].copy(), np.array([w_b[2]])
        return com, dat.xquat[self.body].copy(), vel[3:].copy(), w_b

    # ------------------------------------------------------------------ stepping
    def ctrl_from_command(self, cmd) -> np.ndarray:
        c = np.clip(np.nan_to_num(np.asarray(cmd, dtype=np.float64), nan=0.0), 0.0, 1.0)
        if self.robot.action_type == "binary":
            c = (c > 0.5).astype(np.float64)
            if self.shared_supply:
                c = c / max(c.sum(), 1.0)
        return c

    def step(self, cmd, duration: float) -> None:
        mj, m, dat = self.mj, self.model, self.data
        nt = self.robot.num_thrusters
        dat.ctrl[:nt] = self.ctrl_from_command(cmd)
        dat.ctrl[nt] = 1.0  # the body-frame disturbance torque (an actuator, see build_mjcf)
        # The world-frame disturbance force is constant: xfrc_applied (at the CoM) is exact for it.
        dat.xfrc_applied[self.body, :3] = self.ext_force_w
        n = max(1, round(duration / TIMESTEP))
        for _ in range(n):
            mj.mj_step(m, dat)
        self.time += n * TIMESTEP

    def contacts(self) -> int:
        """Contacts involving the robot's hull (obstacle or wall hits)."""
        return sum(1 for k in range(self.data.ncon) if self.hull in (self.data.contact[k].geom1,
                                                                    self.data.contact[k].geom2))
