"""Batched rigid-body dynamics of thruster-driven robots in torch (CPU or CUDA).

Two bodies share one interface:

- ``dof = 6``: free flyer. State ``pos_w`` (N, 3) [m] of the centre of mass, ``quat_w`` (N, 4) (w, x, y, z) body →
  world, ``lin_vel_w`` (N, 3) [m/s], ``ang_vel_b`` (N, 3) [rad/s] in the body frame.
- ``dof = 3``: air-bearing planar body. ``pos_w`` (N, 2), ``yaw`` (N,) [rad], ``lin_vel_w`` (N, 2), ``ang_vel_b``
  (N, 1) (about z).

One call of ``step(actions)`` is one control period: the thruster command (N, num_thrusters) in [0, 1] is held
(zero-order hold) over ``substeps = control_dt / physics_dt`` physics steps. Integration per physics step: rotation
by an explicit midpoint step of Euler's equations I·ω̇ = τ − ω × Iω and the exponential map of the midpoint rate for
the attitude (the quaternion stays unit by construction; it is renormalized once per control step against
round-off); translation along that same rotation path in closed form — the body-fixed thrust turns with the body,
and the velocity and position increments are the exact first and second integrals of the turning force (exact for
a constant rate at any rate × dt, second order overall; world-frame forces are integrated exactly). Thrust acts
through the robot's allocation matrix about the geometric centre; a CoM offset c (body frame) turns that into the
torque about the CoM, τ_com = τ_geo − c × F. Accuracy against a fine-step RK4 reference: ``docs/results.md``.

Non-finite commands are replaced by zero thrust and counted in ``nonfinite_actions`` (a tensor, no host sync).
With ``SimCfg.compile`` the substep loop is fused by ``torch.compile`` into one kernel (2-5× faster on the CPU).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import torch

from hypergnc.randomization import RandomizationCfg, draw_parameters, noisy_command
from hypergnc.robots.base import RobotCfg


@dataclass
class SimCfg:
    """Timing and numerics of the simulator."""

    control_dt: float = 0.2
    """Control period [s]: 5 Hz, as the paper's Isaac Lab setup (1/60 s physics, decimation 12) [ref]."""
    physics_dt: float = 1.0 / 60.0
    """Physics step [s]; control_dt must be an integer multiple of it."""
    compile: bool = False
    """Fuse the substep loop with torch.compile (first call compiles, ~10-40 s)."""

    @property
    def substeps(self) -> int:
        n = round(self.control_dt / self.physics_dt)
        if n < 1 or abs(n * self.physics_dt - self.control_dt) > 1e-9:
            raise ValueError(
                f"sim.control_dt ({self.control_dt}) must be an integer multiple of sim.physics_dt ({self.physics_dt})"
            )
        return n


def _rotate(qw, qx, qy, qz, vx, vy, vz):
    """R(q) v component by component (v + w t + u x t, t = 2 u x v)."""
    t1 = 2.0 * (qy * vz - qz * vy)
    t2 = 2.0 * (qz * vx - qx * vz)
    t3 = 2.0 * (qx * vy - qy * vx)
    return vx + qw * t1 + (qy * t3 - qz * t2), vy + qw * t2 + (qz * t1 - qx * t3), vz + qw * t3 + (qx * t2 - qy * t1)


