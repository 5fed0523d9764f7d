"""Record the shipped models' regression figures: each bundle through the NumPy runtime in the torch simulator
(fixed seed, 32 episodes per task), the metrics and their per-episode spread that tests/test_models.py holds them to.

    python benchmarks/record_regression.py [ROBOT ...]   # writes models/<robot>/regression.json
"""

from __future__ import annotations

import json
from pathlib import Path

from hypergnc.twin.runner import run_task

ROOT = Path(__file__).resolve().parent.parent
# Every task the policy knows, trained and zero-shot: a zero-shot task that fails today is still held to "no worse".
TASKS = ("docking", "navigation_obstacles", "track_velocities", "inspection", "docking_obstacles", "stabilization",
         "point_navigation")
CASES = {"floating_platform": TASKS, "intball2": TASKS}
EPISODES, SEED = 32, 123


def record(robot: str) -> dict:
    bundle = ROOT / "models" / robot / "bundle"
    out = {"episodes": EPISODES, "seed": SEED, "physics": "sim", "tasks": {}}
    for task in CASES[robot]:
        r = run_task(bundle, task, EPISODES, SEED, physics="sim")
        out["tasks"][task] = dict(r["metrics"])  # means and their per-episode spread (``<metric>_std``)
        print(robot, task, out["tasks"][task])
    return out


if __name__ == "__main__":
    import sys

    for robot in sys.argv[1:] or CASES:
        path = ROOT / "models" / robot / "regression.json"
        path.write_text(json.dumps(record(robot), indent=2) + "\n")
        print(f"wrote {path}")
