"""Int-Ball2, JAXA's 6-DOF free flyer on the ISS: 8 propellers, continuous thrust.

Thruster layout (our choice; the flight robot's exact thrust directions are not public):
the 8 propellers sit at the corners of a cuboid (±0.07, ±0.09, ±0.07) m [ref] and each pushes along its corner
diagonal, outward-to-inward (force on the body points from the corner through the centre is *not* used: the force
points along the corner direction, as in the reference asset). A diagonal force has no lever arm about the centre,
so attitude control comes from the rotor reaction torque 0.078 N·m/N [ref]. The corners are ordered so that the
reference's alternating polarity [1,-1,1,-1,1,-1,1,-1] equals the corner parity sign(x·y·z): each polarity group is
then a regular tetrahedron of directions, which positively spans R³, so forces (sum of groups) and torques (difference
of groups) reach every ±axis with non-negative thrusts. ``RobotCfg.check_controllable`` proves it numerically (NNLS).
"""

from __future__ import annotations

import math

from hypergnc.robots.base import RobotCfg

HALF_SIZE = (0.07, 0.09, 0.07)  # [m] corner offsets, 2·{0.035, 0.045, 0.035} [ref]
# Corner signs, interleaving parity +1 and -1 corners so that polarity alternates.
CORNER_SIGNS = (
    (1, 1, 1), (1, 1, -1), (1, -1, -1), (1, -1, 1),
    (-1, 1, -1), (-1, 1, 1), (-1, -1, 1), (-1, -1, -1),
)


def _corner(s: tuple[int, int, int]) -> tuple[float, float, float]:
    return tuple(si * hi for si, hi in zip(s, HALF_SIZE))  # type: ignore[return-value]


def _unit(v: tuple[float, ...]) -> tuple[float, ...]:
    n = math.sqrt(sum(x * x for x in v))
    return tuple(x / n for x in v)


MASS = 3.3  # [kg] [ref]
RADIUS = 0.1  # [m] sphere radius [ref]
INERTIA = 0.4 * MASS * RADIUS**2  # [kg·m²] solid sphere 2/5·m·r² ≈ 0.0132 [inferred]


def make() -> RobotCfg:
    pos = tuple(_corner(s) for s in CORNER_SIGNS)
    return RobotCfg(
        name="intball2",
        dof=6,
        mass=MASS,
        # Slightly asymmetric principal moments would be more realistic, but no public figure exists: use the sphere.
        inertia=(INERTIA, INERTIA, INERTIA),
        radius=RADIUS,
        thruster_pos_b=pos,
        thruster_dir_b=tuple(_unit(p) for p in pos),
        max_thrust=0.8,  # [N] 1 N propeller scaled by 0.8 [ref]
        action_type="continuous",
        reaction_coef=0.078,  # [N·m/N] rotor reaction torque [ref]
        reaction_polarity=(1.0, -1.0, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0),  # [ref]
        # action-rate, per-thruster lever-arm + drag torque and net rotor reaction torque penalties [ref]
        training_reward={"action_rate": -0.015, "thruster_torque": -0.25, "net_reaction_torque": -0.05},
        # trained without randomization (the paper randomizes only the deployed platform policy)
        training_randomization={},
        sources={
            "mass": "ref: Hyper-GNC Int-Ball2 asset, 3.3 kg",
            "inertia": "inferred: solid sphere 2/5 m r^2, r = 0.1 m",
            "thruster_pos_b": "ref: cuboid corners (±0.07, ±0.09, ±0.07) m",
            "thruster_dir_b": "ref: along the corner diagonal; corner order chosen so polarity = parity",
            "max_thrust": "ref: 1 N scaled by 0.8",
            "reaction_coef": "ref: 0.078 N·m/N, polarity [1,-1,1,-1,1,-1,1,-1]",
        },
    )
