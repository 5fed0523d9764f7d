"""The twin as a plant: the MuJoCo twin (``hypergnc.twin.sim``) behind the ``Plant`` interface the HIL harness, the
twin runner and the twin's Gymnasium env fly against, with the paper's domain randomization drawn as the simulator
draws it, and a thruster that can be held stuck open (a plant fault).

``Plant`` lives here, with the twin, so that the twin needs nothing of the HIL rig: the rig (``hil/plant.py``) adds
the torch simulator's plant and picks one by name.
"""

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


class TwinPlant(Plant):
    def __init__(self, robot_name: str, seed: int = 0, randomize=True, dt: float = PLANT_DT) -> None:
        """``randomize``: True (the paper's deployed setting), False (nominal) or a RandomizationCfg."""
        super().__init__()
        from hypergnc.randomization import RandomizationCfg
        from hypergnc.robots import load_robot
        from hypergnc.twin.sim import Twin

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
