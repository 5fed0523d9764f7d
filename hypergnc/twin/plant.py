"""The twin as the HIL harness's plant (``hypergnc hil --plant twin``): the paper's randomization drawn once."""

from __future__ import annotations

import numpy as np

from hypergnc.hil.plant import PLANT_DT, Plant
from hypergnc.twin.sim import Twin


class TwinPlant(Plant):
    def __init__(self, robot_name: str, seed: int = 0, randomize=True, dt: float = PLANT_DT) -> None:
        """``randomize``: True (the paper's deployed setting), False (nominal) or a RandomizationCfg."""
        super().__init__()
        from hypergnc.robots import load_robot
        from hypergnc.sim.randomization import RandomizationCfg

        robot = load_robot(robot_name)
        self.dof = robot.dof
        self.num_thrusters = robot.num_thrusters
        self.dt = dt
        d = 3 if robot.dof == 6 else 2
        rng = np.random.default_rng(seed)
        dr = randomize if isinstance(randomize, RandomizationCfg) else (
            RandomizationCfg.paper() if randomize else RandomizationCfg())

        def vec(k, max_norm):  # uniform direction, uniform norm in [0, max_norm] (as the simulator draws them)
            v = rng.normal(size=k)
            return v / max(np.linalg.norm(v), 1e-12) * rng.uniform(0, max_norm)

        self.params = {"mass": robot.mass + float(vec(1, dr.mass_offset)[0]), "com_b": vec(d, dr.com_offset),
                       "ext_force_w": vec(d, dr.force), "ext_torque_b": vec(3 if d == 3 else 1, dr.torque),
                       "thrust_scale": 1.0 + (2 * rng.random(robot.num_thrusters) - 1) * dr.thrust_scale}
        self.twin = Twin(robot, **self.params)

    def step(self, cmd: np.ndarray) -> None:
        self.twin.step(self.apply_faults(np.asarray(cmd, dtype=np.float64)), self.dt)

    def state(self):
        return self.twin.state()
