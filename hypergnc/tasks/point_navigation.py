"""Point Navigation (zero-shot): reach a position with no obstacles; embedding (pos, brake) [paper Table
"Semantic Embedding"]. Navigation's reward without the collision term; start 0.5–5 m from the goal, as docking.
Metric: final distance e_p.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from hypergnc.tasks.base import FINAL
from hypergnc.tasks.navigation_obstacles import NavigationObstacles, NavigationObstaclesCfg
from hypergnc.tasks.obstacles import ObstacleCfg


@dataclass
class PointNavigationCfg(NavigationObstaclesCfg):
    start_distance: tuple[float, float] = (0.5, 5.0)
    obstacles: ObstacleCfg = field(default_factory=lambda: ObstacleCfg(max_obstacles=0, min_obstacles=0,
                                                                       curriculum=False))


class PointNavigation(NavigationObstacles):
    name = "point_navigation"
    slots = ("vel", "goal_pos", "prev_actions")
    metric_kinds = {"e_p": FINAL}
    uses_obstacles = False

    def step(self):
        reward, terminated, terms = super().step()
        reward = reward - terms.pop("collision")
        return reward, terminated, terms

    def observe(self, obs) -> None:
        self.put(obs, "goal_pos", self.geo.pos_obs(self.att, self.pos_w, self.goal_pos_w))

    def metric_values(self):
        return {"e_p": self.distance()}
