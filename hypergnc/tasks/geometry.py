"""Frame helpers that let one task file serve both robots.

6-DOF: positions (n, 3), attitude a unit quaternion (n, 4) (w, x, y, z). 3-DOF: positions (n, 2), attitude a yaw
angle (n,). Observation encodings follow the reference code (6-DOF: body-frame error vectors and the 6-D rotation
representation) and the paper's table (b) for 3-DOF (distance with cos/sin bearing, cos/sin heading error).
"""

from __future__ import annotations

import math

import torch

from hypergnc.sim.math import (
    quat_angle,
    quat_conj,
    quat_from_euler_zyx,
    quat_mul,
    quat_rotate,
    quat_rotate_inverse,
    quat_to_rot_cols,
    rot2d,
    rot2d_inverse,
    wrap_angle,
)


class Geometry:
    """Dimension-specific math. ``dim`` is the position dimension, ``ang_dim`` the angular velocity dimension."""

    def __init__(self, dof: int, generator: torch.Generator, device: torch.device, dtype=torch.float32) -> None:
        if dof not in (3, 6):
            raise ValueError(f"dof must be 3 or 6, got {dof}")
        self.dof = dof
        self.dim = 3 if dof == 6 else 2
        self.ang_dim = 3 if dof == 6 else 1
        self.att_obs_dim = 6 if dof == 6 else 2
        self.pos_obs_dim = 3
        self.next_goal_obs_dim = self.pos_obs_dim + self.att_obs_dim
        self.obstacle_obs_dim = 4 if dof == 6 else 3
        self.gen = generator
        self.device = device
        self.dtype = dtype

    # -------------------------------------------------------------- sampling
    def uniform(self, *shape: int, low: float = 0.0, high: float = 1.0) -> torch.Tensor:
        u = torch.rand(*shape, generator=self.gen, device=self.device, dtype=self.dtype)
        return low + (high - low) * u

    def random_unit(self, n: int, dim: int | None = None) -> torch.Tensor:
        dim = dim or self.dim
        v = torch.randn(n, dim, generator=self.gen, device=self.device, dtype=self.dtype)
        return v / torch.linalg.vector_norm(v, dim=-1, keepdim=True).clamp_min(1e-9)

    def random_vector(self, n: int, low: float, high: float, dim: int | None = None) -> torch.Tensor:
        """|v| ~ U(low, high) along a uniformly random direction."""
        return self.random_unit(n, dim) * self.uniform(n, 1, low=low, high=high)

    def random_attitude(self, n: int) -> torch.Tensor:
        """Paper appendix: yaw U(−π, π), pitch and roll U(−π/2, π/2) (6-DOF); yaw U(−π, π) (3-DOF)."""
        yaw = self.uniform(n, low=-math.pi, high=math.pi)
        if self.dof == 3:
            return yaw
        pitch = self.uniform(n, low=-math.pi / 2, high=math.pi / 2)
        roll = self.uniform(n, low=-math.pi / 2, high=math.pi / 2)
        return quat_from_euler_zyx(yaw, pitch, roll)

    def identity_attitude(self, n: int) -> torch.Tensor:
        if self.dof == 3:
            return torch.zeros(n, device=self.device, dtype=self.dtype)
        q = torch.zeros(n, 4, device=self.device, dtype=self.dtype)
        q[:, 0] = 1.0
        return q

    # -------------------------------------------------------------- frames
    def to_body(self, att: torch.Tensor, vec_w: torch.Tensor) -> torch.Tensor:
        return quat_rotate_inverse(att, vec_w) if self.dof == 6 else rot2d_inverse(att, vec_w)

    def to_world(self, att: torch.Tensor, vec_b: torch.Tensor) -> torch.Tensor:
        return quat_rotate(att, vec_b) if self.dof == 6 else rot2d(att, vec_b)

    def heading_error(self, att: torch.Tensor, goal_att: torch.Tensor) -> torch.Tensor:
        """Angle [rad] in [0, π] between the robot attitude and the goal attitude. Shape: (n,)."""
        if self.dof == 6:
            return quat_angle(quat_mul(quat_conj(att), goal_att))
        return wrap_angle(goal_att - att).abs()

    def att_obs(self, att: torch.Tensor, goal_att: torch.Tensor) -> torch.Tensor:
        """6-DOF: rotation-matrix columns of q⁻¹⊗q_goal (n, 6); 3-DOF: cos, sin of the heading error (n, 2)."""
        if self.dof == 6:
            return quat_to_rot_cols(quat_mul(quat_conj(att), goal_att))
        err = goal_att - att
        return torch.stack((torch.cos(err), torch.sin(err)), dim=-1)

    def pos_obs(self, att: torch.Tensor, pos_w: torch.Tensor, goal_w: torch.Tensor) -> torch.Tensor:
        """6-DOF: goal − robot in the body frame (n, 3); 3-DOF: (d, cos θ, sin θ) of the body-frame bearing."""
        err_b = self.to_body(att, goal_w - pos_w)
        if self.dof == 6:
            return err_b
        d = torch.linalg.vector_norm(err_b, dim=-1, keepdim=True)
        unit = err_b / d.clamp_min(1e-6)
        # At d = 0 the bearing is undefined: report (1, 0) so the encoding stays continuous in d.
        unit = torch.where(d > 1e-6, unit, torch.tensor([1.0, 0.0], device=self.device, dtype=self.dtype))
        return torch.cat((d, unit), dim=-1)

    def obstacle_obs(self, att: torch.Tensor, rel_w: torch.Tensor, clearance: torch.Tensor,
                     obstacle_range: float) -> torch.Tensor:
        """Per obstacle: proximity max(0, 1 − clearance/range) and the body-frame bearing (unit vector, 3-D or
        cos/sin). Zero for obstacles beyond range, so the zero-filled slot of a task without obstacles means
        "nothing near". Shape: rel_w (n, k, dim), clearance (n, k) → (n, k, obstacle_obs_dim).
        """
        n, k, _ = rel_w.shape
        att_k = att.unsqueeze(1).expand(n, k, *att.shape[1:]).reshape(n * k, *att.shape[1:])
        rel_b = self.to_body(att_k, rel_w.reshape(n * k, -1)).reshape(n, k, -1)
        unit = rel_b / torch.linalg.vector_norm(rel_b, dim=-1, keepdim=True).clamp_min(1e-6)
        prox = (1.0 - clearance / obstacle_range).clamp(0.0, 1.0)
        unit = unit * (prox > 0).unsqueeze(-1)
        return torch.cat((prox.unsqueeze(-1), unit), dim=-1)
