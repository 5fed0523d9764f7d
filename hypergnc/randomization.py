"""Domain randomization, sampled per environment at reset [paper §Sim-to-Real Transfer & Domain Randomization]
(tier 0: no torch).

The simulator (``hypergnc.sim``) samples it; the HIL plants, the twin and the demo fly a bundle against the
randomization its policy was trained with (``bundle_randomization``: the spec's ``randomization``).

The paper trains the deployed Floating Platform policy with U(0, 0.15) mass and CoM offsets and U(0, 0.2) external
force and torque. It gives magnitudes only; we sample each perturbation as a magnitude U(0, max) along a uniformly
random direction (mass: a random sign), which is the reading closest to Isaac Lab's additive randomizers.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

from hypergnc.errors import ConfigError


@dataclass
class RandomizationCfg:
    """Per-episode physical perturbations. All zero: the nominal robot."""

    mass_offset: float = 0.0
    """Max |Δm| [kg]; Δm = ±U(0, mass_offset). Inertia scales with the mass."""
    com_offset: float = 0.0
    """Max CoM offset [m] from the geometric centre (random direction; in the plane for 3-DOF)."""
    force: float = 0.0
    """Max constant external force [N], world frame, random direction, held for the episode."""
    torque: float = 0.0
    """Max constant external torque [N·m], body frame (about z for 3-DOF), held for the episode."""
    thrust_scale: float = 0.0
    """Per-thruster thrust scale U(1 − thrust_scale, 1 + thrust_scale)."""
    action_noise: float = 0.0
    """Std of Gaussian noise added to every command in [0, 1] each control step (then clipped)."""

    def validate(self) -> None:
        for name in ("mass_offset", "com_offset", "force", "torque", "thrust_scale", "action_noise"):
            value = getattr(self, name)
            if not value >= 0.0:
                raise ConfigError(f"randomization.{name} must be >= 0, got {value}")
        if self.thrust_scale >= 1.0:
            raise ConfigError(f"randomization.thrust_scale must be < 1, got {self.thrust_scale}")

    @classmethod
    def paper(cls) -> RandomizationCfg:
        """The ranges the paper's deployed Floating Platform policy was trained with."""
        return cls(mass_offset=0.15, com_offset=0.15, force=0.2, torque=0.2)


class Draws(Protocol):
    """The random primitives of one backend (torch in the simulator, NumPy in the twin); ``draw_parameters`` is
    written once over them, so both backends draw the same distributions in the same order."""

    def uniform(self, k: int, n: int) -> Any: ...  # (k, n) U[0, 1)

    def normal(self, k: int, n: int) -> Any: ...  # (k, n) N(0, 1)

    def coin(self, k: int) -> Any: ...  # (k, 1) of -1 or +1, each with probability 1/2

    def unit(self, v: Any) -> Any: ...  # each row of v scaled to length 1


def random_vectors(draws: Draws, k: int, dim: int, max_norm: float):
    """k vectors with |v| ~ U(0, max_norm) along a uniformly random direction (dim 1: a random sign). (k, dim)."""
    if dim == 1:
        return draws.coin(k) * draws.uniform(k, 1) * max_norm
    return draws.unit(draws.normal(k, dim)) * draws.uniform(k, 1) * max_norm


def draw_parameters(cfg: RandomizationCfg, draws: Draws, k: int, robot_mass: float, dof: int,
                    num_thrusters: int) -> dict:
    """One episode's physical parameters for k robots: mass, CoM offset (body), external force (world) and torque
    (body; about z for 3-DOF), per-thruster thrust scale; in this order of draws (the simulator's exact resume
    depends on it). Inertia scales with the mass (the caller's nominal inertia times mass / robot_mass)."""
    d = 3 if dof == 6 else 2
    return {"mass": robot_mass + random_vectors(draws, k, 1, cfg.mass_offset),
            "com_b": random_vectors(draws, k, d, cfg.com_offset),
            "ext_force_w": random_vectors(draws, k, d, cfg.force),
            "ext_torque_b": random_vectors(draws, k, 3 if dof == 6 else 1, cfg.torque),
            "thrust_scale": 1.0 + (2.0 * draws.uniform(k, num_thrusters) - 1.0) * cfg.thrust_scale}


def noisy_command(cmd, noise, cfg: RandomizationCfg):
    """A command with its action noise (``noise``: N(0, 1) of the command's shape), before the clip to [0, 1]."""
    return cmd + noise * cfg.action_noise


class NumpyDraws:
    """``Draws`` from a NumPy generator (the twin's plant)."""

    def __init__(self, rng) -> None:
        self.rng = rng

    def uniform(self, k: int, n: int):
        return self.rng.random((k, n))

    def normal(self, k: int, n: int):
        return self.rng.normal(size=(k, n))

    def coin(self, k: int):
        import numpy as np

        return np.where(self.rng.normal(size=(k, 1)) < 0.0, -1.0, 1.0)

    def unit(self, v):
        import numpy as np

        return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)


def bundle_randomization(bundle_dir) -> RandomizationCfg:
    """The randomization the bundle's policy was trained with: its spec's ``randomization`` (bundles exported before
    the spec carried it: the training config beside it), the nominal robot when neither says. Flying a policy
    against perturbations it never saw (Int-Ball2 is trained without any) says little about it."""
    import json

    from hypergnc.bundle import bundle_dir as _resolve

    bundle_dir = _resolve(bundle_dir)
    spec_path = bundle_dir / "spec.json"
    data = None
    if spec_path.exists():
        data = json.loads(spec_path.read_text()).get("randomization")
    if data is None and (bundle_dir / "config.yaml").exists():
        import yaml

        data = (yaml.safe_load((bundle_dir / "config.yaml").read_text()) or {}).get("env", {}).get("randomization")
    fields = RandomizationCfg.__dataclass_fields__
    return RandomizationCfg(**{k: float(v) for k, v in (data or {}).items() if k in fields})
