"""Robot description shared by the simulator, the twin and the runtime (numpy only).

A robot is a rigid body with ``num_thrusters`` body-fixed thrusters. Each thruster has a position ``pos_b`` [m]
relative to the geometric centre, a unit direction ``dir_b`` (the direction of the force it puts on the body) and a
maximum thrust [N]. An optional rotor reaction torque adds ``reaction_coef * polarity_i * thrust_i`` [N·m] about the
thruster axis (Int-Ball2's propellers).

The thrust-allocation matrix maps thrusts [N] to the body wrench about the geometric centre:
6-DOF: rows (Fx, Fy, Fz, Tx, Ty, Tz); 3-DOF: rows (Fx, Fy, Tz).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hypergnc.errors import UserError
from hypergnc.robots.nnls import nnls

AXIS_NAMES_6DOF = ("+Fx", "-Fx", "+Fy", "-Fy", "+Fz", "-Fz", "+Tx", "-Tx", "+Ty", "-Ty", "+Tz", "-Tz")
AXIS_NAMES_3DOF = ("+Fx", "-Fx", "+Fy", "-Fy", "+Tz", "-Tz")


class RobotError(UserError, ValueError):
    """A robot description that cannot be flown (bad shape, uncontrollable direction)."""


@dataclass(frozen=True)
class RobotCfg:
    """Physical description of a thruster-driven robot. Every length in [m], mass [kg], force [N]."""

    name: str
    dof: int  # 6 (free flyer) or 3 (air-bearing planar body)
    mass: float  # [kg]
    inertia: tuple[float, ...]  # principal moments [kg·m²]: (Ixx, Iyy, Izz) for 6-DOF, (Izz,) for 3-DOF
    radius: float  # [m] collision radius of the body
    thruster_pos_b: tuple[tuple[float, ...], ...]  # [m] per thruster, 3 numbers (6-DOF) or 2 numbers (3-DOF)
    thruster_dir_b: tuple[tuple[float, ...], ...]  # unit force direction per thruster, body frame
    max_thrust: float  # [N] thrust of one thruster at action 1
    action_type: str  # "continuous" (thrust = action · max_thrust) or "binary" (on/off)
    reaction_coef: float = 0.0  # [N·m/N] rotor reaction torque per newton of thrust
    reaction_polarity: tuple[float, ...] = ()  # ±1 per thruster (empty: no reaction torque)
    shared_supply: bool = False  # binary thrusters split one supply: thrust_i = a_i · max_thrust / Σ a_j
    sources: dict[str, str] = field(default_factory=dict, compare=False, hash=False)
    training_reward: dict[str, float] = field(default_factory=dict, compare=False, hash=False)
    """Robot-level reward terms training adds to every task (``envs.RobotRewardCfg`` fields; empty: none)."""
    training_randomization: dict[str, float] = field(default_factory=dict, compare=False, hash=False)
    """Domain randomization training uses by default (``randomization.RandomizationCfg`` fields; empty: nominal)."""

    def __post_init__(self) -> None:
        if self.dof not in (3, 6):
            raise RobotError(f"robot {self.name!r}: dof must be 3 or 6, got {self.dof}")
        n = len(self.thruster_pos_b)
        width = 3 if self.dof == 6 else 2
        if n == 0 or len(self.thruster_dir_b) != n:
            raise RobotError(
                f"robot {self.name!r}: {n} thruster positions but {len(self.thruster_dir_b)} directions"
            )
        for i, (p, d) in enumerate(zip(self.thruster_pos_b, self.thruster_dir_b)):
            if len(p) != width or len(d) != width:
                raise RobotError(f"robot {self.name!r}: thruster {i} needs {width}-D position and direction")
            norm = float(np.linalg.norm(d))
            if abs(norm - 1.0) > 1e-6:
                raise RobotError(f"robot {self.name!r}: thruster {i} direction is not unit length (|d|={norm:.6f})")
        if len(self.inertia) != (3 if self.dof == 6 else 1):
            raise RobotError(f"robot {self.name!r}: inertia needs {3 if self.dof == 6 else 1} principal moments")
        if self.mass <= 0 or min(self.inertia) <= 0 or self.max_thrust <= 0:
            raise RobotError(f"robot {self.name!r}: mass, inertia and max_thrust must be positive")
        if self.action_type not in ("continuous", "binary"):
            raise RobotError(f"robot {self.name!r}: action_type must be 'continuous' or 'binary'")
        if self.reaction_polarity and len(self.reaction_polarity) != n:
            raise RobotError(f"robot {self.name!r}: reaction_polarity needs {n} entries")

    @property
    def num_thrusters(self) -> int:
        return len(self.thruster_pos_b)

    @property
    def wrench_dim(self) -> int:
        return 6 if self.dof == 6 else 3

    def allocation_matrix(self) -> np.ndarray:
        """Thrusts [N] → body wrench about the geometric centre. Shape: (6, n) or (3, n)."""
        pos = np.asarray(self.thruster_pos_b, dtype=np.float64)
        dirs = np.asarray(self.thruster_dir_b, dtype=np.float64)
        if self.dof == 6:
            torque = np.cross(pos, dirs)
            if self.reaction_polarity:
                pol = np.asarray(self.reaction_polarity, dtype=np.float64)[:, None]
                torque = torque + self.reaction_coef * pol * dirs
            return np.concatenate([dirs.T, torque.T], axis=0)
        tz = pos[:, 0] * dirs[:, 1] - pos[:, 1] * dirs[:, 0]
        return np.stack([dirs[:, 0], dirs[:, 1], tz], axis=0)

    def uncontrollable_directions(self, tol: float = 1e-6) -> list[str]:
        """Signed wrench axes that no non-negative thrust combination produces (NNLS residual > tol)."""
        alloc = self.allocation_matrix()
        names = AXIS_NAMES_6DOF if self.dof == 6 else AXIS_NAMES_3DOF
        bad = []
        for k, name in enumerate(names):
            target = np.zeros(alloc.shape[0])
            target[k // 2] = 1.0 if k % 2 == 0 else -1.0
            # Scale the target so that reachability, not magnitude, is tested (the cone is scale-invariant).
            _, residual = nnls(alloc, target)
            if residual > tol:
                bad.append(name)
        return bad

    def positive_null_vector(self) -> np.ndarray:
        """Strictly positive thrusts (sum 1) with zero net wrench, or zeros if none exists. Shape: (n,).

        The average of the null-space vertices that switch each thruster on in turn: if any strictly positive null
        vector exists, this average is one.
        """
        alloc = self.allocation_matrix()
        n = alloc.shape[1]
        total = np.zeros(n)
        for i in range(n):
            a = np.vstack([alloc, np.eye(n)[i : i + 1]])
            b = np.zeros(a.shape[0])
            b[-1] = 1.0
            x, residual = nnls(a, b)
            if residual < 1e-9:
                total += x / x.sum()
        if (total <= 1e-12).any():
            return np.zeros(n)
        return total / total.sum()

    def allocate(self, wrench: np.ndarray) -> np.ndarray:
        """Non-negative thrusts [N] that produce ``wrench`` (pseudo-inverse plus the smallest positive null shift).

        Exact while the result stays under max_thrust; not clipped here. Shape: (..., 6 or 3) → (..., n).
        """
        alloc = self.allocation_matrix()
        x = np.asarray(wrench, dtype=np.float64) @ np.linalg.pinv(alloc).T
        null = self.positive_null_vector()
        safe = np.where(null > 1e-12, null, np.inf)
        shift = np.max(np.where(null > 1e-12, -x / safe, -np.inf), axis=-1, keepdims=True)
        return x + np.maximum(shift, 0.0) * null

    def check_controllable(self) -> None:
        """Raise RobotError naming every wrench direction the thrusters cannot produce with thrusts ≥ 0."""
        bad = self.uncontrollable_directions()
        if bad:
            raise RobotError(
                f"robot {self.name!r} is not controllable with non-negative thrusts: cannot produce "
                + ", ".join(bad)
            )
