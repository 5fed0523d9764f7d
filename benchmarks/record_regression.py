"""Record the shipped models' regression figures: each bundle through the NumPy runtime in the torch simulator
(fixed seed), the metrics that tests/test_models.py holds them to.

    python benchmarks/record_regression.py [ROBOT ...]   # writes models/<robot>/regression.json
"""

from __future__ import annotations

import json
from pathlib import Path

from hypergnc.twin.runner import run_task

ROOT = Path(__file__).resolve().parent.parent
CASES = {"floating_platform": ("docking", "navigation_obstacles", "track_velocities", "inspection"),
         "intball2": ("docking", "navigation_obstacles", "track_velocities", "inspection", "point_navigation")}
EPISODES, SEED = 8, 123


def record(robot: str) -> dict:
    bundle = ROOT / "models" / robot / "bundle"
    out = {"episodes": EPISODES, "seed": SEED, "physics": "sim", "tasks": {}}
    for task in CASES[robot]:
        r = run_task(bundle, task, EPISODES, SEED, physics="sim")
        out["tasks"][task] = {k: v for k, v in r["metrics"].items() if not k.endswith("_std")}
        print(robot, task, out["tasks"][task])
    return out


if __name__ == "__main__":
    import sys

    for robot in sys.argv[1:] or CASES:
        path = ROOT / "models" / robot / "regression.json"
        path.write_text(json.dumps(record(robot), indent=2) + "\n")
        print(f"wrote {path}")
