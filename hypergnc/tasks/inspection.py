"""Inspection (GoThroughPoses3D): visit a sequence of poses in order [paper reward table (c), appendix].

Reward r = 0.3·exp(−d_p/0.5)·exp(−d_h/0.5) + 3.0·Δd_p − 0.005·clip(v − 0.5, 0, 1.5)
           − 0.05·clip(ω − 0.5, 0, 19.5) − 10·exp(−(30 − d_p)/1) + 10·1(goal reached).
The pose scales (0.5 m, 0.5 rad) and the angular-velocity weight (−0.05) are the authors' inspection config
(``go_through_poses_6DoF_cfg.py``); the paper's table gives 1 m, 1 rad and −0.005.
The progress term follows the authors' inspection code (3.0·Δd_p), not the paper's table (3.0·Δd_p·(30 − d_p)):
with the factor, inspection paid ~6 reward/step against ~0.7 for velocity tracking and its value loss (~1000) and
KL dominated the shared update (measured in the 49 M-step Int-Ball2 run); ``progress_distance_factor`` restores it.
distances to the current goal; a goal is reached when d_p < 0.1 m and d_h < π/20, then the next becomes current
(the progress baseline restarts from the new goal, so switching goals earns no progress jump). 6–9 goals, each
1–5 m from the previous; start 0.5–5 m from the first. The episode ends (terminated, success) when all goals are
reached, and fails beyond 30 m. Metrics: mean attitude error over the trajectory e_o and success rate sr [ref].
The goal count follows the authors' code: their config reads ``min_num_goals = 6``, ``max_num_goals = 10``
(``go_through_poses_6DoF_cfg.py``; the 2-D task's is the same), drawn with Warp's ``randi(state, low, high)``,
which samples [low, high) — 6 to 9 goals, never 10 (ten is only the size of the goal buffer). Read as 6–10, one
episode in five had ten goals, and the shipped Int-Ball2 policy's failures were almost all there: out of time
one goal short (``benchmarks/failed_episodes.py --goals``; docs/learning.md, "Inspection's failures").
The observation holds the current goal (goal_pos, goal_att) and the next ``num_next_goals`` (zero past the last).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hypergnc._lazy import torch
from hypergnc.tasks.base import Task, TaskContext, pose_terms
from hypergnc.tasks.info import HIGH, MEAN, SUCCESS, TaskInfo


def observe_goal_sequence(builder, obs: np.ndarray, frame, mission) -> None:
    """NumPy writer: the current goal (goal_pos, goal_att) and the next ``num_next_goals`` (zero past the last)."""
    if not mission.goals:
        raise ValueError("inspection mission needs goals")
    idx = min(mission.goal_index, len(mission.goals) - 1)
    gp, ga = mission.goals[idx]
    builder.put(obs, "goal_pos", builder.pos_obs(frame.att, frame.pos, gp))
    builder.put(obs, "goal_att", builder.att_obs(frame.att, ga))
    blocks = []
    for j in range(1, builder.spec.num_next_goals + 1):
        k = mission.goal_index + j
        if k < len(mission.goals):
            p, a = mission.goals[k]
            blocks.append(np.concatenate((builder.pos_obs(frame.att, frame.pos, p), builder.att_obs(frame.att, a))))
        else:
            blocks.append(np.zeros(builder.slots["next_goals"].size // builder.spec.num_next_goals))
    builder.put(obs, "next_goals", np.concatenate(blocks))


INFO = TaskInfo(
    name="inspection",
    summary="visit a sequence of poses in order",
    trained=True,
    embedding={"pos": (0.7, 1.0), "att": HIGH, "vel": HIGH},
    slots=("vel", "goal_pos", "goal_att", "next_goals", "prev_actions"),
    metrics={"e_o": MEAN, "sr": SUCCESS},
    table=("e_o", "sr"),
    paper={"e_o": 0.597, "sr": 91.25},
    validation=(("sr", "min", 80.0),),
    protocol_params=("num_goals",),  # a spec written before the authors' count (6-9) still says 6-10
    goal_sequence=True,
    reach_m=0.1,
    reach_rad=math.pi / 20,
    observe=observe_goal_sequence,
    example_phase={3: {"task": "inspection", "goals": [{"goal": [0.5, -1.0], "goal_att": 0.0},
                                                       {"goal": [-1.0, -0.5], "goal_att": 3.14},
                                                       {"goal": [-0.5, 1.0], "goal_att": -1.57}], "duration_s": 40},
                   6: {"task": "inspection", "goals": [{"goal": [0.5, -1.0, 0.0], "goal_att": [0.7071, 0, 0, 0.7071]},
                                                       {"goal": [-1.0, -0.5, 0.5], "goal_att": [0, 0, 0, 1]},
                                                       {"goal": [-0.5, 1.0, 0.0], "goal_att": [1, 0, 0, 0]}],
                       "duration_s": 40}},
)


@dataclass
class InspectionCfg:
    pose_weight: float = 0.3
    pos_scale: float = 0.5  # [m] authors' code (paper table: 1)
    att_scale: float = 0.5  # [rad] authors' code (paper table: 1)
    progress_weight: float = 3.0
    progress_distance_factor: bool = False  # authors' code: 3.0·Δd (the paper's table: ·(d_max − d))
    lin_vel_weight: float = -0.005
    lin_vel_range: tuple[float, float] = (0.5, 2.0)
    ang_vel_weight: float = -0.05  # authors' code (paper table: −0.005)
    ang_vel_range: tuple[float, float] = (0.5, 20.0)
    boundary_weight: float = -10.0
    boundary_scale: float = 1.0
    goal_bonus: float = 10.0  # γ_seq per goal reached
    max_distance: float = 30.0  # d_max [m]
    reach_distance: float = INFO.reach_m  # [m] (the flight side's rule too: TaskInfo.advance)
    reach_angle: float = INFO.reach_rad  # [rad]
    num_goals: tuple[int, int] = (6, 9)  # inclusive range; the authors' randi(6, 10) draws [6, 10)
    goal_spacing: tuple[float, float] = (1.0, 5.0)  # [m] distance from one goal to the next
    start_distance: tuple[float, float] = (0.5, 5.0)  # [m] from the first goal


@INFO.implemented_by(InspectionCfg)
class Inspection(Task):
    def __init__(self, cfg: InspectionCfg, ctx: TaskContext) -> None:
        super().__init__(cfg, ctx)
        g = self.geo
        self.max_goals = cfg.num_goals[1]
        self.goals_pos_w = self.zeros(self.max_goals, g.dim)
        att = g.identity_attitude(self.n * self.max_goals)
        self.goals_att = att.reshape(self.n, self.max_goals, *att.shape[1:]).clone()
        self.num_goals = torch.full((self.n,), cfg.num_goals[0], dtype=torch.long, device=self.device)
        self.goal_index = torch.zeros(self.n, dtype=torch.long, device=self.device)
        self.prev_dist = self.zeros()
        self.all_reached = torch.zeros(self.n, dtype=torch.bool, device=self.device)
        self.goals_reached = torch.zeros(self.n, dtype=torch.long, device=self.device)

    def reset(self, ids: torch.Tensor) -> None:
        cfg, g, k, m = self.cfg, self.geo, ids.numel(), self.max_goals
        steps = g.random_vector(k * m, *cfg.goal_spacing).reshape(k, m, g.dim)
        first = g.uniform(k, 1, g.dim, low=-2.0, high=2.0)
        goals = first + torch.cumsum(torch.cat((torch.zeros_like(steps[:, :1]), steps[:, 1:]), dim=1), dim=1)
        att = g.random_attitude(k * m)
        self.goals_pos_w[ids] = goals
        self.goals_att[ids] = att.reshape(k, m, *att.shape[1:])
        self.num_goals[ids] = torch.randint(cfg.num_goals[0], cfg.num_goals[1] + 1, (k,), generator=g.gen,
                                            device=self.device)
        self.goal_index[ids] = 0
        self.goals_reached[ids] = 0
        self.all_reached[ids] = False
        start = goals[:, 0] + g.random_vector(k, *cfg.start_distance)
        self.write_state(ids, pos_w=start, att=g.random_attitude(k), lin_vel_w=self.zeros_k(k, g.dim),
                         ang_vel_b=self.zeros_k(k, g.ang_dim))
        self.prev_dist[ids] = self.distance()[ids]

    def goal(self, offset: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(position, attitude, valid) of goal ``goal_index + offset``; invalid past the last goal."""
        idx = self.goal_index + offset
        valid = idx < self.num_goals
        idx = torch.minimum(idx, self.num_goals - 1)
        pos = torch.gather(self.goals_pos_w, 1, idx.view(-1, 1, 1).expand(-1, 1, self.geo.dim)).squeeze(1)
        if self.goals_att.dim() == 3:
            att = torch.gather(self.goals_att, 1, idx.view(-1, 1, 1).expand(-1, 1, 4)).squeeze(1)
        else:
            att = torch.gather(self.goals_att, 1, idx.view(-1, 1)).squeeze(1)
        return pos, att, valid

    def distance(self) -> torch.Tensor:
        pos, _, _ = self.goal()
        return torch.linalg.vector_norm(pos - self.pos_w, dim=-1)

    def heading_error(self) -> torch.Tensor:
        _, att, _ = self.goal()
        return self.geo.heading_error(self.att, att)

    def step(self):
        cfg = self.cfg
        d_p = self.distance()
        d_h = self.heading_error()
        reached = (d_p < cfg.reach_distance) & (d_h < cfg.reach_angle)
        terms = pose_terms(cfg, d_p, d_h, self.prev_dist, self.lin_vel_w, self.ang_vel_b,
                           w_pos=self.w("pos"), w_att=self.w("att"), w_brake=self.w("brake"))
        terms["goal_reached"] = cfg.goal_bonus * reached.to(d_p.dtype)
        self.goal_index.add_(reached.long())
        self.goals_reached.add_(reached.long())
        self.all_reached.copy_(self.goal_index >= self.num_goals)
        # Restart the progress baseline from the new goal where one was reached.
        self.prev_dist.copy_(torch.where(reached, self.distance(), d_p))
        terminated = self.all_reached | (d_p > cfg.max_distance)
        return sum(terms.values()), terminated, terms

    def observe(self, obs: torch.Tensor) -> None:
        g = self.geo
        pos, att, _ = self.goal()
        self.put(obs, "goal_pos", g.pos_obs(self.att, self.pos_w, pos))
        self.put(obs, "goal_att", g.att_obs(self.att, att))
        nxt = []
        for j in range(1, self.ctx.num_next_goals + 1):
            pos, att, valid = self.goal(j)
            block = torch.cat((g.pos_obs(self.att, self.pos_w, pos), g.att_obs(self.att, att)), dim=-1)
            nxt.append(block * valid.unsqueeze(-1))
        self.put(obs, "next_goals", torch.cat(nxt, dim=-1))

    def metric_values(self) -> dict[str, torch.Tensor]:
        return {"e_o": self.heading_error(), "sr": self.all_reached.to(self.pos_w.dtype)}
