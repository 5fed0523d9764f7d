"""Batched torch simulator of thruster-driven rigid bodies (tier 1: needs torch)."""

from hypergnc.randomization import RandomizationCfg
from hypergnc.sim.rigid_body import RigidBodySim, SimCfg

__all__ = ["RandomizationCfg", "RigidBodySim", "SimCfg"]
