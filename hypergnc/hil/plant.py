"""The harness's plants by name: a simulated robot that takes thruster outputs and gives state, in steps of ``dt``.

``SimPlant`` is the torch simulator (``hypergnc.sim.plant``: the physics we train on), ``TwinPlant`` the MuJoCo twin
(``hypergnc.twin.plant``); both have the ``Plant`` interface, apply the paper's domain randomization by default, and
can hold one thruster stuck open (a plant fault). Neither leans on the rig.
"""

from __future__ import annotations

from hypergnc.plant import PLANT_DT, Plant
from hypergnc.twin.plant import TwinPlant

__all__ = ["PLANT_DT", "Plant", "TwinPlant", "make_plant"]  # and SimPlant, imported when asked for


def __getattr__(name: str):
    # the sim plant needs torch (the train extra): imported when asked for, so the rig with the twin needs none
    if name == "SimPlant":
        from hypergnc.sim.plant import SimPlant

        return SimPlant
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def make_plant(kind: str, robot: str, seed: int = 0, randomize=True, dt: float = PLANT_DT) -> Plant:
    if kind == "sim":
        from hypergnc.sim.plant import SimPlant

        return SimPlant(robot, seed, randomize, dt)
    if kind == "twin":
        return TwinPlant(robot, seed, randomize, dt)
    raise ValueError(f"plant must be 'sim' or 'twin', got {kind!r}")