def _integrate_6dof(pos, quat, vel, omega, force_b, torque_b, ext_force_w, ext_torque_b, inv_mass, inertia,
                    inv_inertia, dt: float, substeps: int):
    """Integrate ``substeps`` physics steps with a constant body wrench. Pure function (compile-friendly).

    Written component by component on (N,) tensors: torch.compile fuses the whole loop into one vectorized kernel,
    and even eager torch runs it ~1.8x faster than the (N, 3)-vector form (fewer, larger element-wise ops).
    """
    px, py, pz = pos.unbind(-1)
    qw, qx, qy, qz = quat.unbind(-1)
    vx, vy, vz = vel.unbind(-1)
    wx, wy, wz = omega.unbind(-1)
    fx, fy, fz = force_b.unbind(-1)
    ex, ey, ez = ext_force_w.unbind(-1)
    tx, ty, tz = (torque_b + ext_torque_b).unbind(-1)
    im = inv_mass[:, 0]
    jx, jy, jz = inertia.unbind(-1)
    ijx, ijy, ijz = inv_inertia.unbind(-1)
    # Euler's equations for principal axes: w_dot_x = tau_x / Ix - (Iz - Iy) / Ix * wy * wz (and cyclic).
    ux, uy, uz = tx * ijx, ty * ijy, tz * ijz
    kx, ky, kz = (jz - jy) * ijx, (jx - jz) * ijy, (jy - jx) * ijz
    h = 0.5 * dt
    hdt = h * dt
    dt3, dt4 = dt ** 3, dt ** 4
    # World-frame external force: constant, so its velocity / position increments are exact.
    evx, evy, evz = ex * im * dt, ey * im * dt, ez * im * dt
    # World acceleration from the body force, carried from step to step along the exact rotation path (below).
    ax, ay, az = _rotate(qw, qx, qy, qz, fx * im, fy * im, fz * im)
    for _ in range(substeps):
        # Euler's equations, explicit midpoint.
        mx = wx + (ux - kx * wy * wz) * h
        my = wy + (uy - ky * wz * wx) * h
        mz = wz + (uz - kz * wx * wy) * h
        # Over the step the attitude follows R(s) = R(q) exp([w_mid]x s), so the body force turns about the world
        # axis w_w = R(q) w_mid. With a the world acceleration from the body force at the start of the step, the
        # velocity and position increments are the first and second integrals of exp([w_w]x s) a:
        #   dv = dt a + A (w_w x a) + B (w_w x (w_w x a)),  dp = v dt + dt²/2 a + B (w_w x a) + C (w_w x (w_w x a))
        # with A = dt² sinc²(θ/2) / 2, B = dt³ (θ - sin θ)/θ³, C = dt⁴ (θ²/2 - 1 + cos θ)/θ⁴, θ = |w_mid| dt, and
        # a at the end of the step is a + dt sinc(θ/2) cos(θ/2) (w_w x a) + A (w_w x (w_w x a)). Exact for any spin
        # rate along that path (no aliasing at high rate x dt); second order overall through w_mid.
        theta2 = (mx * mx + my * my + mz * mz) * (dt * dt)
        inv_theta = torch.rsqrt(theta2 + 1e-30)
        half_angle = 0.5 * theta2 * inv_theta
        c = torch.cos(half_angle)
        sin_h = torch.sin(half_angle)
        # One small-angle branch for the three ratios that are 0/0 at θ = 0 (Taylor series to θ⁶, < 1e-8 relative
        # at the θ² = 0.25 switch, so float32 sees no seam); the closed forms above it.
        small = theta2 < 0.25
        q2 = theta2 * 0.25
        sinc_h = torch.where(small, 1.0 - q2 * (1.0 / 6.0 - q2 * (1.0 / 120.0 - q2 / 5040.0)), 2.0 * sin_h * inv_theta)
        inv_t2 = inv_theta * inv_theta
        coef_b = torch.where(small, 1.0 / 6.0 - theta2 * (1.0 / 120.0 - theta2 * (1.0 / 5040.0 - theta2 / 362880.0)),
                             (theta2 * inv_theta - 2.0 * sin_h * c) * inv_t2 * inv_theta) * dt3
        coef_c = torch.where(small, 1.0 / 24.0 - theta2 * (1.0 / 720.0 - theta2 * (1.0 / 40320.0 - theta2 / 3628800.0)),
                             (0.5 * theta2 - 2.0 * sin_h * sin_h) * inv_t2 * inv_t2) * dt4
        s = h * sinc_h
        coef_a = hdt * sinc_h * sinc_h
        coef_d = dt * sinc_h * c
        rx, ry, rz = _rotate(qw, qx, qy, qz, mx, my, mz)
        c1x = ry * az - rz * ay
        c1y = rz * ax - rx * az
        c1z = rx * ay - ry * ax
        c2x = ry * c1z - rz * c1y
        c2y = rz * c1x - rx * c1z
        c2z = rx * c1y - ry * c1x
        px = px + vx * dt + hdt * ax + coef_b * c1x + coef_c * c2x + evx * h
        py = py + vy * dt + hdt * ay + coef_b * c1y + coef_c * c2y + evy * h
        pz = pz + vz * dt + hdt * az + coef_b * c1z + coef_c * c2z + evz * h
        vx = vx + dt * ax + coef_a * c1x + coef_b * c2x + evx
        vy = vy + dt * ay + coef_a * c1y + coef_b * c2y + evy
        vz = vz + dt * az + coef_a * c1z + coef_b * c2z + evz
        ax = ax + coef_d * c1x + coef_a * c2x
        ay = ay + coef_d * c1y + coef_a * c2y
        az = az + coef_d * c1z + coef_a * c2z
        # Attitude: q <- q (x) exp(1/2 w_mid dt); sinc avoids a special case at w = 0.
        bx, by, bz = mx * s, my * s, mz * s
        qw, qx, qy, qz = (
            qw * c - qx * bx - qy * by - qz * bz,
            qw * bx + qx * c + qy * bz - qz * by,
            qw * by - qx * bz + qy * c + qz * bx,
            qw * bz + qx * by - qy * bx + qz * c,
        )
        wx = wx + (ux - kx * my * mz) * dt
        wy = wy + (uy - ky * mz * mx) * dt
        wz = wz + (uz - kz * mx * my) * dt
    inv_norm = torch.rsqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    return (
        torch.stack((px, py, pz), dim=-1),
        torch.stack((qw * inv_norm, qx * inv_norm, qy * inv_norm, qz * inv_norm), dim=-1),
        torch.stack((vx, vy, vz), dim=-1),
        torch.stack((wx, wy, wz), dim=-1),
    )


