"""Task registry. A new task is one file here plus one line in ``TASKS``.

Training tasks (paper): docking, track_velocities, inspection, navigation_obstacles. Zero-shot composition tasks,
evaluated with a new embedding and never trained: docking_obstacles, stabilization, point_navigation.
"""

from __future__ import annotations

from hypergnc.tasks.base import FINAL, MEAN, SUCCESS, Task, TaskContext
from hypergnc.tasks.docking import Docking, DockingCfg
from hypergnc.tasks.docking_obstacles import DockingObstacles, DockingObstaclesCfg
from hypergnc.tasks.inspection import Inspection, InspectionCfg
from hypergnc.tasks.navigation_obstacles import NavigationObstacles, NavigationObstaclesCfg
from hypergnc.tasks.point_navigation import PointNavigation, PointNavigationCfg
from hypergnc.tasks.stabilization import Stabilization, StabilizationCfg
from hypergnc.tasks.track_velocities import TrackVelocities, TrackVelocitiesCfg

# name -> (task class, config class, trained in the paper's multitask run)
TASKS: dict[str, tuple[type[Task], type, bool]] = {
    "docking": (Docking, DockingCfg, True),
    "track_velocities": (TrackVelocities, TrackVelocitiesCfg, True),
    "inspection": (Inspection, InspectionCfg, True),
    "navigation_obstacles": (NavigationObstacles, NavigationObstaclesCfg, True),
    "docking_obstacles": (DockingObstacles, DockingObstaclesCfg, False),
    "stabilization": (Stabilization, StabilizationCfg, False),
    "point_navigation": (PointNavigation, PointNavigationCfg, False),
}
TRAINING_TASKS = tuple(name for name, (_, _, trained) in TASKS.items() if trained)
ZERO_SHOT_TASKS = tuple(name for name, (_, _, trained) in TASKS.items() if not trained)

__all__ = ["FINAL", "MEAN", "SUCCESS", "TASKS", "TRAINING_TASKS", "ZERO_SHOT_TASKS", "Task", "TaskContext"]
