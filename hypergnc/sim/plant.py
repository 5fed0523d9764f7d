"""The torch simulator as a plant: one robot of ``RigidBodySim`` (the physics we train on, float64) behind the
``Plant`` interface (``hypergnc.plant``) that ``hypergnc demo``, the HIL rig and the mission loop fly against,
randomized as the simulator randomizes training episodes, with a thruster that can be held stuck open."""

from __future__ import annotations

import numpy as np

from hypergnc.plant import PLANT_DT, Plant


class SimPlant(Plant):
    def __init__(self, robot_name: str, seed: int = 0, randomize=True, dt: float = PLANT_DT) -> None:
        """``randomize``: True (the paper's deployed setting), False (nominal) or a RandomizationCfg."""
        super().__init__()
        import torch

        from hypergnc.robots import load_robot
        from hypergnc.sim import RandomizationCfg, RigidBodySim, SimCfg

        self.torch = torch
        self.robot = load_robot(robot_name)
        self.dof = self.robot.dof
        self.num_thrusters = self.robot.num_thrusters
        self.dt = dt
        dr = randomize if isinstance(randomize, RandomizationCfg) else (
            RandomizationCfg.paper() if randomize else RandomizationCfg())
        self.sim = RigidBodySim(self.robot, 1, SimCfg(control_dt=dt), dr, seed=seed, dtype=torch.float64)
        self.sim.randomize(self.sim.all_envs)

    def step(self, cmd: np.ndarray) -> None:
        # No autograd bookkeeping: a plant step is ~40% cheaper, and a harness at 4x real time needs 80 of them a
        # second (the plant has to keep up with the wall clock, see run_hil's plant_realtime)
        with self.torch.inference_mode():
            self.sim.step(self.torch.as_tensor(self.apply_faults(cmd), dtype=self.torch.float64).unsqueeze(0))

    def state(self):
        s = self.sim
        att = s.quat_w[0].numpy().copy() if self.dof == 6 else float(s.yaw[0])
        return s.pos_w[0].numpy().copy(), att, s.lin_vel_w[0].numpy().copy(), s.ang_vel_b[0].numpy().copy()
