"""Fine-step reference integration of one robot: classical RK4 on the continuous rigid-body equations.

Independent of both plants it judges: it shares neither the torch simulator's substep scheme nor MuJoCo's
generalized coordinates, only the robot file (allocation matrix, mass, inertia) and the randomized parameters.
State conventions are the simulator's: CoM position and linear velocity in the world, attitude (w, x, y, z) body →
world (6-DOF) or yaw (3-DOF), angular velocity in the body frame.

    6-DOF:  ṗ = v,  v̇ = (R(q) F_b + F_ext_w) / m,  q̇ = ½ q ⊗ (0, ω),  ω̇ = I⁻¹ (τ_b + τ_ext_b − ω × I ω)
    3-DOF:  ṗ = v,  v̇ = (R(ψ) F_b + F_ext_w) / m,  ψ̇ = ω,  ω̇ = (τ + τ_ext) / I_zz

with τ_b the thrusters' torque about the geometric centre minus c × F_b (CoM offset c in the body frame). Pure
Python floats: for one body this is ~10× faster than small numpy arrays. At the default 1/2400 s step its own error
is below 1e-9 m over 60 s (RK4 is fourth order; halving the step changes the result by < 1e-10 m).
"""

from __future__ import annotations

import math

import numpy as np

from hypergnc.robots.base import RobotCfg

REFERENCE_DT = 1.0 / 2400.0  # [s]


