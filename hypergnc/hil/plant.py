"""The harness's plant: a simulated robot that takes thruster outputs and gives state, in steps of ``dt``.

``SimPlant`` is the torch simulator (the physics we train on), ``TwinPlant`` the MuJoCo twin (``hypergnc.twin.sim``).
Both apply the paper's domain randomization by default, and can hold one thruster stuck open (a plant fault).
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
        self.sim.step(self.torch.as_tensor(self.apply_faults(cmd), dtype=self.torch.float64).unsqueeze(0))

    def state(self):
        s = self.sim
        att = s.quat_w[0].numpy().copy() if self.dof == 6 else float(s.yaw[0])
        return s.pos_w[0].numpy().copy(), att, s.lin_vel_w[0].numpy().copy(), s.ang_vel_b[0].numpy().copy()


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


def make_plant(kind: str, robot: str, seed: int = 0, randomize=True, dt: float = PLANT_DT) -> Plant:
    if kind == "sim":
        return SimPlant(robot, seed, randomize, dt)
    if kind == "twin":
        return TwinPlant(robot, seed, randomize, dt)
    raise ValueError(f"plant must be 'sim' or 'twin', got {kind!r}")
