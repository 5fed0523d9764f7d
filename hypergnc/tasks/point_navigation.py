"""Point Navigation (zero-shot): reach a position with no obstacles; embedding (pos, brake) [paper Table
"Semantic Embedding"]. Navigation's reward without the collision term; start 0.5–5 m from the goal at rest, no early
end (the authors' ``GoToPosition3D``: spawn 0.5–5 m, velocities 0, its reset after N steps in tolerance commented
out). Metric: final distance e_p.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from hypergnc.tasks.info import FINAL, HIGH, TaskInfo
from hypergnc.tasks.navigation_obstacles import NavigationObstacles, NavigationObstaclesCfg
from hypergnc.tasks.obstacles import ObstacleCfg


@dataclass
class PointNavigationCfg(NavigationObstaclesCfg):
    start_distance: tuple[float, float] = (0.5, 5.0)
    obstacles: ObstacleCfg = field(default_factory=lambda: ObstacleCfg(max_obstacles=0, min_obstacles=0,
                                                                       curriculum=False))
    success_steps: int | None = 0
    init_lin_vel: float | None = 0.0
    init_ang_vel: float | None = 0.0


INFO = TaskInfo(
    name="point_navigation",
    summary="reach a position, no obstacles (zero-shot)",
    trained=False,
    embedding={"pos": HIGH, "brake": HIGH},
    slots=("vel", "goal_pos", "prev_actions"),
    metrics={"e_p": FINAL},
    table=("e_p",),
    paper={"e_p": 0.017},
    validation=(("e_p", "max", 0.10),),
    phase_tolerance={"e_p": 0.15},
    example_phase={3: {"task": "point_navigation", "goal": [-1.0, -1.0], "duration_s": 25},
                   6: {"task": "point_navigation", "goal": [-1.0, -1.0, 0.5], "duration_s": 25}},
)


@INFO.implemented_by(PointNavigationCfg)
class PointNavigation(NavigationObstacles):
    def step(self):
        reward, terminated, terms = super().step()
        reward = reward - terms.pop("collision")
        return reward, terminated, terms

    def observe(self, obs) -> None:
        self.put(obs, "goal_pos", self.geo.pos_obs(self.att, self.pos_w, self.goal_pos_w))

    def metric_values(self):
        return {"e_p": self.distance()}