def _integrate_3dof(pos, yaw, vel, omega, force_b, torque_b, ext_force_w, ext_torque_b, inv_mass, inertia,
                    inv_inertia, dt: float, substeps: int):
    """Planar counterpart of ``_integrate_6dof``; yaw (N,), omega (N, 1)."""
    px, py = pos.unbind(-1)
    vx, vy = vel.unbind(-1)
    fx, fy = force_b.unbind(-1)
    ex, ey = ext_force_w.unbind(-1)
    im = inv_mass[:, 0]
    w = omega[:, 0]
    alpha = (torque_b[:, 0] + ext_torque_b[:, 0]) * inv_inertia[:, 0]
    h = 0.5 * dt
    dt2 = dt * dt
    evx, evy = ex * im * dt, ey * im * dt
    # World acceleration from the body force, carried along the exact rotation path (as in _integrate_6dof).
    c, s = torch.cos(yaw), torch.sin(yaw)
    ax = (c * fx - s * fy) * im
    ay = (s * fx + c * fy) * im
    for _ in range(substeps):
        # The rotation is exact (constant torque): the yaw advances by θ = (w + α dt/2) dt. Along the constant-rate
        # path with that advance, a(s) = R(θ s/dt) a, whose integrals are, with J the 90° rotation,
        #   dv = dt (S a + K J a),  dp = v dt + dt² (P a + Q J a),
        #   S = sin θ / θ, K = (1 - cos θ) / θ, P = (1 - cos θ) / θ², Q = (θ - sin θ) / θ²:
        # exact for zero torque at any rate, second order otherwise. Series below |θ| = 0.5 (0/0 at θ = 0).
        theta = (w + alpha * h) * dt
        yaw = yaw + theta
        w = w + alpha * dt
        t2 = theta * theta
        ct, st = torch.cos(theta), torch.sin(theta)
        small = t2 < 0.25
        inv_t = 1.0 / torch.where(small, torch.ones_like(theta), theta)
        cs = torch.where(small, 1.0 - t2 * (1.0 / 6.0 - t2 * (1.0 / 120.0 - t2 / 5040.0)), st * inv_t)
        ck = torch.where(small, theta * (0.5 - t2 * (1.0 / 24.0 - t2 * (1.0 / 720.0 - t2 / 40320.0))),
                         (1.0 - ct) * inv_t)
        cp = torch.where(small, 0.5 - t2 * (1.0 / 24.0 - t2 * (1.0 / 720.0 - t2 / 40320.0)), (1.0 - ct) * inv_t * inv_t)
        cq = torch.where(small, theta * (1.0 / 6.0 - t2 * (1.0 / 120.0 - t2 * (1.0 / 5040.0 - t2 / 362880.0))),
                         (theta - st) * inv_t * inv_t)
        px = px + vx * dt + dt2 * (cp * ax - cq * ay) + evx * h
        py = py + vy * dt + dt2 * (cp * ay + cq * ax) + evy * h
        vx = vx + dt * (cs * ax - ck * ay) + evx
        vy = vy + dt * (cs * ay + ck * ax) + evy
        ax, ay = ct * ax - st * ay, st * ax + ct * ay
    yaw = torch.atan2(torch.sin(yaw), torch.cos(yaw))
    return torch.stack((px, py), dim=-1), yaw, torch.stack((vx, vy), dim=-1), w.unsqueeze(-1)