class ReferencePlant:
    """One robot integrated by RK4 at ``dt``; ``step(cmd, duration)`` holds the thruster command (zero-order hold)."""

    def __init__(self, robot: RobotCfg, mass: float | None = None, com_b=None, thrust_scale=None,
                 ext_force_w=None, ext_torque_b=None, dt: float = REFERENCE_DT) -> None:
        self.robot = robot
        self.dof = robot.dof
        self.dt = float(dt)
        d = 3 if self.dof == 6 else 2
        self.mass = float(robot.mass if mass is None else mass)
        # The simulator scales the inertia with the mass (uniform density change); so does the twin's MJCF.
        self.inertia = [float(x) * self.mass / robot.mass for x in np.asarray(robot.inertia).reshape(-1)]
        self.com_b = [0.0] * d if com_b is None else [float(x) for x in np.asarray(com_b).reshape(-1)[:d]]
        self.thrust_scale = np.ones(robot.num_thrusters) if thrust_scale is None else \
            np.asarray(thrust_scale, dtype=np.float64).reshape(-1)
        self.ext_force_w = [0.0] * d if ext_force_w is None else \
            [float(x) for x in np.asarray(ext_force_w).reshape(-1)[:d]]
        nt = 3 if self.dof == 6 else 1
        self.ext_torque_b = [0.0] * nt if ext_torque_b is None else \
            [float(x) for x in np.asarray(ext_torque_b).reshape(-1)[:nt]]
        self.alloc = np.asarray(robot.allocation_matrix(), dtype=np.float64)
        self.pos = [0.0] * d
        self.vel = [0.0] * d
        self.omega = [0.0] * nt
        self.att: list[float] | float = [1.0, 0.0, 0.0, 0.0] if self.dof == 6 else 0.0
        self.time = 0.0

    def set_state(self, pos_w, att, lin_vel_w, ang_vel_b) -> None:
        self.pos = [float(x) for x in np.asarray(pos_w).reshape(-1)]
        self.vel = [float(x) for x in np.asarray(lin_vel_w).reshape(-1)]
        self.omega = [float(x) for x in np.asarray(ang_vel_b).reshape(-1)]
        if self.dof == 6:
            q = np.asarray(att, dtype=np.float64).reshape(-1)
            self.att = [float(x) for x in q / np.linalg.norm(q)]
        else:
            self.att = float(np.asarray(att).reshape(-1)[0])

    def state(self):
        att = np.array(self.att) if self.dof == 6 else float(self.att)
        return np.array(self.pos), att, np.array(self.vel), np.array(self.omega)

    def thrust(self, cmd) -> np.ndarray:
        """Thruster command in [0, 1] → thrust [N], with the simulator's binary / shared-supply rules."""
        c = np.clip(np.asarray(cmd, dtype=np.float64).reshape(-1), 0.0, 1.0)
        if self.robot.action_type == "binary":
            c = (c > 0.5).astype(np.float64)
            if getattr(self.robot, "shared_supply", False):
                c = c / max(c.sum(), 1.0)
        return c * self.robot.max_thrust * self.thrust_scale

    def body_wrench(self, cmd) -> tuple[list[float], list[float]]:
        w = self.alloc @ self.thrust(cmd)
        d = 3 if self.dof == 6 else 2
        f, tau = [float(x) for x in w[:d]], [float(x) for x in w[d:]]
        c = self.com_b
        if self.dof == 6:
            tau = [tau[0] - (c[1] * f[2] - c[2] * f[1]), tau[1] - (c[2] * f[0] - c[0] * f[2]),
                   tau[2] - (c[0] * f[1] - c[1] * f[0])]
        else:
            tau = [tau[0] - (c[0] * f[1] - c[1] * f[0])]
        return f, tau

    def step(self, cmd, duration: float) -> None:
        n = max(1, round(duration / self.dt))
        f, tau = self.body_wrench(cmd)
        if self.dof == 6:
            self._run_6dof(f, tau, n)
        else:
            self._run_3dof(f, tau, n)
        self.time += n * self.dt

    # ------------------------------------------------------------------ RK4
    def _run_6dof(self, f, tau, n: int) -> None:
        fx, fy, fz = f
        tx, ty, tz = (tau[i] + self.ext_torque_b[i] for i in range(3))
        ex, ey, ez = self.ext_force_w
        im = 1.0 / self.mass
        jx, jy, jz = self.inertia

        def deriv(s):
            _, _, _, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz = s
            # R(q) f for a (possibly slightly non-unit) q, via the rotation matrix of the normalized q.
            n2 = qw * qw + qx * qx + qy * qy + qz * qz
            s2 = 2.0 / n2
            r00 = 1 - s2 * (qy * qy + qz * qz)
            r01 = s2 * (qx * qy - qw * qz)
            r02 = s2 * (qx * qz + qw * qy)
            r10 = s2 * (qx * qy + qw * qz)
            r11 = 1 - s2 * (qx * qx + qz * qz)
            r12 = s2 * (qy * qz - qw * qx)
            r20 = s2 * (qx * qz - qw * qy)
            r21 = s2 * (qy * qz + qw * qx)
            r22 = 1 - s2 * (qx * qx + qy * qy)
            ax = (r00 * fx + r01 * fy + r02 * fz + ex) * im
            ay = (r10 * fx + r11 * fy + r12 * fz + ey) * im
            az = (r20 * fx + r21 * fy + r22 * fz + ez) * im
            dqw = 0.5 * (-qx * wx - qy * wy - qz * wz)
            dqx = 0.5 * (qw * wx + qy * wz - qz * wy)
            dqy = 0.5 * (qw * wy - qx * wz + qz * wx)
            dqz = 0.5 * (qw * wz + qx * wy - qy * wx)
            dwx = (tx - (wy * jz * wz - wz * jy * wy)) / jx
            dwy = (ty - (wz * jx * wx - wx * jz * wz)) / jy
            dwz = (tz - (wx * jy * wy - wy * jx * wx)) / jz
            return (vx, vy, vz, ax, ay, az, dqw, dqx, dqy, dqz, dwx, dwy, dwz)

        s = tuple(self.pos) + tuple(self.vel) + tuple(self.att) + tuple(self.omega)
        s = self._rk4(deriv, s, n, normalize=slice(6, 10))
        self.pos, self.vel, self.att, self.omega = list(s[0:3]), list(s[3:6]), list(s[6:10]), list(s[10:13])

    def _run_3dof(self, f, tau, n: int) -> None:
        fx, fy = f
        alpha = (tau[0] + self.ext_torque_b[0]) / self.inertia[-1]
        ex, ey = self.ext_force_w
        im = 1.0 / self.mass

        def deriv(s):
            _, _, vx, vy, yaw, w = s
            c, sn = math.cos(yaw), math.sin(yaw)
            return (vx, vy, (c * fx - sn * fy + ex) * im, (sn * fx + c * fy + ey) * im, w, alpha)

        s = tuple(self.pos) + tuple(self.vel) + (self.att,) + tuple(self.omega)
        s = self._rk4(deriv, s, n, normalize=None)
        self.pos, self.vel, self.att, self.omega = list(s[0:2]), list(s[2:4]), s[4], [s[5]]

    def _rk4(self, deriv, s, n: int, normalize):
        h = self.dt
        for _ in range(n):
            k1 = deriv(s)
            k2 = deriv(tuple(a + 0.5 * h * b for a, b in zip(s, k1)))
            k3 = deriv(tuple(a + 0.5 * h * b for a, b in zip(s, k2)))
            k4 = deriv(tuple(a + h * b for a, b in zip(s, k3)))
            s = tuple(a + h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4) for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4))
            if normalize is not None:
                q = s[normalize]
                inv = 1.0 / math.sqrt(sum(x * x for x in q))
                s = s[:normalize.start] + tuple(x * inv for x in q) + s[normalize.stop:]
        return s
