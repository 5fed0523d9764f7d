"""Quaternion and frame math for batched torch tensors. Quaternions are (w, x, y, z), unit norm."""

from __future__ import annotations

import torch


def quat_mul(q: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """Hamilton product q ⊗ p. Shape: (..., 4)."""
    w1, x1, y1, z1 = q.unbind(-1)
    w2, x2, y2, z2 = p.unbind(-1)
    return torch.stack(
        (
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ),
        dim=-1,
    )


def quat_conj(q: torch.Tensor) -> torch.Tensor:
    """Conjugate (= inverse for unit quaternions). Shape: (..., 4)."""
    return torch.cat((q[..., :1], -q[..., 1:]), dim=-1)


def quat_rotate(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Rotate v by q (body → world when q is the body attitude). Shape: q (..., 4), v (..., 3)."""
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * torch.linalg.cross(u, v)
    return v + w * t + torch.linalg.cross(u, t)


def quat_rotate_inverse(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Rotate v by q⁻¹ (world → body). Shape: q (..., 4), v (..., 3)."""
    w = q[..., :1]
    u = -q[..., 1:]
    t = 2.0 * torch.linalg.cross(u, v)
    return v + w * t + torch.linalg.cross(u, t)


def quat_exp_increment(omega_b: torch.Tensor, dt: float) -> torch.Tensor:
    """Unit quaternion of a rotation by omega_b·dt (body frame): exp(½·ω·dt). Exact for constant ω.

    Uses sinc so that ω = 0 needs no special case. Shape: (..., 3) → (..., 4).
    """
    half = 0.5 * dt * torch.linalg.vector_norm(omega_b, dim=-1, keepdim=True)
    vec = omega_b * (0.5 * dt) * torch.sinc(half / torch.pi)
    return torch.cat((torch.cos(half), vec), dim=-1)


def quat_to_rot_cols(q: torch.Tensor) -> torch.Tensor:
    """First two columns of the rotation matrix of q, flattened (c1x, c1y, c1z, c2x, c2y, c2z). Shape: (..., 6).

    The 6-D orientation-error representation of the reference code (continuous, unlike Euler angles).
    """
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        (
            1 - 2 * (y * y + z * z),
            2 * (x * y + w * z),
            2 * (x * z - w * y),
            2 * (x * y - w * z),
            1 - 2 * (x * x + z * z),
            2 * (y * z + w * x),
        ),
        dim=-1,
    )


def quat_angle(q: torch.Tensor) -> torch.Tensor:
    """Rotation angle [rad] in [0, π] of a unit quaternion. Shape: (..., 4) → (...)."""
    vec = torch.linalg.vector_norm(q[..., 1:], dim=-1)
    return 2.0 * torch.atan2(vec, q[..., 0].abs())


def quat_from_euler_zyx(yaw: torch.Tensor, pitch: torch.Tensor, roll: torch.Tensor) -> torch.Tensor:
    """Quaternion of R = Rz(yaw)·Ry(pitch)·Rx(roll). Shape: (...) each → (..., 4)."""
    cy, sy = torch.cos(yaw * 0.5), torch.sin(yaw * 0.5)
    cp, sp = torch.cos(pitch * 0.5), torch.sin(pitch * 0.5)
    cr, sr = torch.cos(roll * 0.5), torch.sin(roll * 0.5)
    return torch.stack(
        (
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ),
        dim=-1,
    )


def wrap_angle(a: torch.Tensor) -> torch.Tensor:
    """Wrap angles to (−π, π]."""
    return torch.atan2(torch.sin(a), torch.cos(a))


def rot2d(theta: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Rotate 2-D vectors v by theta (body → world). Shape: theta (...), v (..., 2)."""
    c, s = torch.cos(theta), torch.sin(theta)
    return torch.stack((c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]), dim=-1)


def rot2d_inverse(theta: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Rotate 2-D vectors v by −theta (world → body)."""
    c, s = torch.cos(theta), torch.sin(theta)
    return torch.stack((c * v[..., 0] + s * v[..., 1], -s * v[..., 0] + c * v[..., 1]), dim=-1)
