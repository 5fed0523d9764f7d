"""Docking (GoToPose3D): reach a goal position and attitude [paper reward table (a), appendix].

Reward r = 2.0·exp(−d_p/1)·exp(−d_h/1) − 0.08·clip(v − 0.5, 0, 1.5) − 0.08·clip(ω − 0.5, 0, 19.5)
           − 10·exp(−d_b/1) + 1.5·Δd_p·(10 − d_p),
with d_p the distance [m] and d_h the attitude error [rad] to the goal, d_b = d_max − d_p the distance to the
workspace boundary and Δd_p the distance gained over the last control step. Start 0.5–5 m from the goal, yaw U(±π),
pitch/roll U(±π/2). The task fails (terminates) beyond d_max = 10 m; the time-out truncates. Metrics: e_p and e_o
at the final step of the episode [ref].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hypergnc._lazy import torch
from hypergnc.tasks.base import Task, TaskContext, pose_terms
from hypergnc.tasks.info import FINAL, HIGH, TaskInfo


@dataclass
class DockingCfg:
    pose_weight: float = 2.0  # α_pose
    pos_scale: float = 1.0  # λ_p [m]
    att_scale: float = 1.0  # λ_h [rad]
    lin_vel_weight: float = -0.08  # α_v
    lin_vel_range: tuple[float, float] = (0.5, 2.0)  # (v_min, v_max) [m/s]
    ang_vel_weight: float = -0.08  # α_ω
    ang_vel_range: tuple[float, float] = (0.5, 20.0)  # (ω_min, ω_max) [rad/s]
    boundary_weight: float = -10.0  # α_bnd
    boundary_scale: float = 1.0  # λ_b [m]
    progress_weight: float = 1.5  # α_prog
    progress_distance_factor: bool = True  # progress α·Δd·(d_max − d) [paper table (a)]
    max_distance: float = 10.0  # d_max [m]: boundary and failure distance
    start_distance: tuple[float, float] = (0.5, 5.0)  # [m] initial distance from the goal
    goal_box: float = 2.0  # [m] goal positions U(−goal_box, goal_box) per axis (translation invariant anyway)
    pos_tolerance: float = 0.01  # [m] docked when closer (reported, not terminal)
    att_tolerance: float = math.radians(5.0)  # [rad]


INFO = TaskInfo(
    name="docking",
    summary="reach a goal position and attitude",
    trained=True,
    embedding={"pos": HIGH, "att": HIGH, "brake": HIGH},
    slots=("vel", "goal_pos", "goal_att", "prev_actions"),
    metrics={"e_p": FINAL, "e_o": FINAL},
    table=("e_p", "e_o"),
    paper={"e_p": 0.005, "e_o": 0.011},
    validation=(("e_p", "max", 0.05), ("e_o", "max", 0.10)),
    phase_tolerance={"e_p": 0.10, "e_o": 0.15},
    example_phase={3: {"task": "docking", "goal": [1.5, 0.5], "goal_att": 1.57, "duration_s": 30},
                   6: {"task": "docking", "goal": [1.0, 0.5, -0.5], "goal_att": [1, 0, 0, 0], "duration_s": 30}},
)


@INFO.implemented_by(DockingCfg)
class Docking(Task):
    def __init__(self, cfg: DockingCfg, ctx: TaskContext) -> None:
        super().__init__(cfg, ctx)
        g = self.geo
        self.goal_pos_w = self.zeros(g.dim)
        self.goal_att = g.identity_attitude(self.n)
        self.prev_dist = self.zeros()
        self.start_pos_w = self.zeros(g.dim)

    def sample_start(self, ids: torch.Tensor) -> None:
        cfg, g, k = self.cfg, self.geo, ids.numel()
        goal = g.uniform(k, g.dim, low=-cfg.goal_box, high=cfg.goal_box)
        start = goal + g.random_vector(k, *cfg.start_distance)
        self.goal_pos_w[ids] = goal
        self.goal_att[ids] = g.random_attitude(k)
        self.start_pos_w[ids] = start
        self.write_state(ids, pos_w=start, att=g.random_attitude(k), lin_vel_w=self.zeros_k(k, g.dim),
                         ang_vel_b=self.zeros_k(k, g.ang_dim))

    def reset(self, ids: torch.Tensor) -> None:
        self.sample_start(ids)
        self.prev_dist[ids] = self.distance()[ids]

    def distance(self) -> torch.Tensor:
        return torch.linalg.vector_norm(self.goal_pos_w - self.pos_w, dim=-1)

    def heading_error(self) -> torch.Tensor:
        return self.geo.heading_error(self.att, self.goal_att)

    def step(self):
        cfg = self.cfg
        d_p = self.distance()
        terms = pose_terms(cfg, d_p, self.heading_error(), self.prev_dist, self.lin_vel_w, self.ang_vel_b,
                           w_pos=self.w("pos"), w_att=self.w("att"), w_brake=self.w("brake"))
        self.prev_dist.copy_(d_p)
        reward = sum(terms.values())
        return reward, d_p > cfg.max_distance, terms

    def observe(self, obs: torch.Tensor) -> None:
        self.put(obs, "goal_pos", self.geo.pos_obs(self.att, self.pos_w, self.goal_pos_w))
        self.put(obs, "goal_att", self.geo.att_obs(self.att, self.goal_att))

    def metric_values(self) -> dict[str, torch.Tensor]:
        return {"e_p": self.distance(), "e_o": self.heading_error()}
