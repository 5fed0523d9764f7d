"""Obstacles near the path to the goal, collisions by distance, nearest-k observation, sigmoid curriculum.

Obstacles are spheres (6-DOF, floating objects in a module) or vertical cylinders seen as discs (3-DOF table). Each is
placed at a random fraction U(0.25, 0.75) of the segment start → goal, offset sideways by up to ``lateral_offset`` m,
so it sits in the way without covering the start or the goal (the path is at least 3.5 m long, so the nearest end is
≥ 0.875 m away). Inactive obstacles are parked far away.

Count and size follow the authors' task settings where a field is None: Int-Ball2 1-7 obstacles per episode, drawn
uniformly per episode (``go_to_position_6DoF_with_obstacles.py``: ``sample_integer_torch(1, max_num_vis_obstacles=8)``,
Warp's randi draws [low, high)), radius 0.2 m (its cfg's ``obstacle_radius``); the platform 3-4 per episode
(``go_to_position_with_obstacles.py``: ``round(u·(4 − 3) + 3)``), radius 0.2 m. In training the sigmoid curriculum
[paper appendix] caps the count (n(x) from ``min_obstacles``); each episode then draws its count from
[``count_low``, that cap]. Kept from earlier versions: the placement along the path (the authors scatter theirs on
a grid within ±2.5 m of the target), listed in docs/results.md as a departure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from hypergnc._lazy import torch
from hypergnc.errors import ConfigError

if TYPE_CHECKING:
    from hypergnc.tasks.geometry import Geometry

PARKED = 1.0e4  # [m] where inactive obstacles wait


# The authors' count (low, high) and radius per robot (None in the config: these) [ref, see the module docstring].
AUTHORS = {6: dict(count=(1, 7), radius=0.2), 3: dict(count=(3, 4), radius=0.2)}


@dataclass
class ObstacleCfg:
    max_obstacles: int | None = None
    """Most obstacles per env, at full curriculum (n_max; None: the authors', 7 on Int-Ball2, 4 on the platform)."""
    min_obstacles: int = 1
    """The curriculum's cap at its start (n_min)."""
    count_low: int | None = None
    """Fewest obstacles an episode draws (None: the authors', 1 / 3); each episode draws uniformly from
    [count_low, the curriculum's cap]."""
    radius_range: tuple[float, float] | None = None
    """Obstacle radius [m] (None: the authors' 0.2 m)."""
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


def resolve(cfg: ObstacleCfg, dof: int) -> ObstacleCfg:
    """``cfg`` with its None fields set to the authors' values for a robot of ``dof``."""
    import dataclasses

    a = AUTHORS[dof]
    high = a["count"][1] if cfg.max_obstacles is None else cfg.max_obstacles
    low = min(a["count"][0], high) if cfg.count_low is None else cfg.count_low
    radius = (a["radius"], a["radius"]) if cfg.radius_range is None else tuple(cfg.radius_range)
    if not 0 <= low <= high or cfg.min_obstacles > high:
        raise ConfigError(f"obstacles: need 0 <= count_low ({low}) <= max_obstacles ({high}) and min_obstacles "
                          f"({cfg.min_obstacles}) <= max_obstacles")
    return dataclasses.replace(cfg, max_obstacles=high, count_low=low, radius_range=radius)


class ObstacleField:
    def __init__(self, cfg: ObstacleCfg, geo: Geometry, n: int, robot_radius: float, observed: int,
                 obstacle_range: float) -> None:
        cfg = resolve(cfg, geo.dof)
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
        cap = max(self.num_active, cfg.count_low)
        count = cfg.count_low + (g.uniform(k, 1) * (cap - cfg.count_low + 1)).long().clamp_max(cap - cfg.count_low)
        active = torch.arange(m, device=g.device).expand(k, m) < count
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
