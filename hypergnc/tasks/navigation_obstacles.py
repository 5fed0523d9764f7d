"""Navigation with Obstacles (GoToPosition3DWithObstacles): reach a position, avoid obstacles
[paper reward table (d), appendix].

Reward r = 1.0·exp(−d_p/0.8) − 0.05·clip(v − 0.5, 0, 1.5) − 0.05·clip(ω − 0.5, 0, 19.5) − 10·exp(−d_b/1)
           − 50·1(collision),
d_b = d_max − d_p. Start 3.5–5 m from the goal [paper appendix; the authors' stored obstacle cfg inherits 0.5–5 m
from their position task, but the cfg version their task reads is not public]; the authors' obstacle count and radius
(obstacles.py), the nearest 4 observed; the obstacle count follows the sigmoid curriculum in training. A collision is
penalized, not terminal (the reference code never ends an episode on contact); beyond d_max = 10 m the task fails.
On Int-Ball2 the episode is completed (a truncation) after more than ``success_steps`` = 100 consecutive steps within
``success_tolerance`` = 0.01 m, as the authors' ``get_dones`` does (``go_to_position_6DoF_with_obstacles.py``:
``task_completed = _goal_reached > reset_after_n_steps_in_tolerance``; commented out in their 3-DOF task, so off on
the platform). Metrics: final distance e_p and the fraction of episodes with any collision ``collided`` (ours,
beside the paper's metric).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from hypergnc._lazy import torch
from hypergnc.tasks.base import Task, TaskContext, velocity_penalty
from hypergnc.tasks.info import FINAL, HIGH, TaskInfo
from hypergnc.tasks.obstacles import ObstacleCfg, ObstacleField


@dataclass
class NavigationObstaclesCfg:
    position_weight: float = 1.0  # ζ_position
    pos_scale: float = 0.8  # λ_p [m]
    lin_vel_weight: float = -0.05
    lin_vel_range: tuple[float, float] = (0.5, 2.0)
    ang_vel_weight: float = -0.05
    ang_vel_range: tuple[float, float] = (0.5, 20.0)
    boundary_weight: float = -10.0
    boundary_scale: float = 1.0
    collision_weight: float = -50.0
    max_distance: float = 10.0  # [m]
    start_distance: tuple[float, float] = (3.5, 5.0)  # [m]
    goal_box: float = 2.0
    obstacles: ObstacleCfg = field(default_factory=ObstacleCfg)
    success_steps: int | None = None
    """Completed after more than this many consecutive steps within ``success_tolerance`` (None: the authors', 100
    on Int-Ball2, never on the platform; 0: never)."""
    success_tolerance: float = 0.01  # [m] [ref position_tolerance]
    init_lin_vel: float | None = None
    """[m/s] max |initial linear velocity| (None: the authors', at rest on Int-Ball2, 0.75 on the platform)."""
    init_ang_vel: float | None = None
    """[rad/s] max |initial angular velocity| (None: at rest on Int-Ball2, 0.45 on the platform)."""


AUTHORS = {6: dict(success_steps=100, init_lin_vel=0.0, init_ang_vel=0.0),
           3: dict(success_steps=0, init_lin_vel=0.75, init_ang_vel=0.45)}


INFO = TaskInfo(
    name="navigation_obstacles",
    summary="reach a position, avoid obstacles",
    trained=True,
    embedding={"pos": HIGH, "brake": HIGH, "safe": HIGH},
    slots=("vel", "goal_pos", "obstacles", "collision", "prev_actions"),
    metrics={"e_p": FINAL, "collided": FINAL},
    table=("e_p",),
    paper={"e_p": 0.021},
    validation=(("e_p", "max", 0.10), ("collided", "max", 0.10)),
    phase_tolerance={"e_p": 0.15},
    protocol_params=("obstacles", "success_steps", "success_tolerance", "init_lin_vel", "init_ang_vel"),
    example_phase={3: {"task": "navigation_obstacles", "goal": [1.5, 0.0], "duration_s": 30,
                       "obstacles": [{"pos": [0.75, 0.1], "radius": 0.15}]},
                   6: {"task": "navigation_obstacles", "goal": [1.5, 0.0, 0.0], "duration_s": 30,
                       "obstacles": [{"pos": [0.75, 0.1, 0.0], "radius": 0.15}]}},
)


@INFO.implemented_by(NavigationObstaclesCfg)
class NavigationObstacles(Task):
    def __init__(self, cfg: NavigationObstaclesCfg, ctx: TaskContext) -> None:
        super().__init__(cfg, ctx)
        g = self.geo
        self.goal_pos_w = self.zeros(g.dim)
        self.prev_dist = self.zeros()
        self.field = ObstacleField(cfg.obstacles, g, self.n, ctx.robot_radius, ctx.num_obstacles_observed,
                                   ctx.obstacle_range)
        self.collided = torch.zeros(self.n, dtype=torch.bool, device=self.device)
        authors = AUTHORS[g.dof]
        self.settings = {k: authors[k] if getattr(cfg, k) is None else getattr(cfg, k) for k in authors}
        self.steps_in_tolerance = torch.zeros(self.n, dtype=torch.long, device=self.device)
        if self.settings["success_steps"]:
            self.completed = torch.zeros(self.n, dtype=torch.bool, device=self.device)

    def set_curriculum(self, progress: float) -> None:
        self.field.set_curriculum(progress)

    def reset(self, ids: torch.Tensor) -> None:
        cfg, g, k = self.cfg, self.geo, ids.numel()
        goal = g.uniform(k, g.dim, low=-cfg.goal_box, high=cfg.goal_box)
        start = goal + g.random_vector(k, *cfg.start_distance)
        self.goal_pos_w[ids] = goal
        s = self.settings
        self.write_state(ids, pos_w=start, att=g.random_attitude(k),
                         lin_vel_w=g.random_vector(k, 0.0, s["init_lin_vel"]),
                         ang_vel_b=g.random_vector(k, 0.0, s["init_ang_vel"], dim=g.ang_dim))
        self.field.reset(ids, start, goal)
        self.collided[ids] = False
        self.steps_in_tolerance[ids] = 0
        self.prev_dist[ids] = self.distance()[ids]

    def distance(self) -> torch.Tensor:
        return torch.linalg.vector_norm(self.goal_pos_w - self.pos_w, dim=-1)

    def step(self):
        cfg = self.cfg
        d_p = self.distance()
        v = torch.linalg.vector_norm(self.lin_vel_w, dim=-1)
        w = torch.linalg.vector_norm(self.ang_vel_b, dim=-1)
        hit = self.field.update(self.pos_w)
        self.collided |= hit
        terms = {
            "position": self.w("pos") * cfg.position_weight * torch.exp(-d_p / cfg.pos_scale),
            "lin_vel": self.w("brake") * cfg.lin_vel_weight * velocity_penalty(v, *cfg.lin_vel_range),
            "ang_vel": self.w("brake") * cfg.ang_vel_weight * velocity_penalty(w, *cfg.ang_vel_range),
            "boundary": cfg.boundary_weight * torch.exp(-(cfg.max_distance - d_p) / cfg.boundary_scale),
            "collision": self.w("safe") * cfg.collision_weight * hit.to(d_p.dtype),
        }
        self.prev_dist.copy_(d_p)
        if self.completed is not None:
            inside = d_p < cfg.success_tolerance
            self.steps_in_tolerance.copy_(torch.where(inside, self.steps_in_tolerance + 1, 0))
            self.completed.copy_(self.steps_in_tolerance > self.settings["success_steps"])
        return sum(terms.values()), d_p > cfg.max_distance, terms

    def observe(self, obs: torch.Tensor) -> None:
        self.put(obs, "goal_pos", self.geo.pos_obs(self.att, self.pos_w, self.goal_pos_w))
        self.put(obs, "obstacles", self.field.observe(self.att, self.pos_w))
        self.put(obs, "collision", self.field.collision.to(obs.dtype).unsqueeze(-1))

    def metric_values(self) -> dict[str, torch.Tensor]:
        return {"e_p": self.distance(), "collided": self.collided.to(self.pos_w.dtype)}


