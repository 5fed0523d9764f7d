"""The harness's plant: a simulated robot that takes thruster outputs and gives state, in steps of ``dt``.

``SimPlant`` is the torch simulator (the physics we train on), ``TwinPlant`` (``hypergnc.twin``) is MuJoCo. Both
apply the paper's domain randomization by default, and can hold one thruster stuck open (a plant fault).
"""

from __future__ import annotations

import numpy as np

from hypergnc.rotation import yaw_quat

PLANT_DT = 0.05  # [s] state rate 20 Hz (3 physics steps of 1/60 s), 4x the 5 Hz control rate


def bundle_randomization(bundle_dir):
    """The randomization the bundle's policy was trained with (bundle/config.yaml), as a RandomizationCfg; the
    nominal robot when the bundle has no config. Flying a policy against perturbations it never saw (Int-Ball2 is
    trained without any) says little about it."""
    from pathlib import Path

    from hypergnc.sim.randomization import RandomizationCfg

    path = Path(bundle_dir) / "config.yaml"
    if not path.exists():
        return RandomizationCfg()
    import yaml

    data = (yaml.safe_load(path.read_text()) or {}).get("env", {}).get("randomization") or {}
    fields = RandomizationCfg.__dataclass_fields__
    return RandomizationCfg(**{k: float(v) for k, v in data.items() if k in fields})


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


def make_plant(kind: str, robot: str, seed: int = 0, randomize=True, dt: float = PLANT_DT) -> Plant:
    if kind == "sim":
        return SimPlant(robot, seed, randomize, dt)
    if kind == "twin":
        from hypergnc.twin.plant import TwinPlant

        return TwinPlant(robot, seed, randomize, dt)
    raise ValueError(f"plant must be 'sim' or 'twin', got {kind!r}")
