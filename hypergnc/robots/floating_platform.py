"""Floating Platform: 3-DOF air-bearing satellite emulator with 8 binary cold-gas thrusters.

Layout [ref]: 4 anchors at angles π/4 + k·π/2 on a radius of 0.31 m, two thrusters per anchor pointing
tangentially (anchor angle ± π/2), 1 N each. Mass and radius follow the paper (5 kg, 0.30 m body radius); the
thrusters sit on the 0.31 m ring of the reference code. Inertia of a uniform cylinder ½·m·r² [inferred].
"""

from __future__ import annotations

import math

from hypergnc.robots.base import RobotCfg

MASS = 5.0  # [kg] [paper]; older code 5.32 kg [ref]
RADIUS = 0.30  # [m] [paper]; older code 0.31 m [ref]
THRUSTER_RING = 0.31  # [m] anchor radius [ref]
INERTIA_Z = 0.5 * MASS * RADIUS**2  # [kg·m²] uniform cylinder [inferred]


def make(shared_supply: bool = False) -> RobotCfg:
    pos, dirs = [], []
    for k in range(4):
        phi = math.pi / 4 + k * math.pi / 2
        anchor = (THRUSTER_RING * math.cos(phi), THRUSTER_RING * math.sin(phi))
        for sign in (1.0, -1.0):
            pos.append(anchor)
            dirs.append((math.cos(phi + sign * math.pi / 2), math.sin(phi + sign * math.pi / 2)))
    return RobotCfg(
        name="floating_platform",
        # The platform has no rotors; the paper gives no robot-level reward terms for it.
        training_reward={},
        # The ranges the paper's deployed platform policy was trained with [paper §Sim-to-real].
        training_randomization={"mass_offset": 0.15, "com_offset": 0.15, "force": 0.2, "torque": 0.2},
        dof=3,
        mass=MASS,
        inertia=(INERTIA_Z,),
        radius=RADIUS,
        thruster_pos_b=tuple(pos),
        thruster_dir_b=tuple(dirs),
        max_thrust=1.0,  # [N] per thruster [paper, ref]
        action_type="binary",
        shared_supply=shared_supply,
        sources={
            "mass": "paper: 5 kg (older code 5.32 kg)",
            "radius": "paper: 0.30 m (older code 0.31 m)",
            "thruster_layout": "ref: anchors at pi/4 + k pi/2, r = 0.31 m, tangential pairs",
            "inertia": "inferred: cylinder 1/2 m r^2",
        },
    )
