"""The plant interface (tier 0: numpy only): a simulated robot that takes thruster commands and gives its state,
one ``dt`` a step. ``hypergnc.sim.plant.SimPlant`` (the torch simulator) and ``hypergnc.twin.plant.TwinPlant`` (the
MuJoCo twin) implement it; the HIL rig, ``hypergnc demo`` and ``twin run`` fly against it. Here, apart from both, so
that neither the simulator nor the twin leans on the other."""

from __future__ import annotations

import numpy as np

from hypergnc.rotation import yaw_quat

PLANT_DT = 0.05  # [s] state rate 20 Hz (3 physics steps of 1/60 s), 4x the 5 Hz control rate


class Plant:
    dof: int
    num_thrusters: int
    dt: float

    def __init__(self) -> None:
        self.stuck: dict[int, float] = {}  # thruster -> forced command

    def apply_faults(self, cmd: np.ndarray) -> np.ndarray:
        if not self.stuck:
            return cmd
        cmd = cmd.copy()
        for i, v in self.stuck.items():
            cmd[i] = v
        return cmd

    def step(self, cmd: np.ndarray) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def state(self) -> tuple[np.ndarray, np.ndarray | float, np.ndarray, np.ndarray]:
        """pos_w, att (quaternion or yaw), lin_vel_w, ang_vel_b."""
        raise NotImplementedError

    def quat(self) -> np.ndarray:
        _, att, _, _ = self.state()
        if self.dof == 3:
            return np.array(yaw_quat(float(att)))
        return np.asarray(att)
