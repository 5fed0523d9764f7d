"""The twin as a plant: the MuJoCo twin (``hypergnc.twin.sim``) behind the ``Plant`` interface the HIL harness, the
twin runner and the twin's Gymnasium env fly against, with the paper's domain randomization drawn as the simulator
draws it, and a thruster that can be held stuck open (a plant fault).

``Plant`` (``hypergnc.plant``) is the interface; the torch simulator's plant is ``hypergnc.sim.plant``, and the rig
(``hil/plant.py``) picks one by name.
"""

from __future__ import annotations

import numpy as np

from hypergnc.plant import PLANT_DT, Plant
from hypergnc.randomization import noisy_command

__all__ = ["PLANT_DT", "Plant", "TwinPlant"]


class TwinPlant(Plant):
    def __init__(self, robot_name: str, seed: int = 0, randomize=True, dt: float = PLANT_DT) -> None:
        """``randomize``: True (the paper's deployed setting), False (nominal) or a RandomizationCfg."""
        super().__init__()
        from hypergnc.randomization import NumpyDraws, RandomizationCfg, draw_parameters
        from hypergnc.robots import load_robot
        from hypergnc.twin.sim import Twin

        robot = load_robot(robot_name)
        self.dof = robot.dof
        self.num_thrusters = robot.num_thrusters
        self.dt = dt
        self.rng = np.random.default_rng(seed)
        self.dr = randomize if isinstance(randomize, RandomizationCfg) else (
            RandomizationCfg.paper() if randomize else RandomizationCfg())
        # the simulator's draw (randomization.draw_parameters), from NumPy
        p = draw_parameters(self.dr, NumpyDraws(self.rng), 1, robot.mass, robot.dof, robot.num_thrusters)
        self.params = {"mass": float(p["mass"][0, 0])} | {k: v[0] for k, v in p.items() if k != "mass"}
        self.twin = Twin(robot, **self.params)

    def step(self, cmd: np.ndarray) -> None:
        cmd = self.apply_faults(np.asarray(cmd, dtype=np.float64))
        if self.dr.action_noise > 0.0:  # as the simulator: noise on every command, then the clip
            cmd = np.clip(noisy_command(cmd, self.rng.normal(size=cmd.shape), self.dr), 0.0, 1.0)
        self.twin.step(cmd, self.dt)

    def state(self):
        return self.twin.state()
