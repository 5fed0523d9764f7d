"""A scripted pose controller: PD on the pose error through the allocation pseudo-inverse, clipped to the thrust
limits. It proves the tasks are solvable (tests) and serves as the twin's closed-loop reference.

Force: F_b = m·(k_p·e_p − k_d·v) in the body frame; torque: τ_b = I·(k_r·θ_err − k_w·ω) with θ_err the rotation
vector of q⁻¹⊗q_goal. Thrusts: x = A⁺·w + λ·n with n the robot's strictly positive null vector and the smallest
λ ≥ 0 that makes x ≥ 0 (so x produces exactly w), then scaled down as a whole if any thruster would exceed its
maximum (the wrench direction is kept). Binary thrusters: the on/off pattern (of all 2^n) whose wrench is nearest the
wanted wrench plus the carried-over residual (a sigma-delta in wrench space), so the pulses average to the command
without the large stray torques a per-thruster threshold gives.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from hypergnc.robots.base import RobotCfg
from hypergnc.sim.math import quat_conj, quat_mul, quat_rotate_inverse, rot2d_inverse, wrap_angle


@dataclass
class PDGains:
    pos_kp: float = 0.25  # [1/s²]
    pos_kd: float = 1.0  # [1/s]
    att_kp: float = 1.0  # [1/s²]
    att_kd: float = 2.0  # [1/s]


class PoseController:
    def __init__(self, robot: RobotCfg, num_envs: int, gains: PDGains | None = None, device="cpu",
                 dtype=torch.float32) -> None:
        self.robot = robot
        self.gains = gains or PDGains()
        kw = dict(device=device, dtype=dtype)
        alloc = torch.tensor(robot.allocation_matrix(), **kw)
        self.pinv_t = torch.linalg.pinv(alloc).T.contiguous()  # (wrench_dim, n)
        self.null = torch.tensor(robot.positive_null_vector(), **kw)
        if not (self.null > 0).all():
            raise ValueError(f"robot {robot.name!r} has no strictly positive null vector; cannot allocate")
        self.inertia = torch.tensor(robot.inertia, **kw)
        self.wrench_dim = alloc.shape[0]
        self.alloc_t = alloc.T.contiguous()  # (n, wrench_dim)
        self.residual = torch.zeros(num_envs, self.wrench_dim, **kw)
        if robot.action_type == "binary":
            n = robot.num_thrusters
            if n > 12:
                raise ValueError("binary pattern search is for robots with at most 12 thrusters")
            bits = (torch.arange(2**n).unsqueeze(-1) >> torch.arange(n)) & 1
            self.patterns = bits.to(**kw)  # (2^n, n)
            self.pattern_wrench = self.patterns @ (alloc * robot.max_thrust).T  # (2^n, wrench_dim)
            # Compare forces [N] and torques [N·m] on one scale: torques divided by the body radius.
            d = 3 if robot.dof == 6 else 2
            self.metric = torch.ones(self.wrench_dim, **kw)
            self.metric[d:] = 1.0 / robot.radius

    def wrench(self, pos_w, att, lin_vel_w, ang_vel_b, goal_pos_w, goal_att) -> torch.Tensor:
        g, r = self.gains, self.robot
        if r.dof == 6:
            err_b = quat_rotate_inverse(att, goal_pos_w - pos_w)
            vel_b = quat_rotate_inverse(att, lin_vel_w)
            q = quat_mul(quat_conj(att), goal_att)
            q = q * torch.where(q[:, :1] < 0, -1.0, 1.0)
            vec = q[:, 1:]
            norm = torch.linalg.vector_norm(vec, dim=-1, keepdim=True)
            rotvec = 2.0 * torch.atan2(norm, q[:, :1]) * vec / norm.clamp_min(1e-9)
        else:
            err_b = rot2d_inverse(att, goal_pos_w - pos_w)
            vel_b = rot2d_inverse(att, lin_vel_w)
            rotvec = wrap_angle(goal_att - att).unsqueeze(-1)
        force = r.mass * (g.pos_kp * err_b - g.pos_kd * vel_b)
        torque = self.inertia * (g.att_kp * rotvec - g.att_kd * ang_vel_b)
        return torch.cat((force, torque), dim=-1)

    def allocate(self, wrench: torch.Tensor) -> torch.Tensor:
        """Wrench (N, 6 or 3) → thruster commands in [0, 1] (continuous) or {0, 1} (binary)."""
        x = wrench @ self.pinv_t
        shift = (-x / self.null).amax(dim=-1, keepdim=True).clamp_min(0.0)
        x = x + shift * self.null
        peak = x.amax(dim=-1, keepdim=True)
        x = x * (self.robot.max_thrust / peak.clamp_min(self.robot.max_thrust))
        cmd = x / self.robot.max_thrust
        if self.robot.action_type == "binary":
            applied_wanted = x @ self.alloc_t
            want = applied_wanted + self.residual
            dist = (((want.unsqueeze(1) - self.pattern_wrench) * self.metric) ** 2).sum(-1)
            best = dist.argmin(dim=-1)
            self.residual.copy_(want - self.pattern_wrench[best])
            return self.patterns[best]
        return cmd

    def __call__(self, pos_w, att, lin_vel_w, ang_vel_b, goal_pos_w, goal_att) -> torch.Tensor:
        return self.allocate(self.wrench(pos_w, att, lin_vel_w, ang_vel_b, goal_pos_w, goal_att))
