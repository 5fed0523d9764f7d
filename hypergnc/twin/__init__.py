"""MuJoCo twin: the robots as MuJoCo models built from the same robot files, for offline checks of bundles.

- ``mjcf``: robot file (+ goals, obstacles, randomization) → MJCF text;
- ``sim.Twin``: one robot in MuJoCo with the simulator's state conventions;
- ``runner``: fly a bundle (``hypergnc.runtime.Policy``) on the twin, with ``hypergnc eval``'s tasks and metrics;
- ``compare``: the sim-to-sim gap between the torch simulator and the twin;
- ``gym_env.TwinEnv``: a Gymnasium environment over the twin.

Gymnasium: ``import hypergnc.twin`` registers ``hypergnc/TwinEnv-v0`` (``gym.make("hypergnc/TwinEnv-v0",
robot="floating_platform", task="docking")``; or ``gym.make("hypergnc.twin:hypergnc/TwinEnv-v0")`` without the import).
The twin needs no torch (``pip install hypergnc[twin]``).
"""

try:
    import gymnasium as _gym
except ImportError:  # pragma: no cover - optional
    _gym = None
if _gym is not None and "hypergnc/TwinEnv-v0" not in _gym.registry:
    _gym.register("hypergnc/TwinEnv-v0", entry_point="hypergnc.twin.gym_env:TwinEnv")
