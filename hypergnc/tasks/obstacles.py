"""Obstacles near the path to the goal, collisions by distance, nearest-k observation, sigmoid curriculum.

Obstacles are spheres (6-DOF, floating objects in a module) or vertical cylinders seen as discs (3-DOF table), radius
U(0.1, 0.2) m [FACTS §3]. Each is placed at a random fraction U(0.25, 0.75) of the segment start → goal, offset
sideways by up to ``lateral_offset`` m, so it sits in the way without covering the start or the goal (the path is at
least 3.5 m long, so the nearest end is ≥ 0.875 m away). Inactive obstacles are parked far away.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from hypergnc._lazy import torch

if TYPE_CHECKING:
    from hypergnc.tasks.geometry import Geometry

PARKED = 1.0e4  # [m] where inactive obstacles wait


@dataclass
class ObstacleCfg:
    max_obstacles: int = 8
    """Obstacles per env at full curriculum (n_max)."""
    min_obstacles: int = 1
    """Obstacles per env at the start of the curriculum (n_min)."""
    radius_range: tuple[float, float] = (0.1, 0.2)
    """Obstacle radius [m]."""
    lateral_offset: float = 0.6
    """Max sideways offset [m] from the straight path."""
    along_range: tuple[float, float] = (0.25, 0.75)
    """Where along the start → goal segment obstacles are placed (fraction)."""
    curriculum: bool = True
    """Sigmoid curriculum on the obstacle count during training [paper appendix]."""


def curriculum_count(progress: float, n_min: int, n_max: int) -> float:
    """n = (n_max − n_min) / (1 + exp(−7 (x − 0.5))) + n_min, x the normalized training step [paper appendix]."""
    x = min(max(progress, 0.0), 1.0)
    return (n_max - n_min) / (1.0 + math.exp(-7.0 * (x - 0.5))) + n_min


class ObstacleField:
    def __init__(self, cfg: ObstacleCfg, geo: Geometry, n: int, robot_radius: float, observed: int,
                 obstacle_range: float) -> None:
        self.cfg = cfg
        self.geo = geo
        self.n = n
        self.robot_radius = robot_radius
        self.observed = observed
        self.range = obstacle_range
        k = cfg.max_obstacles
        self.pos_w = torch.full((n, k, geo.dim), PARKED, device=geo.device, dtype=geo.dtype)
        self.radius = torch.zeros(n, k, device=geo.device, dtype=geo.dtype)
        self.active = torch.zeros(n, k, dtype=torch.bool, device=geo.device)
        self.num_active = cfg.max_obstacles  # set by the curriculum during training
        self.collision = torch.zeros(n, dtype=torch.bool, device=geo.device)

    def set_curriculum(self, progress: float) -> None:
        if self.cfg.curriculum:
            self.num_active = round(curriculum_count(progress, self.cfg.min_obstacles, self.cfg.max_obstacles))

    def reset(self, ids: torch.Tensor, start_w: torch.Tensor, goal_w: torch.Tensor) -> None:
        """New obstacles for envs ``ids`` (k,) on the paths start_w → goal_w (k, dim)."""
        m, g, cfg, k = self.cfg.max_obstacles, self.geo, self.cfg, ids.numel()
        self.collision[ids] = False
        if m == 0:
            return
        along = g.uniform(k, m, 1, low=cfg.along_range[0], high=cfg.along_range[1])
        base = start_w.unsqueeze(1) + along * (goal_w - start_w).unsqueeze(1)
        path = goal_w - start_w
        path_u = (path / torch.linalg.vector_norm(path, dim=-1, keepdim=True).clamp_min(1e-6)).unsqueeze(1)
        side = g.random_unit(k * m).reshape(k, m, g.dim)
        side = side - (side * path_u).sum(-1, keepdim=True) * path_u  # perpendicular to the path
        side = side / torch.linalg.vector_norm(side, dim=-1, keepdim=True).clamp_min(1e-6)
        pos = base + side * g.uniform(k, m, 1, high=cfg.lateral_offset)
        active = torch.arange(m, device=g.device).expand(k, m) < self.num_active
        self.pos_w[ids] = torch.where(active.unsqueeze(-1), pos, torch.full_like(pos, PARKED))
        self.radius[ids] = g.uniform(k, m, low=cfg.radius_range[0], high=cfg.radius_range[1])
        self.active[ids] = active

    def clear(self, ids: torch.Tensor) -> None:
        """No obstacles for envs ``ids`` this episode (parked, inactive): an obstacle-free episode."""
        self.pos_w[ids] = PARKED
        self.active[ids] = False

    def clearance(self, pos_w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(relative position obstacle − robot (n, k, dim), surface clearance [m] (n, k))."""
        rel = self.pos_w - pos_w.unsqueeze(1)
        gap = torch.linalg.vector_norm(rel, dim=-1) - self.radius - self.robot_radius
        return rel, torch.where(self.active, gap, torch.full_like(gap, PARKED))

    def update(self, pos_w: torch.Tensor) -> torch.Tensor:
        """Collision flag (n,): the robot overlaps an active obstacle."""
        if self.cfg.max_obstacles == 0:
            return self.collision
        _, gap = self.clearance(pos_w)
        self.collision.copy_((gap < 0.0).any(dim=-1))
        return self.collision

    def observe(self, att: torch.Tensor, pos_w: torch.Tensor) -> torch.Tensor:
        """Nearest ``observed`` obstacles, nearest first. Shape: (n, observed · obstacle_obs_dim)."""
        g = self.geo
        if self.cfg.max_obstacles == 0:
            return torch.zeros(self.n, self.observed * g.obstacle_obs_dim, device=g.device, dtype=g.dtype)
        rel, gap = self.clearance(pos_w)
        k = min(self.observed, self.cfg.max_obstacles)
        near_gap, idx = torch.topk(gap, k, dim=-1, largest=False, sorted=True)
        near_rel = torch.gather(rel, 1, idx.unsqueeze(-1).expand(-1, -1, rel.shape[-1]))
        out = g.obstacle_obs(att, near_rel, near_gap, self.range).reshape(self.n, -1)
        if k < self.observed:
            out = torch.cat((out, out.new_zeros(self.n, (self.observed - k) * g.obstacle_obs_dim)), dim=-1)
        return out
