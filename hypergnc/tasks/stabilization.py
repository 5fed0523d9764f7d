"""Stabilization (zero-shot): start with a random velocity, come to rest and hold the start position; embedding
(pos, brake, vel) [paper]. The goal is the start position (goal_pos slot) and a zero velocity command (vel_error
slot); the robot's attitude is free. Initial |v| U(0, 1) m/s, |ω| U(0, 1) rad/s (the paper gives no range; half the
track-velocities ranges keep the start inside the workspace). Reward (for logging): the track-velocities terms with
a zero target plus docking's position term. Metrics: final |v| e_v and |ω| e_w [paper].
"""

from __future__ import annotations

from dataclasses import dataclass

from hypergnc._lazy import torch
from hypergnc.tasks.base import Task, TaskContext
from hypergnc.tasks.info import FINAL, HIGH, TaskInfo


@dataclass
class StabilizationCfg:
    axis_weight: float = 0.2
    axis_scale: float = 1.0
    position_weight: float = 1.0
    pos_scale: float = 1.0
    init_lin_vel: float = 1.0  # [m/s]
    init_ang_vel: float = 1.0  # [rad/s]


INFO = TaskInfo(
    name="stabilization",
    summary="come to rest and hold the place where the phase starts (zero-shot)",
    trained=False,
    embedding={"pos": HIGH, "brake": HIGH, "vel": HIGH},
    slots=("vel", "goal_pos", "vel_error", "prev_actions"),
    metrics={"e_v": FINAL, "e_w": FINAL},
    table=("e_v", "e_w"),
    paper={"e_v": 0.001, "e_w": 0.017},
    validation=(("e_v", "max", 0.05), ("e_w", "max", 0.10)),
    phase_tolerance={"e_p": 0.15, "e_v": 0.15},  # holds its place: within 15 cm, under 15 cm/s at the end
    hold_here=True,
    example_phase={3: {"task": "stabilization", "duration_s": 15}, 6: {"task": "stabilization", "duration_s": 15}},
)


@INFO.implemented_by(StabilizationCfg)
class Stabilization(Task):
    def __init__(self, cfg: StabilizationCfg, ctx: TaskContext) -> None:
        super().__init__(cfg, ctx)
        self.goal_pos_w = self.zeros(self.geo.dim)

    def reset(self, ids: torch.Tensor) -> None:
        g, cfg, k = self.geo, self.cfg, ids.numel()
        start = g.uniform(k, g.dim, low=-2.0, high=2.0)
        self.goal_pos_w[ids] = start
        self.write_state(
            ids, pos_w=start, att=g.random_attitude(k),
            lin_vel_w=g.random_vector(k, 0.0, cfg.init_lin_vel),
            ang_vel_b=g.random_vector(k, 0.0, cfg.init_ang_vel, dim=g.ang_dim),
        )

    def step(self):
        cfg = self.cfg
        lin, ang = self.lin_vel_b, self.ang_vel_b
        d_p = torch.linalg.vector_norm(self.goal_pos_w - self.pos_w, dim=-1)
        terms = {
            "lin": (cfg.axis_weight * torch.exp(-lin.abs() / cfg.axis_scale)).sum(-1),
            "ang": (cfg.axis_weight * torch.exp(-ang.abs() / cfg.axis_scale)).sum(-1),
            "position": cfg.position_weight * torch.exp(-d_p / cfg.pos_scale),
        }
        return sum(terms.values()), torch.zeros_like(d_p, dtype=torch.bool), terms

    def observe(self, obs: torch.Tensor) -> None:
        self.put(obs, "goal_pos", self.geo.pos_obs(self.att, self.pos_w, self.goal_pos_w))
        self.put(obs, "vel_error", -torch.cat((self.lin_vel_b, self.ang_vel_b), dim=-1))

    def metric_values(self):
        return {"e_v": torch.linalg.vector_norm(self.lin_vel_w, dim=-1),
                "e_w": torch.linalg.vector_norm(self.ang_vel_b, dim=-1)}
