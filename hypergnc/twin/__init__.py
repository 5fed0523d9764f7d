"""MuJoCo twin: the robots as MuJoCo models built from the same robot files, for offline checks of bundles.

- ``mjcf``: robot file (+ goals, obstacles, randomization) → MJCF text;
- ``sim.Twin``: one robot in MuJoCo with the simulator's state conventions;
- ``runner``: fly a bundle (``hypergnc.runtime.Policy``) on the twin, with ``hypergnc eval``'s tasks and metrics;
- ``compare``: the sim-to-sim gap between the torch simulator and the twin;
- ``gym_env.TwinEnv``: a Gymnasium environment over the twin.
"""
