"""The harness's plants by name: a simulated robot that takes thruster outputs and gives state, in steps of ``dt``.

``SimPlant`` is the torch simulator (``hypergnc.sim.plant``: the physics we train on), ``TwinPlant`` the MuJoCo twin
(``hypergnc.twin.plant``); both have the ``Plant`` interface, apply the paper's domain randomization by default, and
can hold one thruster stuck open (a plant fault). Neither leans on the rig.
"""

from __future__ import annotations

from hypergnc.plant import PLANT_DT, Plant
from hypergnc.sim.plant import SimPlant
from hypergnc.twin.plant import TwinPlant

__all__ = ["PLANT_DT", "Plant", "SimPlant", "TwinPlant", "make_plant"]


def make_plant(kind: str, robot: str, seed: int = 0, randomize=True, dt: float = PLANT_DT) -> Plant:
    if kind == "sim":
        return SimPlant(robot, seed, randomize, dt)
    if kind == "twin":
        return TwinPlant(robot, seed, randomize, dt)
    raise ValueError(f"plant must be 'sim' or 'twin', got {kind!r}")
