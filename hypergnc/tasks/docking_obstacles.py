"""Docking with Obstacles (zero-shot): docking's goal and reward plus navigation's obstacles and collision penalty;
embedding (pos, att, brake, safe). Start 3.5–5 m from the goal so that obstacles fit on the path; navigation's
obstacles (the authors' count and radius, obstacles.py). The authors' own composition (``GoToPose3DBox``) flies in an
ISS module with walls, 3-10 obstacles and a fixed embedding [1, 1, 0, 1, 0.5]; ours keeps navigation's free field and
the paper's table, so that its obstacles are those navigation saw (a departure listed in docs/results.md). Metrics:
final e_p, e_o and ``collided``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from hypergnc._lazy import torch
from hypergnc.tasks.base import TaskContext
from hypergnc.tasks.docking import Docking, DockingCfg
from hypergnc.tasks.info import FINAL, HIGH, TaskInfo
from hypergnc.tasks.obstacles import ObstacleCfg, ObstacleField


@dataclass
class DockingObstaclesCfg(DockingCfg):
    start_distance: tuple[float, float] = (3.5, 5.0)
    collision_weight: float = -50.0
    obstacles: ObstacleCfg = field(default_factory=ObstacleCfg)


INFO = TaskInfo(
    name="docking_obstacles",
    summary="docking with obstacles in the way (zero-shot)",
    trained=False,
    embedding={"pos": HIGH, "att": HIGH, "brake": HIGH, "safe": HIGH},
    slots=("vel", "goal_pos", "goal_att", "obstacles", "collision", "prev_actions"),
    metrics={"e_p": FINAL, "e_o": FINAL, "collided": FINAL},
    table=("e_p", "e_o"),
    paper={"e_p": 0.076, "e_o": 0.182},
    # Docking includes the attitude: a policy that reaches the position past the obstacles but not the attitude (as
    # navigation's behaviour does) has not docked (paper Int-Ball2: 0.182 rad).
    validation=(("e_p", "max", 0.20), ("e_o", "max", 0.20), ("collided", "max", 0.10)),
    phase_tolerance={"e_p": 0.15},
    protocol_params=("obstacles",),
    example_phase={3: {"task": "docking_obstacles", "goal": [1.5, 0.0], "goal_att": 0.0, "duration_s": 30,
                       "obstacles": [{"pos": [0.75, 0.1], "radius": 0.15}]},
                   6: {"task": "docking_obstacles", "goal": [1.5, 0.0, 0.0], "goal_att": [1, 0, 0, 0],
                       "duration_s": 30, "obstacles": [{"pos": [0.75, 0.1, 0.0], "radius": 0.15}]}},
)


@INFO.implemented_by(DockingObstaclesCfg)
class DockingObstacles(Docking):
    def __init__(self, cfg: DockingObstaclesCfg, ctx: TaskContext) -> None:
        super().__init__(cfg, ctx)
        self.field = ObstacleField(cfg.obstacles, self.geo, self.n, ctx.robot_radius, ctx.num_obstacles_observed,
                                   ctx.obstacle_range)
        self.collided = torch.zeros(self.n, dtype=torch.bool, device=self.device)

    def set_curriculum(self, progress: float) -> None:
        self.field.set_curriculum(progress)

    def reset(self, ids: torch.Tensor) -> None:
        super().reset(ids)
        self.field.reset(ids, self.start_pos_w[ids], self.goal_pos_w[ids])
        self.collided[ids] = False

    def step(self):
        reward, terminated, terms = super().step()
        hit = self.field.update(self.pos_w)
        self.collided |= hit
        terms["collision"] = self.w("safe") * self.cfg.collision_weight * hit.to(reward.dtype)
        return reward + terms["collision"], terminated, terms

    def observe(self, obs: torch.Tensor) -> None:
        super().observe(obs)
        self.put(obs, "obstacles", self.field.observe(self.att, self.pos_w))
        self.put(obs, "collision", self.field.collision.to(obs.dtype).unsqueeze(-1))

    def metric_values(self):
        out = super().metric_values()
        out["collided"] = self.collided.to(self.pos_w.dtype)
        return out
