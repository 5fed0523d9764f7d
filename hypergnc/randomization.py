"""Domain randomization, sampled per environment at reset [paper §Sim-to-Real, FACTS §3] (tier 0: no torch).

The simulator (``hypergnc.sim``) samples it; the HIL plants, the twin and the demo fly a bundle against the
randomization its policy was trained with (``bundle_randomization``: the spec's ``randomization``).

The paper trains the deployed Floating Platform policy with U(0, 0.15) mass and CoM offsets and U(0, 0.2) external
force and torque. It gives magnitudes only; we sample each perturbation as a magnitude U(0, max) along a uniformly
random direction (mass: a random sign), which is the reading closest to Isaac Lab's additive randomizers.
"""

from __future__ import annotations

from dataclasses import dataclass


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
                raise ValueError(f"randomization.{name} must be >= 0, got {value}")
        if self.thrust_scale >= 1.0:
            raise ValueError(f"randomization.thrust_scale must be < 1, got {self.thrust_scale}")

    @classmethod
    def paper(cls) -> RandomizationCfg:
        """The ranges the paper's deployed Floating Platform policy was trained with."""
        return cls(mass_offset=0.15, com_offset=0.15, force=0.2, torque=0.2)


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
