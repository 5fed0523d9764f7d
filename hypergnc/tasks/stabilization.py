"""Stabilization (zero-shot): start with a random velocity, come to rest and hold the start position; embedding
(pos, brake, vel) [paper]. The goal is the start position (goal_pos slot) and a zero velocity command (vel_error
slot); the robot's attitude is free. Reward (for logging): the track-velocities terms with a zero target plus
docking's position term.

Starts follow the authors' velocity-stabilization task on Int-Ball2 (``rans/tasks_cfg/velo_stabilization_6DoF_cfg.py``
spawn maxima, ``rans/tasks/velo_stabilization_6DoF.py`` ``set_initial_conditions``): |v| U(0, 5) m/s along a random
direction, each angular axis ±U(0, 3) rad/s, identity attitude. The authors have no platform stabilization task; the
platform starts as in their 3-DOF position task (``go_to_position_cfg.py``: |v| ≤ 0.75 m/s, |ω| ≤ 0.45 rad/s).
Earlier versions started at ≤ 1 m/s and 1 rad/s (``init_lin_vel=1 init_ang_vel=1 identity_start=false``).

Metrics: the paper's final |v| e_v and |ω| e_w, and the authors' trajectory figures e_v_traj and e_w_traj: the mean
over the episode of the mean absolute velocity per axis (``velo_stabilization_6DoF_metrics.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

from hypergnc._lazy import torch
from hypergnc.tasks.base import Task, TaskContext
from hypergnc.tasks.info import FINAL, HIGH, MEAN, TaskInfo

# The authors' starts per robot (None in the config: these) [ref, see the module docstring].
AUTHORS = {6: dict(init_lin_vel=5.0, init_ang_vel=3.0, identity_start=True),
           3: dict(init_lin_vel=0.75, init_ang_vel=0.45, identity_start=True)}


@dataclass
class StabilizationCfg:
    axis_weight: float = 0.2
    axis_scale: float = 1.0
    position_weight: float = 1.0
    pos_scale: float = 1.0
    init_lin_vel: float | None = None  # [m/s] max |initial linear velocity| (None: the authors', 5 / 0.75)
    init_ang_vel: float | None = None  # [rad/s] max initial angular velocity per axis (None: 3 / 0.45)
    identity_start: bool | None = None  # start at the identity attitude (None: the authors', yes)


INFO = TaskInfo(
    name="stabilization",
    summary="come to rest and hold the place where the phase starts (zero-shot)",
    trained=False,
    embedding={"pos": HIGH, "brake": HIGH, "vel": HIGH},
    slots=("vel", "goal_pos", "vel_error", "prev_actions"),
    metrics={"e_v": FINAL, "e_w": FINAL, "e_v_traj": MEAN, "e_w_traj": MEAN},
    protocol_params=("init_lin_vel", "init_ang_vel", "identity_start"),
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
        authors = AUTHORS[self.geo.dof]
        self.settings = {k: authors[k] if getattr(cfg, k) is None else getattr(cfg, k) for k in authors}
        self.goal_pos_w = self.zeros(self.geo.dim)

    def reset(self, ids: torch.Tensor) -> None:
        g, k, s = self.geo, ids.numel(), self.settings
        start = g.uniform(k, g.dim, low=-2.0, high=2.0)
        self.goal_pos_w[ids] = start
        ang = g.uniform(k, g.ang_dim, low=0.0, high=s["init_ang_vel"])
        self.write_state(
            ids, pos_w=start, att=g.identity_attitude(k) if s["identity_start"] else g.random_attitude(k),
            lin_vel_w=g.random_vector(k, 0.0, s["init_lin_vel"]),
            ang_vel_b=ang * torch.where(g.uniform(k, g.ang_dim) < 0.5, -1.0, 1.0),  # per axis ±U(0, max) [ref]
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
                "e_w": torch.linalg.vector_norm(self.ang_vel_b, dim=-1),
                "e_v_traj": self.lin_vel_b.abs().mean(-1), "e_w_traj": self.ang_vel_b.abs().mean(-1)}