class _TorchDraws:
    """``randomization.Draws`` from the simulator's generator, on its device and dtype."""

    def __init__(self, sim: RigidBodySim) -> None:
        self.sim = sim

    def uniform(self, k: int, n: int) -> torch.Tensor:
        return self.sim._uniform(k, n)

    def normal(self, k: int, n: int) -> torch.Tensor:
        s = self.sim
        return torch.randn(k, n, generator=s.generator, device=s.device, dtype=s.dtype)

    def coin(self, k: int) -> torch.Tensor:
        return torch.where(self.sim._uniform(k, 1) < 0.5, -1.0, 1.0)

    def unit(self, v: torch.Tensor) -> torch.Tensor:
        return v / torch.linalg.vector_norm(v, dim=-1, keepdim=True).clamp_min(1e-9)


class RigidBodySim:
    """N independent copies of one robot. All tensors live on ``device``; nothing in ``step`` syncs with the host."""

    def __init__(
        self,
        robot: RobotCfg,
        num_envs: int,
        cfg: SimCfg | None = None,
        randomization: RandomizationCfg | None = None,
        device: str | torch.device = "cpu",
        seed: int = 0,
        dtype: torch.dtype = torch.float32,
    ) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.robot = robot
        self.num_envs = num_envs
        self.cfg = cfg or SimCfg()
        self.substeps = self.cfg.substeps
        self.dr = randomization or RandomizationCfg()
        self.dr.validate()
        self.device = torch.device(device)
        self.dtype = dtype
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(seed)
        self.dof = robot.dof
        self.num_thrusters = robot.num_thrusters
        n, d = num_envs, (3 if self.dof == 6 else 2)
        kw = dict(device=self.device, dtype=dtype)
        alloc = torch.tensor(robot.allocation_matrix(), **kw)
        self._alloc_force_t = alloc[:d].T.contiguous()  # (num_thrusters, d)
        self._alloc_torque_t = alloc[d:].T.contiguous()  # (num_thrusters, 3 or 1)
        self._thruster_dir_b = torch.tensor(robot.thruster_dir_b, **kw)  # (num_thrusters, d)
        self._nominal_inertia = torch.tensor(robot.inertia, **kw)
        # State.
        self.pos_w = torch.zeros(n, d, **kw)
        self.lin_vel_w = torch.zeros(n, d, **kw)
        if self.dof == 6:
            self.quat_w = torch.zeros(n, 4, **kw)
            self.quat_w[:, 0] = 1.0
            self.ang_vel_b = torch.zeros(n, 3, **kw)
        else:
            self.yaw = torch.zeros(n, **kw)
            self.ang_vel_b = torch.zeros(n, 1, **kw)
        # Per-env physical parameters (domain randomization).
        self.mass = torch.full((n, 1), robot.mass, **kw)
        self.inertia = self._nominal_inertia.expand(n, -1).clone()
        self.com_offset_b = torch.zeros(n, d, **kw)
        self.ext_force_w = torch.zeros(n, d, **kw)
        self.ext_torque_b = torch.zeros(n, 3 if self.dof == 6 else 1, **kw)
        self.thrust_scale = torch.ones(n, self.num_thrusters, **kw)
        # Diagnostics and last applied thrust [N].
        self.nonfinite_actions = torch.zeros((), dtype=torch.int64, device=self.device)
        self.thrust = torch.zeros(n, self.num_thrusters, **kw)
        integrate = _integrate_6dof if self.dof == 6 else _integrate_3dof
        if self.cfg.compile:
            try:
                integrate = torch.compile(integrate, dynamic=False, fullgraph=True)
            except Exception as exc:  # pragma: no cover - depends on the toolchain
                warnings.warn(f"torch.compile unavailable ({exc}); using the eager simulator", stacklevel=2)
        self._integrate = integrate

    # ------------------------------------------------------------------ state
    @property
    def all_envs(self) -> torch.Tensor:
        return torch.ones(self.num_envs, dtype=torch.bool, device=self.device)

    def set_state(self, mask: torch.Tensor, pos_w=None, quat_w=None, yaw=None, lin_vel_w=None, ang_vel_b=None) -> None:
        """Overwrite the state of the envs where ``mask`` (N,) is true; None leaves a field unchanged."""
        m = mask.unsqueeze(-1)
        if pos_w is not None:
            self.pos_w.copy_(torch.where(m, pos_w, self.pos_w))
        if lin_vel_w is not None:
            self.lin_vel_w.copy_(torch.where(m, lin_vel_w, self.lin_vel_w))
        if ang_vel_b is not None:
            self.ang_vel_b.copy_(torch.where(m, ang_vel_b, self.ang_vel_b))
        if quat_w is not None:
            if self.dof != 6:
                raise ValueError("quat_w is for 6-DOF robots; use yaw for 3-DOF")
            self.quat_w.copy_(torch.where(m, quat_w, self.quat_w))
        if yaw is not None:
            if self.dof != 3:
                raise ValueError("yaw is for 3-DOF robots; use quat_w for 6-DOF")
            self.yaw.copy_(torch.where(mask, yaw, self.yaw))

    def _uniform(self, *shape: int) -> torch.Tensor:
        return torch.rand(*shape, generator=self.generator, device=self.device, dtype=self.dtype)

    @property
    def randomized(self) -> bool:
        dr = self.dr
        return any(v > 0 for v in (dr.mass_offset, dr.com_offset, dr.force, dr.torque, dr.thrust_scale))

    def randomize(self, envs: torch.Tensor) -> None:
        """Resample the physical parameters of ``envs`` (bool mask (N,) or indices) — call at reset."""
        if not self.randomized:
            return
        ids = envs.nonzero().squeeze(-1) if envs.dtype == torch.bool else envs
        k = ids.numel()
        if k == 0:
            return
        p = draw_parameters(self.dr, _TorchDraws(self), k, self.robot.mass, self.dof, self.num_thrusters)
        self.mass[ids] = p["mass"]
        self.inertia[ids] = self._nominal_inertia * (p["mass"] / self.robot.mass)
        self.com_offset_b[ids] = p["com_b"]
        self.ext_force_w[ids] = p["ext_force_w"]
        self.ext_torque_b[ids] = p["ext_torque_b"]
        self.thrust_scale[ids] = p["thrust_scale"]

    # ------------------------------------------------------------------ dynamics
    def thrust_from_actions(self, actions: torch.Tensor) -> torch.Tensor:
        """Thruster command (N, num_thrusters) in [0, 1] → thrust [N]. Binary thrusters fire when command > 0.5."""
        finite = torch.isfinite(actions)
        self.nonfinite_actions += (~finite).any(dim=-1).sum()
        actions = torch.where(finite.all(dim=-1, keepdim=True), actions, torch.zeros_like(actions))
        if self.dr.action_noise > 0.0:
            noise = torch.randn(actions.shape, generator=self.generator, device=self.device, dtype=self.dtype)
            actions = noisy_command(actions, noise, self.dr)
        actions = actions.clamp(0.0, 1.0)
        if self.robot.action_type == "binary":
            actions = (actions > 0.5).to(self.dtype)
            if self.robot.shared_supply:
                actions = actions / actions.sum(dim=-1, keepdim=True).clamp_min(1.0)
        return actions * self.robot.max_thrust * self.thrust_scale

    def body_wrench(self, thrust: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Thrust [N] → body force (N, d) and torque about the CoM (N, 3) or (N, 1)."""
        force_b = thrust @ self._alloc_force_t
        torque_b = thrust @ self._alloc_torque_t
        c = self.com_offset_b
        if self.dof == 6:
            torque_b = torque_b - torch.linalg.cross(c, force_b)
        else:
            torque_b = torque_b - (c[:, :1] * force_b[:, 1:2] - c[:, 1:2] * force_b[:, :1])
        return force_b, torque_b

    def step(self, actions: torch.Tensor) -> None:
        """Advance one control period with thruster commands ``actions`` (N, num_thrusters) in [0, 1]."""
        if actions.shape != (self.num_envs, self.num_thrusters):
            raise ValueError(
                f"actions must have shape ({self.num_envs}, {self.num_thrusters}), got {tuple(actions.shape)}"
            )
        thrust = self.thrust_from_actions(actions.to(self.dtype))
        self.thrust.copy_(thrust)
        force_b, torque_b = self.body_wrench(thrust)
        inv_mass = 1.0 / self.mass
        inv_inertia = 1.0 / self.inertia
        rot = self.quat_w if self.dof == 6 else self.yaw
        pos, rot, vel, omega = self._integrate(
            self.pos_w, rot, self.lin_vel_w, self.ang_vel_b, force_b, torque_b, self.ext_force_w, self.ext_torque_b,
            inv_mass, self.inertia, inv_inertia, self.cfg.physics_dt, self.substeps,
        )
        self.pos_w.copy_(pos)
        self.lin_vel_w.copy_(vel)
        self.ang_vel_b.copy_(omega)
        (self.quat_w if self.dof == 6 else self.yaw).copy_(rot)
